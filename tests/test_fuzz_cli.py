"""Property-based fuzzing of the command line (hypothesis): the shipped scenario mutated (keys dropped,
renamed and retyped; extreme, zero, negative, NaN and infinite numbers; wrong units and presets), and
damaged results files given to `traverse plot`, run in-process through `main(argv)` with a short stop.

What must hold for every input: the exit code is a documented one (0, 1 or 2: a 3 is a bug), nothing leaks a
traceback, exit 0 only with every recorded value finite, exit 1 only with a marked CSV and a status file that
says it did not complete, or a status saying the tolerance asked for was not met. The examples run here are
bounded (TRAVERSE_FUZZ_EXAMPLES raises the count for a long run); every failure found becomes an explicit
example below."""

from __future__ import annotations

import json
import math
import os
import tomllib
from pathlib import Path

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from orchestrator.cli import main

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "scenarios" / "leader_follower.toml"
EXAMPLES = int(os.environ.get("TRAVERSE_FUZZ_EXAMPLES", "40"))
FUZZ = settings(
    max_examples=EXAMPLES,
    deadline=None,
    derandomize=True,  # the suite's examples are the same on every run; a long run explores more
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)

NUMBERS = st.sampled_from([0.0, -1.0, 1e300, -1e300, math.nan, math.inf, -math.inf, 1e-300, 3, True, "7", [1.0]])
# (dotted key, what a user might write there)
EDITS = [
    ("simulation.stop", NUMBERS),
    ("simulation.step", NUMBERS),
    ("simulation.output_interval", NUMBERS),
    ("simulation.algorithm", st.sampled_from(["jacobi", "gauss-seidel", "", "GAUSS", 3])),
    ("simulation.tolerance", NUMBERS),
    ("parameters.terrain.phi_deg", NUMBERS),
    ("parameters.engine.J_e", NUMBERS),
    ("parameters.body.m_SD", NUMBERS),
    ("parameters.sled.eta", NUMBERS),
    ("parameters.terrain.preset", st.sampled_from(["snow_sweden", "snow_mars", "", 1.0])),
    ("parameters.control.D_LA", NUMBERS),
    ("vehicles.leader.position", st.sampled_from([[0.0, 0.0], [math.nan, 1.0], [1.0], "here", 5.0])),
    ("vehicles.leader.heading", NUMBERS),
    ("vehicles.follower.leader", st.sampled_from(["leader", "follower", "nobody", 1.0])),
    ("vehicles.follower.controller", st.sampled_from(["follower", "leader_driver", "pilot", 0.0])),
    ("vehicles.leader.driver.schedule_throttle", st.sampled_from([[0.9], [1.5, 0.9, 0.9, 0.9], [], "x"])),
]


def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    return repr(v)


def write_toml(doc: dict, path: Path) -> None:
    lines: list[str] = []

    def table(prefix: str, d: dict) -> None:
        scalars = {k: v for k, v in d.items() if not isinstance(v, dict)}
        if prefix:
            lines.append(f"[{prefix}]")
        lines.extend(f"{json.dumps(k)} = {toml_value(v)}" for k, v in scalars.items())
        for k, v in d.items():
            if isinstance(v, dict):
                table(f"{prefix}.{json.dumps(k)}" if prefix else json.dumps(k), v)

    table("", doc)
    path.write_text("\n".join(lines) + "\n")


def mutate(doc: dict, key: str, action: str, value) -> None:
    *parents, leaf = key.split(".")
    d = doc
    for p in parents:
        d = d.setdefault(p, {})
        if not isinstance(d, dict):
            return
    if action == "drop":
        d.pop(leaf, None)
    elif action == "rename":
        if leaf in d:
            d[leaf + "x"] = d.pop(leaf)
    else:
        d[leaf] = value


def check_run(out: Path, code: int, err: str) -> None:
    assert code in (0, 1, 2), f"exit {code}: {err}"
    assert "Traceback" not in err, err
    csv = out / "results.csv"
    status = out / "results.csv.status.json"
    if code == 0:
        rows = [r for r in csv.read_text().splitlines()[1:] if not r.startswith("#")]
        assert rows and all(math.isfinite(float(v)) for r in rows for v in r.split(",")), "non-finite recorded"
        assert json.loads(status.read_text())["completed"] is True
    if code == 1 and (json.loads(status.read_text()).get("error_estimate") or {}).get("within_tolerance") is False:
        # a tolerance not met: the finest run's results complete and kept, the status saying so
        assert json.loads(status.read_text())["completed"] is True and "was not met" in err, err
    elif code == 1:  # a marked CSV, or none when the run stopped before it set one up; a status file always
        if csv.exists():
            assert csv.read_text().splitlines()[-1].startswith("# run stopped "), err
        assert json.loads(status.read_text())["completed"] is False, err


