"""Parameter sweeps (orchestrator.sweep): case generation, metrics, and sweeps on a LocalCluster of 2 processes.

The Dask tests share one cluster and the small sweep scenarios/sweeps/smoke.toml (1.5 s runs). Numbers are
checked against the same cases run one by one in this process (orchestrator.api.run_scenario, `traverse
run`), with the metrics recomputed here by numpy.
"""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from orchestrator.sweep import (
    STATUS_FAILED,
    STATUS_INVALID,
    STATUS_OK,
    Metric,
    SweepError,
    case_spec,
    load_sweep,
    read_results,
    run_case,
    run_sweep,
)

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "scenarios" / "sweeps" / "smoke.toml"
SCENARIO = ROOT / "scenarios" / "leader_follower.toml"


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


# ---------------------------------------------------------------------------------------------------------
# sweep files and cases (no simulation)


def test_grid_cases_overrides_and_stable_ids(tmp_path):
    sweep = load_sweep(SMOKE)
    cases = sweep.cases()
    assert len(cases) == 6
    assert [dict(c.params) for c in cases[:4]] == [
        {"Kp_theta": 2.0, "eta": 0.11},
        {"Kp_theta": 2.0, "eta": 0.08},
        {"Kp_theta": 4.0, "eta": 0.11},
        {"Kp_theta": 4.0, "eta": 0.08},
    ]
    assert cases[3].overrides == {
        "simulation.stop": 1.5,
        "vehicles.follower.position": [70.0, 205.0],
        "vehicles.follower.parameters.control.Kp_theta": 4.0,
        'parameters."sled.eta"': 0.08,
    }
    assert cases[4].params == {"parameters.terrain.preset": "no_such_soil"}
    ids = [c.case_id for c in cases]
    assert len(set(ids)) == 6 and ids == [c.case_id for c in load_sweep(SMOKE).cases()]
    # the id follows the scenario file's bytes: the same sweep over an edited copy has other ids
    copy = write(tmp_path / "scen.toml", SCENARIO.read_text() + "\n# edited\n")
    other = write(tmp_path / "s.toml", SMOKE.read_text().replace('"../leader_follower.toml"', f'"{copy}"'))
    assert not set(ids) & {c.case_id for c in load_sweep(other).cases()}


def test_latin_hypercube_and_random_samples(tmp_path):
    text = f"""
[sweep]
scenario = "{SCENARIO}"
method = "lhs"
samples = 10
seed = 3
[[axes]]
name = "phi"
key = 'parameters."terrain.phi_deg"'
range = [15.0, 25.0]
[[axes]]
name = "eta"
key = 'parameters."sled.eta"'
range = [0.01, 0.1]
log = true
[[axes]]
name = "preset"
key = "parameters.terrain.preset"
values = ["snow_us", "snow_sweden"]
"""
    cases = load_sweep(write(tmp_path / "lhs.toml", text)).cases()
    phi = np.array([c.params["phi"] for c in cases])
    eta = np.array([c.params["eta"] for c in cases])
    # Latin hypercube: each of the 10 equal strata of every axis holds exactly one sample
    assert sorted(np.floor((phi - 15.0) / 1.0).astype(int)) == list(range(10))
    assert sorted(np.floor(10 * np.log(eta / 0.01) / np.log(10.0)).astype(int)) == list(range(10))
    assert sorted(c.params["preset"] for c in cases) == ["snow_sweden"] * 5 + ["snow_us"] * 5
    assert [c.case_id for c in cases] == [c.case_id for c in load_sweep(tmp_path / "lhs.toml").cases()]

    rnd = write(tmp_path / "rnd.toml", text.replace('"lhs"', '"random"').replace("samples = 10", "samples = 50"))
    a, b = load_sweep(rnd).cases(), load_sweep(rnd).cases()
    assert [c.params for c in a] == [c.params for c in b]
    phi = np.array([c.params["phi"] for c in a])
    assert phi.min() >= 15.0 and phi.max() < 25.0 and phi.std() > 1.5  # uniform over 10 deg: std 2.9
    reseeded = load_sweep(write(tmp_path / "rnd2.toml", rnd.read_text().replace("seed = 3", "seed = 4"))).cases()
    assert [c.params for c in reseeded] != [c.params for c in a]


