"""The one experiment path: TOML scenarios and SSP systems load into the same Experiment, which every
caller runs with run_experiment."""

from __future__ import annotations

import os
import tomllib
from pathlib import Path

import pytest

from components.fmu.build import DEFAULT_FMU_DIR, build_all
from components.parameters import load_parameters
from orchestrator.api import load_experiment, run_scenario
from orchestrator.errors import ScenarioError
from orchestrator.experiment import run_experiment
from orchestrator.observers import MemoryRecorder

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "leader_follower.toml"
BENCH = ROOT / "scenarios" / "ssp" / "ecos_engine_bench"


@pytest.fixture(scope="module", autouse=True)
def project_fmus():
    build_all(DEFAULT_FMU_DIR, only_stale=True)  # the scenarios name fmus/ relative to the project


def test_a_scenario_loads_with_its_own_settings_and_the_overrides():
    sim = tomllib.loads(SCENARIO.read_text())["simulation"]
    exp = load_experiment(SCENARIO, stop=1.0, algorithm="gauss-seidel")
    assert (exp.start, exp.stop, exp.step, exp.output_interval) == (
        sim["start"],
        1.0,
        sim["step"],
        sim["output_interval"],
    )
    assert exp.algorithm == "gauss-seidel" and exp.source == SCENARIO
    assert exp.sample_time == load_parameters()["scenario"]["Ts"]
    assert exp.recording_interval == round(sim["output_interval"] / sim["step"])
    assert {c.name for c in exp.structure.components} >= {"leader.body", "follower.controller"}
    smaller = exp.replace(step=0.01)
    assert smaller.step == 0.01 and exp.step == sim["step"] and smaller.recording_interval == 2


def test_an_ssp_system_loads_into_the_same_experiment():
    exp = load_experiment(BENCH, stop=0.5)
    assert exp.stop == 0.5 and exp.sample_time is None and exp.source == BENCH
    # the bench's own annotation: 1 ms steps, a row every 20 ms
    assert (exp.step, exp.output_interval, exp.recording_interval) == (0.001, 0.02, 20)


def test_a_masters_options_are_checked_with_the_experiment_every_problem_at_once():
    """The API, sweeps, the study and the command line share the check, before anything runs: an option
    the master does not take names the closest it does and the masters that take it, and the values its
    class refuses come in the same error."""
    with pytest.raises(ScenarioError) as caught:
        load_experiment(SCENARIO, stop=1.0, algorithm_options={"rtl": 1e-5, "theta": 0.2, "reuse": -1})
    problems = caught.value.problems
    assert len(problems) == 2 and str(SCENARIO) in str(caught.value)
    assert problems[0].startswith("master option 'rtl': the master gauss-seidel-iterative does not take it")
    assert "did you mean 'rtol'?" in problems[0]
    assert "theta 0.2: expected a number in [0.5, 1]" in problems[1] and "reuse -1" in problems[1]
    with pytest.raises(ScenarioError, match="jacobi does not take it .it takes none.; jacobi-iterative and"):
        load_experiment(SCENARIO, stop=1.0, algorithm="jacobi", algorithm_options={"max_iterations": 3})
    exp = load_experiment(SCENARIO, stop=1.0, algorithm_options={"rtol": 1e-5, "predictor": "hold"})
    assert dict(exp.algorithm_options) == {"rtol": 1e-5, "predictor": "hold"}
    with pytest.raises(ScenarioError, match="predictor 'cubic'"):  # replace() validates again
        exp.replace(algorithm_options={"predictor": "cubic"})


@pytest.mark.slow
def test_run_scenario_is_run_experiment_with_the_scenarios_recording_interval():
    names = ["leader.body.speed", "follower.controller.longitudinal_error"]
    _, memory = run_scenario(SCENARIO, stop=0.4, variables=names)
    exp = load_experiment(SCENARIO, stop=0.4)
    rec = MemoryRecorder(names, interval=exp.recording_interval)
    result = run_experiment(exp, [rec])
    assert result.steps == round(0.4 / exp.step) and result.algorithm == exp.algorithm
    assert rec.time.tolist() == memory.time.tolist()
    for n in names:
        assert list(rec[n]) == list(memory[n])


def test_a_scenario_run_is_a_dataframe_for_a_notebook_and_unpacks_as_before():
    names = ["leader.body.speed", "leader.engine.speed"]
    run = run_scenario(SCENARIO, stop=0.2, variables=names)
    result, memory = run
    assert result is run.result and memory is run.recorder
    frame = run.series
    assert list(frame.columns) == names and frame.index.name == "time"
    assert frame.index.tolist() == memory.time.tolist()
    assert frame["leader.engine.speed"].tolist() == list(memory["leader.engine.speed"])
    assert run.units == {"leader.body.speed": "m/s", "leader.engine.speed": "rad/s"}
    meta = run.metadata
    assert meta["stop"] == 0.2 and meta["steps"] == result.steps and meta["algorithm"] == run.experiment.algorithm
    assert meta["fmus"]["leader.body"].endswith("body.fmu")


def test_a_convoys_fmus_are_read_once_for_their_parameters(monkeypatch):
    """convoy_8's 40 instances share six FMU files: each description is read once for its parameters,
    and again only when the file changes."""
    from orchestrator import expand

    read = []
    real = expand._read_parameter_starts
    monkeypatch.setattr(expand, "_read_parameter_starts", lambda path: read.append(path) or real(path))
    expand.PARAMETER_STARTS.clear()
    exp = load_experiment(ROOT / "scenarios" / "convoy_8.toml", stop=1.0)
    assert len(exp.structure.components) == 40
    assert len(read) == len(set(read)) == 6
    load_experiment(ROOT / "scenarios" / "convoy_8.toml", stop=1.0)
    assert len(read) == 6
    changed = read[0]
    st = changed.stat()
    try:
        os.utime(changed, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))  # as a rebuild would
        load_experiment(ROOT / "scenarios" / "convoy_8.toml", stop=1.0)
    finally:
        os.utime(changed, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert read[6:] == [changed]