@pytest.mark.slow
@FUZZ
@given(
    edits=st.lists(
        st.tuples(
            st.sampled_from(range(len(EDITS))), st.sampled_from(["drop", "rename", "set", "set", "set"]), st.data()
        ),
        min_size=1,
        max_size=3,
    )
)
def test_a_mutated_scenario_gets_a_documented_exit_and_no_traceback(tmp_path_factory, capsys, edits):
    doc = tomllib.loads(PAPER.read_text())
    doc["simulation"]["stop"] = 0.4  # short: many examples fit
    for index, action, data in edits:
        key, values = EDITS[index]
        mutate(doc, key, action, data.draw(values))
    work = tmp_path_factory.mktemp("fuzz")
    scenario = work / "scenario.toml"
    write_toml(doc, scenario)
    out = work / "out"
    code = main(["run", str(scenario), "--out", str(out), "-q", "--no-plots"])
    check_run(out, code, capsys.readouterr().err)
    v = main(["validate", str(scenario)])
    assert v in (0, 2) and "Traceback" not in capsys.readouterr().err
    if code == 0:
        assert v == 0  # what runs validates


# every failure the fuzzing found, as an explicit example: (key, action, value) edits of the paper scenario
REGRESSIONS = [
    [("vehicles.leader.driver.schedule_throttle", "drop", None)],  # was KeyError in the expansion (exit 3)
    [("parameters.terrain.preset", "set", 1.0)],  # was TypeError in the close-match hint
    [("simulation.step", "set", 1e300)],  # was OverflowError converting to integer nanoseconds
    [("simulation.stop", "set", 1e300)],
    [("parameters.body.m_SD", "set", 1e300)],  # was ValueError (math domain) inside the trim
]


@pytest.mark.parametrize("edits", REGRESSIONS)
def test_inputs_the_fuzzing_broke_once(tmp_path, capsys, edits):
    doc = tomllib.loads(PAPER.read_text())
    for key, action, value in edits:
        mutate(doc, key, action, value)
    scenario = tmp_path / "scenario.toml"
    write_toml(doc, scenario)
    code = main(["run", str(scenario), "--out", str(tmp_path / "out"), "-q", "--no-plots", "--stop", "0.4"])
    check_run(tmp_path / "out", code, capsys.readouterr().err)


BAD_CSVS = [
    b"",
    b"time\n",
    b"x,y\n1,2\n",
    b"time,a.body.x\n0,1\n0.1\n",
    b"time,a.body.x\n0,one\n",
    b"\xff\xfe\x00garbage",
    b"time,leader.body.x,leader.body.y\n0,nan,1\n",
    b"time,a.body.x,a.body.y,a.body.heading,a.body.x\n0,1,1,0,2\n",  # once drawn from the first of the two
    # once an internal error: matplotlib's axis limits overflow to inf
    b"time,leader.body.x,leader.body.y,leader.body.heading\n0,1e308,1,0\n0.1,-1e308,1,0\n",
]


@pytest.mark.slow
@FUZZ
@given(content=st.one_of(st.sampled_from(BAD_CSVS), st.binary(max_size=200)))
@example(content=b"time,a\n" + b"0," * 3 + b"\n")
def test_a_damaged_results_file_given_to_plot_is_exit_2_without_a_traceback(tmp_path_factory, capsys, content):
    work = tmp_path_factory.mktemp("plot")
    path = work / "results.csv"
    path.write_bytes(content)
    code = main(["plot", str(path), "--out", str(work)])
    err = capsys.readouterr().err
    assert code in (0, 2) and "Traceback" not in err, err


SWEEP_TABLES = [
    b"",
    b"case_id\n",
    b"case_id,status,error,payload\nabc,ok,,1\nabc,failed,boom,2\n",
    b'case_id,a\n1,2,3,4\n"x\n',
    b"\xff\xfe\x00garbage",
]


@pytest.mark.slow
@FUZZ
@given(
    table=st.one_of(st.sampled_from(SWEEP_TABLES), st.binary(max_size=200)),
    meta=st.one_of(
        st.none(), st.sampled_from([b"{}", b"[1]", b"{bad", b'{"axes": 3}', b"\xff"]), st.binary(max_size=40)
    ),
)
@example(table=b"\xff\xfe\x00garbage", meta=None)  # once an internal error (UnicodeDecodeError)
@example(table=b"", meta=None)  # once an internal error (pandas' EmptyDataError)
@example(table=b"case_id,a\n1,2\n", meta=b"{bad")  # once an internal error (JSONDecodeError)
def test_a_damaged_sweep_table_given_to_plot_sweep_is_exit_2_without_a_traceback(tmp_path_factory, capsys, table, meta):
    work = tmp_path_factory.mktemp("plot_sweep")
    (work / "results.csv").write_bytes(table)
    if meta is not None:
        (work / "sweep.json").write_bytes(meta)
    code = main(["plot-sweep", str(work), "--out", str(work / "plot.png")])
    err = capsys.readouterr().err
    assert code in (0, 2) and "Traceback" not in err and "internal error" not in err, err