def test_scenario_axis_selects_files_and_hashes_each(tmp_path):
    two = write(tmp_path / "two.toml", SCENARIO.read_text())
    other = write(tmp_path / "other.toml", SCENARIO.read_text().replace("stop = 60.0", "stop = 30.0"))
    sweep = load_sweep(
        write(
            tmp_path / "s.toml",
            """
[sweep]
scenario = "two.toml"
[[axes]]
key = "scenario"
values = ["two.toml", "other.toml"]
[[axes]]
name = "D_LA"
key = "vehicles.follower.parameters.control.D_LA"
values = [20.0]
""",
        )
    )
    a, b = sweep.cases()
    assert (a.scenario, b.scenario) == (two, other)
    assert a.params == {"scenario": "two.toml", "D_LA": 20.0} and "scenario" not in a.overrides
    assert a.scenario_hash != b.scenario_hash and a.case_id != b.case_id


def test_invalid_sweep_files_list_every_problem(tmp_path):
    bad = write(
        tmp_path / "bad.toml",
        f"""
[sweep]
scenario = "{SCENARIO}"
method = "random"
[[axes]]
key = "vehicles.follower.parameters.control.D_LA"
[[metrics]]
name = "m"
kind = "median"
variable = "follower.body.speed"
[[metrics]]
name = "s"
kind = "below"
variable = "follower.body.speed"
""",
    )
    with pytest.raises(SweepError) as info:
        load_sweep(bad)
    text = str(info.value)
    assert str(bad) in text
    for expected in (
        "sweep.samples",
        "sweep.seed",
        "axes[0]: expected 'values",
        "metrics[0].kind",
        "metrics[1].threshold",
    ):
        assert expected in text, expected
    with pytest.raises(SweepError, match="sweep.scenario"):
        load_sweep(write(tmp_path / "missing.toml", '[sweep]\nscenario = "nope.toml"\n[[cases]]\nx = 1\n'))


def test_metric_kinds_against_closed_forms():
    t = np.linspace(0.0, 4.0, 40001)
    A = 3.0
    x = A * np.sin(2 * np.pi * 0.5 * t)  # two full periods

    def m(kind, **kw):
        return Metric("m", kind, "x", **kw).compute(t, {"x": x})

    assert m("rms") == pytest.approx(A / math.sqrt(2), rel=1e-6)
    assert abs(m("mean")) < 1e-9
    assert m("max_abs") == pytest.approx(A, rel=1e-6)
    assert m("min") == pytest.approx(-A, rel=1e-6)
    # integral of A sin(pi t) from 1 to 2 is -2A/pi; the window also sets the final value
    assert m("integral", after=1.0, before=2.0) == pytest.approx(-2 * A / math.pi, rel=1e-6)
    assert m("final", before=1.5) == pytest.approx(-A, rel=1e-6)
    assert m("max", after=2.0, scale=2.0) == pytest.approx(2 * A, rel=1e-6)
    assert m("below", threshold=-2.9) is True and m("below", threshold=-3.1) is False
    # several matched outputs: extremes over all, integrals summed
    two = {"a": np.ones_like(t), "b": -np.ones_like(t)}
    assert Metric("m", "min", "*").compute(t, two) == -1.0
    assert Metric("m", "integral", "*").compute(t, {"a": np.ones_like(t), "b": 2 * np.ones_like(t)}) == pytest.approx(
        12.0
    )
    with pytest.raises(Exception, match="no samples"):
        m("max", after=5.0)


@pytest.mark.slow
@pytest.mark.dask
def test_case_timeout_is_a_failed_case():
    sweep = load_sweep(SMOKE)
    spec = case_spec(sweep, sweep.cases()[0])
    spec["timeout"] = 1e-3
    row = run_case(spec)["row"]
    assert row["status"] == STATUS_FAILED and "timeout" in row["error"]
    assert math.isnan(row["drawbar_max_deg"])


# ---------------------------------------------------------------------------------------------------------
# sweeps on a LocalCluster of 2 worker processes


@pytest.fixture(scope="module")
def client():
    from dask.distributed import Client

    from orchestrator.sweep import local_cluster

    cluster = local_cluster(2)
    c = Client(cluster)
    yield c
    c.close()
    cluster.close()


