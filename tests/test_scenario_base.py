"""A scenario built on another (``base = "<path>"``): the merge, the paths a base states, chains, every
problem of the chain named with its file and key, and what a run records of the files it read."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from orchestrator.cli import main
from orchestrator.errors import ScenarioError
from orchestrator.exit_codes import EXIT_BAD_INPUT
from orchestrator.scenario import load_scenario, read_scenario
from orchestrator.scenario_base import merge_tables
from orchestrator.vehicles import resolve_fmu

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "scenarios" / "leader_follower.toml"


def write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def on_paper(tmp_path: Path, text: str, name: str = "case.toml") -> Path:
    """A file in a directory of its own built on the paper's scenario (named by a relative path)."""
    return write(tmp_path / "cases" / name, f'base = "{PAPER}"\n' + text)


def test_the_regime_scenarios_are_the_paper_with_their_changes():
    paper = load_scenario(PAPER)
    firm = load_scenario(ROOT / "scenarios" / "regimes" / "firm_snow.toml")
    sweden = load_scenario(ROOT / "scenarios" / "regimes" / "snow_sweden.toml")
    for s, stop in ((firm, 60.0), (sweden, 50.0)):  # Swedish snow ends where the tractors have stalled
        assert [b.resolve() for b in s.bases] == [PAPER.resolve()]
        assert s.vehicles == paper.vehicles and (s.step, s.algorithm, s.stop) == (paper.step, paper.algorithm, stop)
    assert dict(firm.parameters) == {} and firm.vehicle_params == paper.vehicle_params
    assert dict(sweden.parameters) == {"terrain.preset": "snow_sweden"}
    assert sweden.vehicle_params["leader"]["terrain"] != paper.vehicle_params["leader"]["terrain"]


def test_a_schedule_is_replaced_a_parameter_added_and_what_the_file_does_not_state_kept(tmp_path):
    path = on_paper(
        tmp_path,
        '[parameters]\n"sled.eta" = 0.05\n'
        "[vehicles.leader.driver]\n"
        "schedule_time = [0.0, 10.0]\nschedule_throttle = [0.9, 0.5]\nschedule_gear = [9, 9]\n"
        '[vehicles.follower.parameters]\n"control.D_LA" = 30.0\n',
    )
    s = load_scenario(path)
    leader = s.vehicle("leader")
    assert leader.driver["schedule_t"] == [0.0, 10.0] and leader.driver["schedule_throttle"] == [0.9, 0.5]
    # the way points of the same table, not stated here, come from the base
    assert leader.driver["waypoints"] == [[1000.0, 210.0], [1000.0, 20.0]] and leader.driver["switch_times"] == [20.0]
    assert leader.position == (120.0, 210.0) and s.vehicle("follower").leader == "leader"
    assert dict(s.parameters) == {"sled.eta": 0.05}
    assert s.vehicle_params["follower"]["control"]["D_LA"] == 30.0
    assert (
        s.vehicle_params["leader"]["control"]["D_LA"]
        == load_scenario(PAPER).vehicle_params["leader"]["control"]["D_LA"]
    )
    assert s.vehicle_params["leader"]["sled"]["eta"] == 0.05 and s.step == 0.02


def test_a_chain_of_bases_each_over_the_one_before(tmp_path):
    a = write(tmp_path / "a" / "a.toml", f'base = "{PAPER}"\n[simulation]\nstop = 10.0\n')
    b = write(tmp_path / "b" / "deeper" / "b.toml", 'base = "../../a/a.toml"\n[simulation]\nstep = 0.01\n')
    c = write(tmp_path / "c.toml", 'base = "b/deeper/b.toml"\n[vehicles.leader]\nheading = 0.1\n')
    s = load_scenario(c)
    assert (s.stop, s.step, s.output_interval, s.start) == (10.0, 0.01, 0.02, 0.0)
    assert s.vehicle("leader").heading == 0.1 and s.vehicle("leader").position == (120.0, 210.0)
    assert [p.resolve() for p in s.bases] == [b.resolve(), a.resolve(), PAPER.resolve()]