@pytest.mark.parametrize("workers", ["0", "-1", "x", "1.5"])
def test_odd_worker_counts_are_bad_input_not_a_hang(workers, capsys):
    code = main(["sweep", str(ROOT / "scenarios" / "sweeps" / "payload_stability.toml"), "--workers", workers])
    assert code == 2 and "Traceback" not in capsys.readouterr().err


# --- archives: an SSP system and an FMU, damaged ---------------------------------------------------------
# Only the XML members are damaged byte by byte: a flipped byte inside an FMU's shared library can crash
# the process that loads it, which no in-process master survives (a supervised run is the answer there).


@pytest.fixture(scope="module")
def paper_ssp(tmp_path_factory):
    path = tmp_path_factory.mktemp("ssp") / "paper.ssp"
    assert main(["export-ssp", str(PAPER), str(path), "--stop", "0.4"]) == 0
    return path


def damaged_zip(src: Path, dst: Path, how: str, member: str, position: float, byte: int) -> None:
    import zipfile

    if how == "truncate":
        data = src.read_bytes()
        dst.write_bytes(data[: int(position * len(data))])
        return
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        names = zin.namelist()
        target = names[int(position * len(names)) % len(names)] if member == "any" else member
        for name in names:
            data = zin.read(name)
            if name == target and how == "drop":
                continue
            if name == target and how == "flip" and data and name.endswith((".ssd", ".ssv", ".xml")):
                i = int(position * (len(data) - 1))
                data = data[:i] + bytes([data[i] ^ byte]) + data[i + 1 :]
            zout.writestr(name, data)


@pytest.mark.slow
@FUZZ
@given(
    how=st.sampled_from(["truncate", "drop", "flip", "flip"]),
    member=st.sampled_from(["any", "SystemStructure.ssd", "resources/leader__body.ssv"]),
    position=st.floats(0.0, 0.999),
    byte=st.integers(1, 255),
)
def test_a_damaged_ssp_archive_is_exit_2_or_runs(paper_ssp, tmp_path_factory, capsys, how, member, position, byte):
    work = tmp_path_factory.mktemp("bad_ssp")
    bad = work / "bad.ssp"
    damaged_zip(paper_ssp, bad, how, member, position, byte)
    code = main(["validate", str(bad)])
    err = capsys.readouterr().err
    assert code in (0, 2) and "Traceback" not in err, err
    if code == 0:  # what validates runs
        out = work / "out"
        check_run(out, main(["run", str(bad), "--out", str(out), "-q", "--no-plots"]), capsys.readouterr().err)


@pytest.mark.slow
@FUZZ
@given(
    how=st.sampled_from(["truncate", "drop", "flip", "flip"]),
    position=st.floats(0.0, 0.999),
    byte=st.integers(1, 255),
)
def test_a_damaged_fmu_given_to_inspect_and_check_slot_is_exit_2(
    project_fmu_dir, tmp_path_factory, capsys, how, position, byte
):
    work = tmp_path_factory.mktemp("bad_fmu")
    bad = work / "engine.fmu"
    damaged_zip(project_fmu_dir / "engine.fmu", bad, how, "modelDescription.xml", position, byte)
    for argv in (["inspect", str(bad)], ["check-slot", str(bad), "engine"]):
        code = main(argv)
        err = capsys.readouterr().err
        assert code in (0, 2) and "Traceback" not in err, (argv, err)


def flipped_library(fmu: Path, dst: Path, flips: list[tuple[float, int]]) -> None:
    """``fmu`` with bytes of its shared library XORed (position as a fraction of the file, byte)."""
    import zipfile

    with zipfile.ZipFile(fmu) as zin, zipfile.ZipFile(dst, "w") as zout:
        for name in zin.namelist():
            data = bytearray(zin.read(name))
            if name.endswith(".so"):
                for position, byte in flips:
                    data[int(position * (len(data) - 1))] ^= byte
            zout.writestr(name, bytes(data))