@pytest.fixture(scope="module")
def smoke_run(client, tmp_path_factory):
    out = tmp_path_factory.mktemp("smoke")
    seen = []
    table = run_sweep(SMOKE, out=out, client=client, progress=seen.append)
    return out, table, seen


@pytest.mark.slow
@pytest.mark.dask
def test_every_case_runs_once_and_failures_are_recorded(smoke_run):
    out, table, seen = smoke_run
    cases = load_sweep(SMOKE).cases()
    assert list(table["case_id"]) == [c.case_id for c in cases]
    assert table.attrs["ran"] == [c.case_id for c in cases] and table.attrs["skipped"] == []
    lines = (out / "results.csv").read_text().splitlines()
    assert len(lines) == 1 + len(cases)  # one row per case, none twice
    assert list(table["status"]) == [STATUS_OK] * 4 + [STATUS_INVALID, STATUS_FAILED], list(table["error"])
    assert "no_such_soil" in table.loc[4, "error"]
    assert "follower.steering" in table.loc[5, "error"] and "diverged" in table.loc[5, "error"]
    assert table.loc[:3, "drawbar_max_deg"].gt(0).all() and table.loc[4:, "drawbar_max_deg"].isna().all()
    # hashes of what produced each row: the scenario file and the six FMUs
    assert (table.loc[:3, "scenario_hash"] == table.loc[0, "scenario_hash"]).all()
    assert len(json.loads(table.loc[0, "fmu_hashes"])) == 6
    # progress: one report before the first case, then one per finished case, counting up
    assert [p.done for p in seen] == list(range(7)) and seen[-1].failed == 2 and seen[-1].throughput > 0


@pytest.mark.slow
@pytest.mark.dask
def test_metrics_match_the_cases_run_one_by_one(smoke_run):
    from orchestrator.api import run_scenario

    _, table, _ = smoke_run
    cases = load_sweep(SMOKE).cases()
    for i in (0, 3):
        _, rec = run_scenario(SCENARIO, overrides=dict(cases[i].overrides))
        t = rec.time
        d = rec["follower.body.drawbar_angle"]
        e = rec["follower.controller.longitudinal_error"]
        row = table.loc[i]
        assert row["drawbar_max_deg"] == pytest.approx(np.degrees(np.abs(d[t >= 0.5]).max()), rel=1e-12)
        assert row["long_err_rms"] == pytest.approx(np.sqrt(np.trapezoid(e**2, t) / (t[-1] - t[0])), rel=1e-9)
        assert row["lat_err_max"] == pytest.approx(np.abs(rec["follower.controller.lateral_error"]).max(), rel=1e-12)
        speeds = np.minimum(rec["leader.body.speed"], rec["follower.body.speed"])
        assert row["min_speed"] == pytest.approx(speeds.min(), rel=1e-12)
        assert bool(row["stalled"]) is bool((speeds < 0.5).any())
        assert row["follower_energy_MJ"] == pytest.approx(np.trapezoid(rec["follower.engine.power"], t) / 1e6, rel=1e-9)
    # the heading gain changes the follower's response: the metrics are not all alike
    assert table.loc[0, "long_err_rms"] != table.loc[2, "long_err_rms"]


@pytest.mark.slow
@pytest.mark.dask
def test_cases_sharing_their_leader_replay_it_with_the_same_results(smoke_run, client, tmp_path):
    """The smoke sweep's four cases are two pairs with the same leader (the sled's eta reaches both
    tractors, the heading gain only the follower): each pair's leader is recorded once and replayed, and
    every metric is the one of the sweep run with every case whole, to the last bit."""
    _, table, _ = smoke_run
    replayed = table["replayed"].tolist()
    assert all(replayed[:4]) and not any(replayed[4:]), replayed
    assert replayed[0] == replayed[2] != replayed[1] == replayed[3]  # cases 0, 2: eta 0.11; 1, 3: eta 0.08
    assert replayed[0].startswith("leader.engine, leader.clutch_transmission, ")
    # sweep.json lists the shared parts: two leaders, two cases each
    out = Path(table.attrs["path"]).parent
    shared = json.loads((out / "sweep.json").read_text())["shared"]
    assert sorted(len(g["cases"]) for g in shared) == [2, 2] and all(
        g["components"][0] == "leader.engine" for g in shared
    )
    assert {c for g in shared for c in g["cases"]} == set(table.loc[:3, "case_id"])
    whole = run_sweep(SMOKE, out=tmp_path / "whole", client=client, share=False)
    assert whole["replayed"].tolist() == [""] * len(whole)  # text, empty: every case ran whole
    assert json.loads((tmp_path / "whole" / "sweep.json").read_text())["shared"] == []
    metrics = [m.name for m in load_sweep(SMOKE).metrics]
    for name in metrics:
        a, b = table[name].tolist(), whole[name].tolist()
        assert [repr(x) for x in a] == [repr(x) for x in b], name