def test_relative_paths_resolve_from_the_file_that_states_them(tmp_path):
    params = (ROOT / "components" / "parameters.toml").read_text().replace("\neta = 0.11 ", "\neta = 0.07 ", 1)
    write(tmp_path / "lib" / "own_parameters.toml", params)
    fmu = write(tmp_path / "lib" / "fmus" / "my_engine.fmu", "")
    write(
        tmp_path / "lib" / "base.toml",
        'parameter_file = "own_parameters.toml"\n'
        + PAPER.read_text()
        + '\n[vehicles.follower.fmus]\nengine = "fmus/my_engine.fmu"\nbody = "body"\n'
        '\n[components.extra]\nfmu = "fmus/my_engine.fmu"\n',
    )
    top = write(tmp_path / "runs" / "deep" / "top.toml", 'base = "../../lib/base.toml"\n')
    s = load_scenario(top)
    assert s.parameter_file is not None and s.parameter_file.resolve() == (tmp_path / "lib" / "own_parameters.toml")
    assert s.vehicle_params["leader"]["sled"]["eta"] == 0.07
    fmu_dir = tmp_path / "project_fmus"
    assert resolve_fmu(s.vehicle("follower").fmus["engine"], fmu_dir, top.parent).resolve() == fmu
    assert resolve_fmu(s.vehicle("follower").fmus["body"], fmu_dir, top.parent) == fmu_dir / "body.fmu"
    assert resolve_fmu(s.components[0].fmu, fmu_dir, top.parent).resolve() == fmu
    # a path this file states itself is its own
    write(tmp_path / "runs" / "deep" / "fmus" / "mine.fmu", "")
    top.write_text(top.read_text() + '[vehicles.follower.fmus]\nengine = "fmus/mine.fmu"\n')
    s = load_scenario(top)
    mine = resolve_fmu(s.vehicle("follower").fmus["engine"], fmu_dir, top.parent)
    assert mine.resolve() == tmp_path / "runs" / "deep" / "fmus" / "mine.fmu"


def problems_of(path: Path) -> list[str]:
    return list(read_scenario(path)[1])


def test_every_problem_of_the_chain_named_with_its_file_and_key_at_once(tmp_path):
    missing = write(tmp_path / "missing.toml", 'base = "nowhere/none.toml"\n[simulation]\nstop = -1\n')
    assert problems_of(missing)[0] == (
        f"{missing}: base: {tmp_path / 'nowhere' / 'none.toml'}: base scenario file not found"
    )
    assert any("simulation.stop: -1.0 must be after start" in p for p in problems_of(missing))
    number = write(tmp_path / "number.toml", "base = 3\n[simulation]\nstop = 1.0\n")
    assert f"{number}: base: expected the path of the scenario file this one is built on, got 3" in problems_of(number)
    write(tmp_path / "broken.toml", "[simulation\n")
    bad_toml = write(tmp_path / "bad_toml.toml", 'base = "broken.toml"\n')
    assert problems_of(bad_toml)[0].startswith(f"{bad_toml}: base: {tmp_path / 'broken.toml'}: not valid TOML")
    (tmp_path / "adir.toml").mkdir()
    a_dir = write(tmp_path / "dir_base.toml", 'base = "adir.toml"\n')
    assert f"{a_dir}: base: {tmp_path / 'adir.toml'}: a directory, not a base scenario file" in problems_of(a_dir)
    # a cycle: x -> y -> x, and a file that is its own base
    x = write(tmp_path / "x.toml", 'base = "sub/y.toml"\n')
    y = write(tmp_path / "sub" / "y.toml", 'base = "../x.toml"\n')
    assert f"{y}: base: '../x.toml' is a cycle of bases ({x} -> {y} -> {tmp_path / 'sub' / '../x.toml'})" in (
        problems_of(x)
    )
    itself = write(tmp_path / "itself.toml", 'base = "itself.toml"\n')
    assert any(p.startswith(f"{itself}: base: 'itself.toml' is a cycle of bases") for p in problems_of(itself))
    # a table over a value, a value over a table: both files and the key named
    write(tmp_path / "valued.toml", "parameters = 5\n" + PAPER.read_text().replace("\n[parameters]\n", "\n"))
    clash = write(tmp_path / "clash.toml", 'base = "valued.toml"\nsimulation = 3\n[parameters]\n"sled.eta" = 0.1\n')
    found = problems_of(clash)
    valued, tail = tmp_path / "valued.toml", "a table merges only over a table"
    assert f"{clash}: simulation: 3 cannot be merged over the base's table ({valued}): {tail}" in found
    assert f"{clash}: parameters: a table cannot be merged over the base's value 5 ({valued}): {tail}" in found
    # down a chain: the file that stated the value, not the base in between
    write(tmp_path / "middle.toml", 'base = "valued.toml"\n[simulation]\nstop = 10.0\n')
    top = write(tmp_path / "top.toml", 'base = "middle.toml"\n[parameters]\n"sled.eta" = 0.1\n')
    assert f"{top}: parameters: a table cannot be merged over the base's value 5 ({valued}): {tail}" in problems_of(top)


