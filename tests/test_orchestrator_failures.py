"""Runs that stop early: the typed error, what the observers keep, and freed instances."""

from __future__ import annotations

import json

import pytest

from components.errors import SimulationError
from orchestrator.errors import FmuCallError, NonFiniteValueError
from orchestrator.observers import CsvRecorder, MemoryRecorder, Observer, ProgressObserver
from orchestrator.simulation import Simulation
from orchestrator.structure import Component, Connection, build_structure


@pytest.fixture(scope="session")
def fmus(example_fmus):
    return example_fmus


def faulty_chain(fmus, **parameters):
    return build_structure(
        [
            Component("F", fmus["example_faulty"], parameters=parameters),
            Component("G", fmus["example_gain"], parameters={"k": 3.0}),
        ],
        [Connection(("F", "y"), ("G", "u"))],
    )


@pytest.mark.parametrize("algorithm", ["jacobi", "gauss-seidel"])
def test_fmu_error_mid_run(fmus, tmp_path, algorithm):
    csv = tmp_path / "out.csv"
    rec = MemoryRecorder()
    with Simulation(faulty_chain(fmus, fail_time=0.5), 0.1, algorithm, [CsvRecorder(csv), rec]) as sim:
        with pytest.raises(FmuCallError) as err:
            sim.run(1.0)
        assert not sim._instances
    e = err.value
    assert isinstance(e, SimulationError)  # the CLI reports these as "simulation failed" (exit 1)
    assert (e.instance, e.call, e.status_name, e.time) == ("F", "fmi2DoStep", "discard", 0.5)
    assert "deliberate failure: the step to t = 0.6 s passes fail_time = 0.5 s" in e.message
    lines = csv.read_text().splitlines()
    assert lines[0] == "time,F.y,G.y"
    assert [float(line.split(",")[0]) for line in lines[1:-1]] == [0.0, 0.1, 0.2, 0.3, 0.4, 0.5]
    assert lines[-1].startswith(
        "# run stopped at t = 0.5 s (step 5): instance 'F' (example_faulty.fmu): "
        "fmi2DoStep returned discard at t = 0.5 s: "
    )
    status = json.loads((tmp_path / "out.csv.status.json").read_text())
    assert status["completed"] is False and status["stopped_at"] == 0.5 and status["step"] == 5
    assert "deliberate failure" in status["reason"]
    assert rec.completed is False and rec.error is e and len(rec) == 6


@pytest.mark.parametrize("algorithm", ["jacobi", "gauss-seidel"])
def test_nan_crossing_a_connection_is_caught_where_it_appears(fmus, tmp_path, algorithm):
    csv = tmp_path / "nan.csv"
    with Simulation(faulty_chain(fmus, mode=2, fail_time=0.3), 0.1, algorithm, [CsvRecorder(csv)]) as sim:
        with pytest.raises(NonFiniteValueError) as err:
            sim.run(1.0)
    e = err.value
    assert isinstance(e, SimulationError)
    assert (e.variable, e.target, e.time, e.step) == ("F.y", "G.u", 0.3, 3)
    assert str(e) == "non-finite value nan from F.y (connected to G.u) at t = 0.3 s (step 3)"
    lines = csv.read_text().splitlines()
    assert [line.split(",")[0] for line in lines[1:4]] == ["0.0", "0.1", "0.2"]  # every completed point
    assert lines[4:] == ["# run stopped at t = 0.3 s (step 3): " + str(e)]