@pytest.mark.slow
@pytest.mark.dask
def test_rerun_runs_only_the_missing_cases(smoke_run, client):
    out, first, _ = smoke_run
    again = run_sweep(SMOKE, out=out, client=client)
    assert again.attrs["ran"] == [] and len(again.attrs["skipped"]) == 6
    path = out / "results.csv"
    lines = path.read_text().splitlines()
    assert len(lines) == 7
    # lose two finished cases (as if the sweep had been killed before they finished), and tear the last line
    drop = {first.loc[1, "case_id"], first.loc[2, "case_id"]}
    kept = [ln for ln in lines if ln.split(",", 1)[0] not in drop]
    path.write_text("\n".join(kept) + "\n" + lines[2][:25])
    # this time through the scheduler's address, as `traverse sweep --scheduler` does: the cluster is used
    # and left running
    workers = set(client.scheduler_info()["workers"])
    third = run_sweep(SMOKE, out=out, scheduler=client.scheduler.address)
    assert sorted(third.attrs["ran"]) == sorted(drop)
    assert set(client.scheduler_info()["workers"]) == workers
    assert len(read_results(out)) == 6 and len(path.read_text().splitlines()) == 7
    for col in ("drawbar_max_deg", "long_err_rms", "follower_energy_MJ"):
        assert list(third[col].fillna(-1)) == list(first[col].fillna(-1))  # deterministic: the same numbers
    # a finished case whose row names other FMUs (built from other sources) is run again
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    col = rows[0].index("fmu_hashes")
    hashes = json.loads(rows[1][col])
    hashes["body.fmu"] = "build:" + "0" * 64
    rows[1][col] = json.dumps(hashes)
    with open(path, "w", newline="") as fh:
        csv.writer(fh, lineterminator="\n").writerows(rows)
    fourth = run_sweep(SMOKE, out=out, client=client)
    assert fourth.attrs["ran"] == fourth.attrs["stale"] == [rows[1][0]]


@pytest.mark.slow
@pytest.mark.dask
def test_plot_sweep_heat_map_and_line(smoke_run, tmp_path):
    from orchestrator.plot_sweep import plot_sweep

    out, _, _ = smoke_run
    (heat,) = plot_sweep(out / "results.csv", out=tmp_path / "heat.png")
    (line,) = plot_sweep(out, metric="long_err_rms", x="Kp_theta", out=tmp_path / "line.png")
    for p in (heat, line):
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 10_000
    with pytest.raises(SweepError, match="no metric column"):
        plot_sweep(out, metric="nope")


@pytest.mark.slow
@pytest.mark.dask
def test_table_and_time_series_match_traverse_run(client, tmp_path):
    from orchestrator.cli import main
    from orchestrator.plots import read_results as read_run

    sweep = write(
        tmp_path / "one.toml",
        f"""
[sweep]
scenario = "{SCENARIO}"
timeseries = ["follower.body.speed", "follower.engine.power"]
[[cases]]
"simulation.stop" = 1.0
[[metrics]]
name = "energy"
kind = "integral"
variable = "follower.engine.power"
[[metrics]]
name = "vmin"
kind = "min"
variable = "follower.body.speed"
""",
    )
    table = run_sweep(sweep, out=tmp_path / "sweep", client=client)
    assert list(table["status"]) == [STATUS_OK], list(table["error"])
    assert main(["run", str(SCENARIO), "--stop", "1.0", "--out", str(tmp_path / "run"), "--no-plots", "-q"]) == 0
    run = read_run(tmp_path / "run" / "results.csv")
    series = read_run(tmp_path / "sweep" / "timeseries" / f"{table.loc[0, 'case_id']}.csv")
    np.testing.assert_array_equal(series["time"], run["time"])
    np.testing.assert_array_equal(series["follower.engine.power"], run["follower.engine.power"])
    assert table.loc[0, "energy"] == pytest.approx(np.trapezoid(run["follower.engine.power"], run["time"]), rel=1e-12)
    assert table.loc[0, "vmin"] == run["follower.body.speed"].min()


