"""`traverse view` and the replay's data without a browser: the run's own geometry, hostile input, an
incomplete run, and the reader of results CSVs (property tests). The page itself: tests/test_replay_browser.py."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from orchestrator.cli import main
from orchestrator.replay import color, load_replay, sled_width
from orchestrator.replay_csv import ResultsCsvError, read_columns

POSE = ("x", "y", "heading", "drawbar_angle", "sled_angle")
GEOMETRY = {
    "body.L_TA": 0.82,
    "body.L_A": 1.0,
    "body.L_SD": 30.0,  # not the parameter file's 21 m: the page must draw what the run used
    "body.L_TS": 6.0,
    "body.b": 2.98,
    "body.l": 3.25,
    "body.track_width": 0.9144,
    "body.J_SD": 3.98e6,
    "body.m_SD": 80000.0,
}


def write_results(directory: Path, rows: int = 4, marker: str | None = None, completed: bool = True) -> Path:
    """A small results CSV of a leader and a follower and its status file, as traverse run writes them."""
    columns = ["time"] + [f"{v}.body.{c}" for v in ("leader", "follower") for c in (*POSE, "speed")]
    columns += ["follower.controller.waypoint_x", "follower.controller.waypoint_y"]
    lines = [",".join(columns)]
    for i in range(rows):
        t = 0.5 * i
        leader = [100.0 + 3 * t, 10.0, 0.0, 0.01 * i, -0.02 * i, 3.0]
        follower = [50.0 + 3 * t, 9.0, 0.0, 0.0, 0.0, 3.0]
        lines.append(",".join(repr(v) for v in [t, *leader, *follower, 100.0, 9.0]))
    if marker:
        lines.append(f"# {marker}")
    csv_path = directory / "results.csv"
    csv_path.write_text("\n".join(lines) + "\n")
    body = {"parameters": {}, "parameter_values": dict(GEOMETRY)}
    controller = {"parameter_values": {"control.D_lat": -1.0, "control.D_LA": 40.0, "scenario.waypoint_period": 1.0}}
    status = {
        "completed": completed,
        "reason": None if completed else "a step failed",
        "run": {
            "source": "scenario.toml",
            "algorithm": "jacobi",
            "step": 0.5,
            "start": 0.0,
            "components": {"leader.body": body, "follower.body": body, "follower.controller": controller},
            "connections": ["leader.body.x -> follower.controller.leader_x"],
        },
    }
    (directory / "results.csv.status.json").write_text(json.dumps(status))
    return csv_path


def page_data(html: Path) -> dict:
    text = html.read_text()
    found = re.search(r'<script id="replay-data" type="application/json">(.*?)</script>', text, re.S)
    assert found
    return json.loads(found.group(1))


def test_view_draws_each_vehicle_with_the_geometry_its_run_recorded(tmp_path, capsys):
    csv_path = write_results(tmp_path)
    assert main(["view", str(csv_path)]) == 0
    assert capsys.readouterr().out.strip() == f"wrote {tmp_path / 'replay.html'}"
    data = page_data(tmp_path / "replay.html")
    leader, follower = data["vehicles"]
    assert (leader["name"], follower["name"], follower["leader"]) == ("leader", "follower", "leader")
    assert leader["geometry"]["L_SD"] == 30.0 and leader["geometry"]["L_TA"] == 0.82
    assert data["incomplete"] is None and leader["color"] != follower["color"]
    decoded = np.frombuffer(__import__("base64").b64decode(leader["columns"]["body.drawbar_angle"]), "<f8")
    assert decoded.tolist() == [0.0, 0.01, 0.02, 0.03]  # exact: the page draws the recorded values
    assert [u["t"] for u in follower["waypoints"]] == [0.0, 1.0]  # Algorithm 1 every waypoint_period
    status = json.loads((tmp_path / "results.csv.status.json").read_text())
    assert "replay.html" in status["files"]  # the next run there removes it with its own files


def test_the_sled_is_a_plate_with_the_runs_yaw_inertia():
    geometry = {"L_SD": 21.0, "b": 2.98, "track_width": 0.9144}
    width = sled_width({"body.J_SD": 3.98e6, "body.m_SD": 80000.0}, geometry)
    assert 80000.0 * (21.0**2 + width**2) / 12 == pytest.approx(3.98e6, rel=1e-12) and 12.4 < width < 12.6
    assert sled_width({"body.J_SD": 1.0, "body.m_SD": 80000.0}, geometry) == 2.98 + 0.9144  # no real width


def test_any_number_of_vehicles_gets_its_own_colour():
    colours = [color(i) for i in range(40)]
    assert len(set(colours)) == 40 and all(re.fullmatch(r"#[0-9a-f]{6}", c) for c in colours)


def _cut(csv: Path) -> None:
    csv.write_text(csv.read_text()[:-9])


def _drop_column(csv: Path) -> None:
    rows = [line.split(",") for line in csv.read_text().splitlines()]
    k = rows[0].index("follower.body.heading")
    csv.write_text("".join(",".join(r[:k] + r[k + 1 :]) + "\n" for r in rows))


def _reference_status(csv: Path) -> None:
    csv.with_name("results.csv.status.json").write_text(json.dumps({"completed": True, "run": {"kind": "x"}}))


def _spoil_status(csv: Path, **changes) -> None:
    status_file = csv.with_name("results.csv.status.json")
    status = json.loads(status_file.read_text())
    status["run"]["components"]["follower.controller"]["parameter_values"].update(changes)
    status["run"]["step"] = "fast"  # not what a run writes: left out of the title
    status_file.write_text(json.dumps(status))


def _old_status(csv: Path) -> None:
    status_file = csv.with_name("results.csv.status.json")
    status = json.loads(status_file.read_text())
    del status["run"]["components"]["follower.body"]["parameter_values"]
    status_file.write_text(json.dumps(status))


@pytest.mark.parametrize(
    "spoil, expected",
    [
        (lambda csv: csv.unlink(), "no such results file"),
        (lambda csv: csv.with_name("results.csv.status.json").unlink(), "no run metadata beside it"),
        (_drop_column, "missing the column(s) follower.body.heading"),
        (_cut, "the file is cut off inside this row"),
        (lambda csv: csv.write_text(csv.read_text().replace("3.0,", "x,", 1)), "is not a number"),
        (lambda csv: csv.write_text("a,b\n1,2\n"), "not a results file"),
        (lambda csv: csv.write_text(""), "empty"),
        (_reference_status, "only the results of traverse run can be replayed"),
        (_old_status, "has no 'parameter_values'"),
        (lambda csv: csv.write_text(csv.read_text().replace("3.0,", "nan,", 1)), "speed = nan is not finite"),
        (lambda csv: _spoil_status(csv, **{"control.D_LA": "far"}), "has no number 'control.D_LA' ('far')"),
    ],
    ids=[
        *("missing", "no-metadata", "missing-column", "cut", "not-a-number", "not-results", "empty", "reference"),
        *("old", "nan", "bad-parameter"),
    ],
)
def test_view_of_bad_input_is_one_line_naming_the_file_and_writes_nothing(tmp_path, capsys, spoil, expected):
    csv_path = write_results(tmp_path)
    spoil(csv_path)
    assert main(["view", str(csv_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert err.startswith("traverse view: error: ") and str(tmp_path) in err and expected in err, err
    assert not (tmp_path / "replay.html").exists()


def test_view_of_a_missing_directory_makes_none(tmp_path, capsys):
    assert main(["view", str(tmp_path / "nowhere" / "results.csv")]) == 2
    assert "no such results file" in capsys.readouterr().err and not (tmp_path / "nowhere").exists()


def test_the_replay_of_a_stopped_run_says_it_is_incomplete(tmp_path, capsys):
    marker = "run stopped at t = 1.5 s (step 3): a step failed"
    csv_path = write_results(tmp_path, marker=marker, completed=False)
    out = tmp_path / "elsewhere" / "page.html"
    out.parent.mkdir()
    assert main(["view", str(csv_path), "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert err == f"traverse view: warning: {csv_path}: incomplete run ({marker})\n"
    assert page_data(out)["incomplete"] == marker
    assert "Incomplete run: " in out.read_text()  # the banner the page shows it in


# --- the reader ------------------------------------------------------------------------------------------
finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
names = st.lists(
    st.text("abcxyz._0123456789", min_size=1, max_size=8).filter(lambda n: n != "time"),
    min_size=1,
    max_size=5,
    unique=True,
)


@settings(max_examples=40, deadline=None)
@given(names=names, data=st.data(), marker=st.sampled_from([None, "run stopped at t = 1 s (step 2): boom"]))
def test_the_reader_returns_what_the_recorder_wrote(tmp_path_factory, names, data, marker):
    rows = data.draw(st.integers(1, 6))
    times = sorted(set(data.draw(st.lists(finite, min_size=rows, max_size=rows))))
    values = data.draw(st.lists(st.lists(finite, min_size=len(names), max_size=len(names)), min_size=len(times)))
    values = values[: len(times)]
    if len(values) < len(times):
        times = times[: len(values)]
    path = tmp_path_factory.getbasetemp() / "reader.csv"  # one file, rewritten: a directory per example is slow
    rows_text = "".join(",".join(map(repr, [t, *v])) + "\n" for t, v in zip(times, values))
    text = ",".join(["time", *names]) + "\n" + rows_text
    path.write_text(text + (f"# {marker}\n" if marker else ""))
    wanted = data.draw(st.lists(st.sampled_from(names), unique=True))
    table = read_columns(path, lambda header: wanted)
    assert table.header == ("time", *names) and table.marker == marker
    assert table.time.tolist() == times
    for name in wanted:
        assert table.columns[name].tolist() == [v[names.index(name)] for v in values]


@settings(max_examples=100, deadline=None)
@given(text=st.text(st.sampled_from("time,x.body.\n#0123456789.e-+nan \r\"'"), max_size=80))
def test_the_reader_refuses_any_other_text_with_its_own_error(tmp_path_factory, text):
    path = tmp_path_factory.getbasetemp() / "reader.csv"  # one file, rewritten: a directory per example is slow
    path.write_text(text, newline="")
    try:
        table = read_columns(path, lambda header: [n for n in header[1:] if n])
    except ResultsCsvError as exc:
        assert str(path) in str(exc) and "\n" not in str(exc)
        return
    assert all(len(c) == len(table.time) for c in table.columns.values())
    assert np.all(np.diff(table.time) > 0) and not any(math.isnan(t) for t in table.time)


def test_load_replay_names_the_vehicles_in_column_order(tmp_path):
    replay = load_replay(write_results(tmp_path))
    assert [v.name for v in replay.vehicles] == ["leader", "follower"]
    assert replay.title == "scenario.toml: jacobi, step 0.5 s"