@pytest.mark.slow
@settings(FUZZ, max_examples=max(1, EXAMPLES // 4))
@given(flips=st.lists(st.tuples(st.floats(0.0, 0.999), st.integers(1, 255)), min_size=1, max_size=12))
def test_an_fmu_with_a_damaged_shared_library_crashes_only_the_supervised_simulation(
    c_fmu, tmp_path_factory, capsys, monkeypatch, flips
):
    """Damaged native code may crash or hang anywhere (loading, instantiation, a step): `traverse run`
    supervises it, so the exit is still a documented one, with a marked CSV or none and a status file."""
    from c_fmu import fault_system

    from orchestrator import supervise

    monkeypatch.setattr(supervise, "GRACE", 0.2)
    work = tmp_path_factory.mktemp("bad_library")
    bad = work / "cscaler.fmu"
    flipped_library(c_fmu, bad, flips)
    ssd = fault_system(bad, work / "sys", 2.0)
    out = work / "out"
    code = main(["run", str(ssd), "--step", "0.25", "--out", str(out), "-q", "--timeout", "2"])
    err = capsys.readouterr().err
    assert code in (0, 1, 2) and "Traceback" not in err, err
    if code == 0:
        assert json.loads((out / "results.csv.status.json").read_text())["completed"] is True
    if code == 1:
        check_run(out, code, err)
    assert not (out / ".traverse.lock").exists()


SWEEP_EDITS = [
    ("sweep.method", st.sampled_from(["grid", "lhs", "random", "list", "sobol", 3])),
    ("sweep.samples", NUMBERS),
    ("sweep.seed", NUMBERS),
    ("sweep.scenario", st.sampled_from(["../leader_follower.toml", "missing.toml", 1.0, ""])),
    ("sweep.timeout", NUMBERS),
    ("sweep.retries", NUMBERS),
    ("sweep.overrides", st.sampled_from([{}, {"simulation.stop": -1.0}, {"nonsense": 1}, 5])),
]


@pytest.mark.slow
@FUZZ
@given(
    edits=st.lists(
        st.tuples(st.sampled_from(range(len(SWEEP_EDITS))), st.sampled_from(["drop", "rename", "set"]), st.data()),
        min_size=1,
        max_size=3,
    ),
    axis_edit=st.sampled_from([None, "values", "low", "num", "key", "name"]),
    axis_value=st.sampled_from([[], [1.0], "x", -1, math.nan, None, [math.inf, 1.0]]),
)
def test_a_mutated_sweep_file_is_read_or_refused_with_its_problems(tmp_path_factory, edits, axis_edit, axis_value):
    from components.errors import TraverseError
    from orchestrator.sweep import load_sweep

    source = ROOT / "scenarios" / "sweeps" / "payload_stability.toml"
    doc = tomllib.loads(source.read_text())
    doc["sweep"]["scenario"] = str((source.parent / doc["sweep"]["scenario"]).resolve())
    for index, action, data in edits:
        key, values = SWEEP_EDITS[index]
        mutate(doc, key, action, data.draw(values))
    if axis_edit is not None and doc.get("axes"):
        if axis_value is None:
            doc["axes"][0].pop(axis_edit, None)
        else:
            doc["axes"][0][axis_edit] = axis_value
    work = tmp_path_factory.mktemp("sweep")
    path = work / "sweep.toml"
    write_toml({k: v for k, v in doc.items() if k != "axes" and k != "metrics"}, path)
    with open(path, "a") as fh:  # arrays of tables
        for name in ("axes", "metrics"):
            for table in doc.get(name, []):
                fh.write(f"\n[[{name}]]\n")
                fh.writelines(f"{json.dumps(k)} = {toml_value(v)}\n" for k, v in table.items() if v is not None)
    try:
        sweep = load_sweep(path)
    except TraverseError as exc:
        assert str(exc).startswith(str(path)) or str(path) in str(exc), str(exc)
        return
    cases = sweep.cases()  # a sweep that loads gives its cases
    assert all(c.case_id for c in cases)


def test_a_sweep_axis_or_case_with_an_infinite_value_is_a_problem_not_a_crash(tmp_path):
    """Found by the fuzzing: an infinite axis value reached the case-id hash (JSON has no inf): exit 3."""
    from orchestrator.sweep import SweepError, load_sweep

    path = tmp_path / "inf.toml"
    path.write_text(
        f'[sweep]\nscenario = "{PAPER}"\n[[axes]]\nname = "eta"\nkey = \'parameters."sled.eta"\'\n'
        "values = [inf, 0.1]\n[[cases]]\n'parameters.\"sled.eta\"' = nan\n"
    )
    with pytest.raises(SweepError) as err:
        load_sweep(path)
    assert "axes[0].values: inf (at 0) is not a finite number" in str(err.value)
    assert "nan is not a finite number" in str(err.value)