def _twenty_second_sweep(path: Path, control: str, values: list[float]) -> Path:
    """The paper's scenario to 20 s over the follower's ``control`` parameter, the metric its largest
    lateral error ``lat``."""
    return write(
        path,
        f"""
[sweep]
scenario = "{SCENARIO}"
[sweep.overrides]
"simulation.stop" = 20.0
[[axes]]
name = "{control}"
key = "vehicles.follower.parameters.control.{control}"
values = {values!r}
[[metrics]]
name = "lat"
kind = "max_abs"
variable = "follower.controller.lateral_error"
""",
    )


def _kill_worker_of(client, chosen):
    """A thread that SIGKILLs, 0.3 s after it is first seen running, the worker of the first task whose key
    ``chosen`` accepts; returns the dict it fills with that worker's pid and the task's key, and the thread."""
    pids = client.run(os.getpid)  # worker address -> pid
    killed: dict = {}

    def kill():
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not killed:
            running = [(w, str(k)) for w, keys in client.processing().items() for k in keys if chosen(str(k))]
            if running:
                time.sleep(0.3)  # inside the task
                worker, key = running[0]
                killed.update(pid=pids[worker], key=key)
                os.kill(pids[worker], signal.SIGKILL)
            time.sleep(0.05)

    killer = threading.Thread(target=kill, daemon=True)
    killer.start()
    return killed, killer


@pytest.mark.slow
@pytest.mark.dask
def test_a_killed_workers_case_completes_after_retry(client, tmp_path):
    sweep = _twenty_second_sweep(tmp_path / "kill.toml", "D_lat", [-1.0, -2.0, -3.0])
    # the first task seen running: a case (20 s of simulation: 1.5-3 s of wall time)
    killed, killer = _kill_worker_of(client, lambda key: True)
    # every case whole (the three share the leader: with sharing the first task running is its recording)
    table = run_sweep(sweep, out=tmp_path / "out", client=client, share=False)
    killer.join(5)
    assert killed, "no case was seen running"
    assert list(table["status"]) == [STATUS_OK] * 3, list(table["error"])
    # the killed case ran again on a live worker; its row is the one row of that case
    row = table[table["case_id"] == killed["key"].split("-")[2]].iloc[0]
    assert not row["worker"].endswith(f":{killed['pid']}")
    assert len((tmp_path / "out" / "results.csv").read_text().splitlines()) == 4
    # |lateral error| starts at |D_lat - (-1)|: the follower starts 1 m right of the leader
    assert list(table["lat"].round(6)) == pytest.approx([table.loc[0, "lat"], 1.0, 2.0], abs=0.2)


@pytest.mark.slow
@pytest.mark.dask
def test_a_worker_killed_while_recording_the_shared_leader_leaves_no_case_behind(client, tmp_path):
    """The three cases share the leader: its recording is the one task that can run first. SIGKILL its
    worker mid-recording: the scheduler records it again on a live worker, and every case completes and
    replays it."""
    sweep = _twenty_second_sweep(tmp_path / "kill_recording.toml", "D_LA", [20.0, 30.0, 40.0])
    # the recording (20 s of the leader alone: about a second of wall time)
    killed, killer = _kill_worker_of(client, lambda key: key.startswith("traverse-upstream-"))
    table = run_sweep(sweep, out=tmp_path / "out", client=client)
    killer.join(5)
    assert killed, "the recording was not seen running"
    assert list(table["status"]) == [STATUS_OK] * 3, list(table["error"])
    assert table["replayed"].fillna("").str.startswith("leader.engine, ").all(), list(table["replayed"])
    assert not any(w.endswith(f":{killed['pid']}") for w in table["worker"])