def test_bad_bases_are_bad_input_through_the_command_line_every_problem_listed(tmp_path, capsys):
    chained = write(tmp_path / "chained.toml", 'base = "missing.toml"\nbase_typo = 1\n')
    assert main(["validate", str(chained), "--no-build"]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert f"{chained}: base: {tmp_path / 'missing.toml'}: base scenario file not found" in err
    assert "base_typo: unknown table" in err and "Traceback" not in err
    with pytest.raises(ScenarioError) as exc:
        load_scenario(chained)
    assert len(exc.value.problems) >= 3  # the base, the unknown key, the missing [simulation]


def test_the_reference_reads_the_merged_scenario(tmp_path):
    from orchestrator.api import run_reference_scenario

    path = on_paper(tmp_path, "[simulation]\nstop = 0.2\noutput_interval = 0.05\n")
    ref = run_reference_scenario(path)
    assert list(ref.time) == pytest.approx([0.0, 0.05, 0.1, 0.15, 0.2])
    assert ref.columns["follower.body.x"][0] == 70.0  # the base's vehicles


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.slow
def test_a_run_and_a_reference_record_the_chain_of_files_with_their_hashes(tmp_path, capsys):
    mid = write(tmp_path / "mid.toml", f'base = "{PAPER}"\n[simulation]\nstop = 60.0\n')
    top = write(tmp_path / "top" / "top.toml", 'base = "../mid.toml"\n[simulation]\nstop = 0.2\n')
    expected = [
        {"path": str(top.parent / "../mid.toml"), "sha256": sha(mid)},
        {"path": str(PAPER), "sha256": sha(PAPER)},
    ]
    assert main(["run", str(top), "--out", str(tmp_path / "run"), "-q", "--no-plots"]) == 0
    run = json.loads((tmp_path / "run" / "results.csv.status.json").read_text())["run"]
    assert run["source"] == str(top) and run["source_sha256"] == sha(top) and run["source_bases"] == expected
    assert main(["reference", str(top), "--out", str(tmp_path / "ref"), "-q", "--no-plots"]) == 0
    ref = json.loads((tmp_path / "ref" / "reference.csv.status.json").read_text())["run"]
    assert ref["source_bases"] == expected and ref["stop"] == 0.2
    capsys.readouterr()


def test_a_file_without_a_base_records_an_empty_chain():
    from orchestrator.run_metadata import source_record

    assert source_record(PAPER) == {"source": str(PAPER), "source_sha256": sha(PAPER), "source_bases": []}


# ------------------------------------------------------------------------------------------------------
# the merge as such

KEYS = st.sampled_from(["a", "b", "c", "stop", "x.y"])
LEAVES = st.one_of(
    st.integers(-3, 3), st.floats(allow_nan=False), st.text(max_size=3), st.lists(st.integers(), max_size=2)
)
TABLES = st.recursive(
    st.dictionaries(KEYS, LEAVES, max_size=4),
    lambda inner: st.dictionaries(KEYS, st.one_of(inner, LEAVES), max_size=4),
    max_leaves=12,
)


def leaves(table: dict, prefix: tuple = ()) -> dict[tuple, object]:
    """Every value that is not a table, by its key path (an empty table states no value)."""
    out = {}
    for k, v in table.items():
        out.update(leaves(v, (*prefix, k)) if isinstance(v, dict) else {(*prefix, k): v})
    return out


@settings(max_examples=200, deadline=None, derandomize=True)
@given(TABLES, TABLES)
@example(base={"a": {"a": 0}}, over={"a": {}})  # an empty table over a table keeps the base's keys
def test_merge_properties(base, over):
    assert merge_tables(base, {}) == base and merge_tables({}, base) == base
    assert merge_tables(base, base) == base
    merged = merge_tables(base, over)
    for key, value in leaves(over).items():  # every value the file states wins
        node = merged
        for k in key:
            node = node[k]
        assert node == value
    for key, value in leaves(base).items():  # a value of the base stays unless the file states it or above
        above = [_get(over, key[:i]) for i in range(1, len(key))]
        if _get(over, key) is _MISSING and all(v is _MISSING or isinstance(v, dict) for v in above):
            assert _get(merged, key) == value
    assert merge_tables(merge_tables(base, over), over) == merged  # a second pass changes nothing


_MISSING = object()


def _get(table, key):
    node = table
    for k in key:
        if not isinstance(node, dict) or k not in node:
            return _MISSING
        node = node[k]
    return node


def test_merge_leaves_its_inputs_alone():
    base = {"v": {"l": {"driver": {"t": [0, 3]}, "pos": [1, 2]}}}
    over = {"v": {"l": {"driver": {"t": [0]}}}}
    merged = merge_tables(base, over)
    assert merged == {"v": {"l": {"driver": {"t": [0]}, "pos": [1, 2]}}}
    merged["v"]["l"]["pos"].append(3)
    assert base == {"v": {"l": {"driver": {"t": [0, 3]}, "pos": [1, 2]}}} and over == {
        "v": {"l": {"driver": {"t": [0]}}}
    }


def test_a_sweep_case_changes_with_the_bases_of_its_scenario(tmp_path):
    """A sweep's case id and the hash a worker checks cover the chain: a changed base is a changed case."""
    from orchestrator.sweep import case_id, file_hash, scenario_hash

    base = write(tmp_path / "base.toml", PAPER.read_text())
    top = write(tmp_path / "top" / "top.toml", 'base = "../base.toml"\n')
    assert scenario_hash(PAPER) == file_hash(PAPER)  # no base: the file's own hash, as before
    before = scenario_hash(top)
    assert before not in (file_hash(top), file_hash(base))
    base.write_text(base.read_text().replace("stop = 60.0", "stop = 50.0"))
    assert scenario_hash(top) != before and case_id({}, scenario_hash(top)) != case_id({}, before)