def test_completed_run_sidecar_and_progress(fmus, tmp_path):
    csv = tmp_path / "ok.csv"
    reports = []
    with Simulation(
        faulty_chain(fmus, fail_time=10.0),
        0.1,
        observers=[CsvRecorder(csv, ["G.y"], interval=5), ProgressObserver(reports.append, 0.0)],
    ) as sim:
        result = sim.run(1.0)
    assert csv.read_text().splitlines() == ["time,G.y", "0.0,0.0", "0.5,1.5", "1.0,3.0"]
    status = json.loads((tmp_path / "ok.csv.status.json").read_text())
    run = status.pop("run")
    # written atomically through a private temporary file, but as readable as the CSV beside it
    assert (tmp_path / "ok.csv.status.json").stat().st_mode == csv.stat().st_mode
    assert status == {
        "completed": True,
        "running": False,
        "stopped_at": 1.0,
        "step": 10,
        "rows": 3,
        "reason": None,
        "interrupted": None,
        "ended_by": [],
        "csv": "ok.csv",
    }
    # the run's metadata: what ran with what (orchestrator/run_metadata.py)
    structure = faulty_chain(fmus, fail_time=10.0)
    assert run["format"] == "traverse-run/1" and run["algorithm"] == "jacobi"
    assert (run["start"], run["stop"], run["step"], run["steps"]) == (0.0, 1.0, 0.1, 10)
    assert set(run["components"]) == {"F", "G"} and run["connections"] == ["F.y -> G.u"]
    for name, entry in run["components"].items():
        assert entry["guid"] == structure.fmus[name].guid and entry["fmu"] == str(structure.component(name).fmu)
    assert run["versions"]["fmpy"] and run["versions"]["pythonfmu"] and run["versions"]["python"]
    assert run["components"]["F"]["parameters"] == {"fail_time": 10.0}
    assert run["components"]["G"]["parameters"] == {"k": 3.0}
    assert reports[-1].done and reports[-1].time == 1.0 and reports[-1].fraction == 1.0
    assert len(reports) == 12 and reports[0].time == 0.0
    assert all(r.real_time_factor > 0 and r.wall_time > 0 for r in reports[1:])
    p = result.profile
    assert set(p.do_step) == {"F", "G"} and p.do_step_calls == {"F": 10, "G": 10}
    assert p.total >= p.exchange + sum(p.do_step.values()) and result.real_time_factor > 0


def test_an_observer_failing_stops_the_run_and_frees_instances(fmus, tmp_path):
    class Broken(Observer):
        def on_step(self, n, t):
            if n == 4:
                raise OSError("disk full")

    csv = tmp_path / "b.csv"
    with Simulation(faulty_chain(fmus, fail_time=10.0), 0.1, observers=[CsvRecorder(csv), Broken()]) as sim:
        with pytest.raises(OSError, match="disk full"):
            sim.run(1.0)
        assert not sim._instances
    assert csv.read_text().splitlines()[-1] == "# run stopped at t = 0.4 s (step 4): disk full"


def test_observers_are_called_at_their_points(fmus):
    """An observer's ``every`` (a recorder's interval, changed after construction too) decides at which
    points its on_step runs; one that does not derive from Observer is called at every point."""

    class Every3(Observer):
        every = 3

        def __init__(self):
            self.points = []

        def on_step(self, n, t):
            self.points.append(n)

    class DuckTyped:  # the observer protocol without the base class
        def __init__(self):
            self.points = []

        def on_setup(self, run):
            pass

        def on_step(self, n, t):
            self.points.append(n)

        def on_end(self, n, t):
            pass

    rec = MemoryRecorder(["F.y"], interval=2)
    rec.interval = 4
    every3, duck = Every3(), DuckTyped()
    with Simulation(faulty_chain(fmus, fail_time=10.0), 0.1, observers=[every3, duck, rec]) as sim:
        sim.run(1.0)
    assert every3.points == [0, 3, 6, 9]
    assert duck.points == list(range(11))
    assert list(rec.time) == pytest.approx([0.0, 0.4, 0.8, 1.0])  # every 4 steps, and the end


def test_unknown_recorded_variable_is_reported_with_a_suggestion(fmus, tmp_path):
    from orchestrator.errors import StructureError

    with Simulation(faulty_chain(fmus), 0.1, observers=[MemoryRecorder(["G.yy"])]) as sim:
        with pytest.raises(StructureError, match=r"G.yy: not an output of the system \(did you mean 'G.y'\?\)"):
            sim.run(1.0)
        assert not sim._instances