def test_a_results_table_from_before_the_replayed_column_is_continued_in_its_layout(tmp_path):
    from orchestrator.sweep.results import ResultsFile

    columns = list(load_sweep(SMOKE).columns)
    old = [c for c in columns if c != "replayed"]
    path = tmp_path / "results.csv"
    path.write_text(",".join(old) + "\n" + ",".join("x" if c == "case_id" else "" for c in old) + "\n")
    results = ResultsFile(path, columns)
    assert [r["case_id"] for r in results.existing()] == ["x"]
    results.append({"case_id": "y", "replayed": "leader.engine from recording 0123"})
    results.close()
    with path.open() as f:
        rows = list(csv.reader(f))
    assert rows[0] == old and [len(r) for r in rows] == [len(old)] * 3 and rows[2][0] == "y"
    # any other difference of the header is still refused
    path.write_text(",".join(old[:-1]) + "\n")
    with pytest.raises(SweepError, match="written by a sweep with other columns"):
        ResultsFile(path, columns).existing()


@pytest.mark.parametrize(
    "content",
    [b"\xff\xfe\x00garbage", b"\xff\xfe\x00garbage\nmore\n", b"no newline at all", b"a,b\n1,2\npartial"],
)
def test_a_file_in_the_way_that_is_no_results_table_is_refused_and_left_as_it_is(tmp_path, content):
    """Once its "incomplete last line" was cut before the header was read: a file without a newline lost
    everything, and one not UTF-8 was an internal error."""
    from orchestrator.sweep.results import ResultsFile

    path = tmp_path / "results.csv"
    path.write_bytes(content)
    with pytest.raises(SweepError, match="not a sweep results table|written by a sweep with other columns"):
        ResultsFile(path, list(load_sweep(SMOKE).columns)).existing()
    assert path.read_bytes() == content


@settings(max_examples=60, deadline=None)
@given(head=st.booleans(), tail=st.binary(max_size=120))
def test_any_file_in_the_way_is_read_as_this_sweeps_rows_or_refused_untouched(tmp_path_factory, head, tail):
    """Whatever bytes the results file holds: the rows of this sweep's table (a torn last line cut, the only
    change ever made to the file), or a SweepError with the file as it was."""
    from orchestrator.sweep.results import ResultsFile

    columns = list(load_sweep(SMOKE).columns)
    path = tmp_path_factory.mktemp("in_the_way") / "results.csv"
    content = ((",".join(columns) + "\n").encode() if head else b"") + tail
    path.write_bytes(content)
    try:
        rows = ResultsFile(path, columns).existing()
    except SweepError:
        assert path.read_bytes() == content
        return
    after = path.read_bytes()
    cut = content.startswith(after) and after.endswith(b"\n") and b"\n" not in content[len(after) :]
    assert after == content or cut
    assert all(set(r) == set(columns) for r in rows)


def test_a_torn_last_row_is_cut_even_inside_a_character(tmp_path):
    from orchestrator.sweep.results import ResultsFile

    columns = list(load_sweep(SMOKE).columns)
    path = tmp_path / "results.csv"
    whole = (",".join(columns) + "\n" + ",".join("x" if c == "case_id" else "" for c in columns) + "\n").encode()
    path.write_bytes(whole + "y,schlitten ü".encode()[:-1])  # killed in the middle of the row's last character
    assert [r["case_id"] for r in ResultsFile(path, columns).existing()] == ["x"]
    assert path.read_bytes() == whole


def test_the_plan_shares_only_what_two_cases_have_alike():
    """The smoke sweep: four valid cases in two pairs (the sled's eta reaches the leader); the invalid case
    is not planned (it cannot be loaded), the case whose steering diverges has a leader of its own."""
    from orchestrator.sweep.shared import plan

    sweep = load_sweep(SMOKE)
    cases = sweep.cases()
    shared = plan(sweep, cases)
    assert sorted(shared) == sorted(c.case_id for c in cases[:4])
    by_print: dict[str, list[str]] = {}
    for case_id, s in shared.items():
        by_print.setdefault(s.fingerprint, []).append(case_id)
        assert s.recorder in {c.case_id for c in cases[:4]} and s.members[-1] == "leader.controller"
    assert sorted(len(v) for v in by_print.values()) == [2, 2]
    assert all(shared[c].recorder == min(v, key=[x.case_id for x in cases].index) for v in by_print.values() for c in v)
