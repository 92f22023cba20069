"""Upstream subsystems recorded once and replayed (orchestrator.upstream, orchestrator.fmi.recorded, the
sweeps' sharing): a replayed run gives the floats of the whole run, bit for bit, on every master that
allows it; what cannot be replayed is refused with its reason; fingerprints tell subsystems apart."""

from __future__ import annotations

from pathlib import Path

import pytest

from orchestrator import upstream
from orchestrator.api import load_experiment
from orchestrator.errors import OrchestratorError
from orchestrator.experiment import run_experiment
from orchestrator.fmi.recorded import Recording
from orchestrator.observers import MemoryRecorder

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "scenarios" / "leader_follower.toml"
CONVOY = ROOT / "scenarios" / "convoy_8.toml"
LEADER = ("leader.engine", "leader.clutch_transmission", "leader.steering", "leader.body", "leader.controller")
D_LA = "vehicles.follower.parameters.control.D_LA"


def _paper(stop: float, **kw):
    overrides = kw.pop("overrides", {D_LA: 20.0})
    return load_experiment(PAPER, stop=stop, overrides=overrides, **kw)


def _everything(experiment):
    rec = MemoryRecorder(None, interval=1)
    run_experiment(experiment, [rec])
    return rec


def _bits(rec, column):
    return rec[column].tobytes()


def _same_floats(experiment, members):
    recording = upstream.record(experiment, members)
    whole, replay = _everything(experiment), _everything(upstream.replayed(experiment, recording))
    assert whole.time.tobytes() == replay.time.tobytes()
    differ = [c for c in whole.columns if _bits(whole, c) != _bits(replay, c)]
    assert differ == [], differ
    return recording, whole


def test_the_paper_runs_the_same_with_its_leader_replayed():
    """The shipped master (Gauss-Seidel iterated, 20 ms) to 4 s: every output of both tractors, the
    replayed leader's too, the same bits as the whole run."""
    experiment = _paper(4.0)
    assert upstream.upstream_sets(experiment.structure) == [frozenset(LEADER)]
    assert upstream.shareable(experiment, LEADER) == ""
    recording, whole = _same_floats(experiment, LEADER)
    assert recording.points == 201 and recording.components == tuple(
        n for n in experiment.structure.names if n in LEADER
    )
    assert len(recording.series) == sum(len(experiment.structure.fmus[n].outputs) for n in LEADER)
    # the follower reacts to the leader: the recording is the one the follower saw, not a constant
    assert whole["follower.body.speed"].std() > 0 and len(set(recording.series["leader.body.x"])) > 100


@pytest.mark.slow
@pytest.mark.parametrize(
    ("algorithm", "step", "stop"),
    [
        ("gauss-seidel-iterative", None, 25.0),  # through the leader's turn at 20 s and its shifts
        ("jacobi-iterative", None, 25.0),
        ("gauss-seidel", 0.002, 3.0),
        ("jacobi", 0.002, 3.0),
    ],
)
def test_every_master_that_allows_it_gives_the_same_bits(algorithm, step, stop):
    experiment = _paper(stop, algorithm=algorithm, step=step)
    assert upstream.shareable(experiment, LEADER) == ""
    _same_floats(experiment, LEADER)


@pytest.mark.parametrize("algorithm", ["jacobi-extrapolated", "gauss-seidel-extrapolated"])
def test_the_extrapolating_masters_are_refused(algorithm):
    """They hold every coupling's step when a discrete output anywhere changes: the leader's run depends
    on the follower's shifts there (measured: 53 of 75 outputs differ), so no subsystem is shareable."""
    experiment = _paper(1.0, algorithm=algorithm, step=0.002)
    assert "anywhere in the system" in upstream.shareable(experiment, LEADER)


def test_what_reads_a_feedthrough_output_or_feeds_the_subsystem_is_refused(monkeypatch):
    experiment = _paper(1.0)
    # the follower's tractor is not closed upstream: its controller reads the leader
    follower = [n for n in experiment.structure.names if n.startswith("follower.")]
    assert "takes an input from outside" in upstream.shareable(experiment, follower)
    # an output the follower reads that would depend on an input directly: its value inside a step
    # depends on when it is read, which a recording of the communication points does not hold
    info = experiment.structure.fmus["leader.body"]
    feedthrough = type(info).feedthrough

    def declared(self, output, initial=False):
        if self is info and output == "speed":
            return ("sprocket_torque_left",)
        return feedthrough(self, output, initial)

    monkeypatch.setattr(type(info), "feedthrough", declared)
    assert (
        upstream.shareable(experiment, LEADER) == "leader.body.speed is read outside and depends directly on an input"
    )


def test_a_convoys_prefixes_are_its_upstream_sets():
    experiment = load_experiment(CONVOY, stop=1.0)
    structure = experiment.structure
    sets = upstream.upstream_sets(structure)
    vehicles = [n.split(".")[0] for n in structure.names if n.endswith(".body")]
    assert [len(s) for s in sets] == [5 * k for k in range(1, len(vehicles))]
    assert all(a < b for a, b in zip(sets, sets[1:]))  # each tractor follows the one before it
    # every prefix may be replayed: a follower's gear command follows its leader's only at the
    # initialization (its initial dependencies), which an exchange reads after setting them, as recorded
    assert [upstream.shareable(experiment, tuple(s)) for s in sets] == [""] * len(sets)
    info = structure.fmus["follower3.controller"]
    assert info.feedthrough("gear_command") == () and info.feedthrough("gear_command", initial=True) == ("leader_gear",)


@pytest.mark.slow
@pytest.mark.parametrize(("algorithm", "step", "stop"), [("gauss-seidel-iterative", None, 9.0), ("jacobi", 0.002, 1.0)])
def test_a_convoys_first_tractors_replayed_give_the_same_bits(algorithm, step, stop):
    """convoy_8 through the leader's shifts at 3 and 8 s, which every follower's gear command follows:
    its first seven, four and two tractors replayed, every output of all eight the whole run's bits."""
    experiment = load_experiment(CONVOY, stop=stop, algorithm=algorithm, step=step)
    sets = upstream.upstream_sets(experiment.structure)
    for k in (7, 4, 2):
        members = tuple(n for n in experiment.structure.names if n in sets[k - 1])
        _same_floats(experiment, members)


def test_fingerprints_tell_the_subsystems_apart():
    base = upstream.fingerprint(_paper(4.0), LEADER)
    # what the leader does not see: the follower's look-ahead
    assert upstream.fingerprint(_paper(4.0, overrides={D_LA: 30.0}), LEADER) == base
    # what it does see: its own parameters, the terrain, the time grid, the master and its options
    for other in (
        _paper(4.0, overrides={D_LA: 20.0, "vehicles.leader.parameters.control.Kp_theta": 3.0}),
        _paper(4.0, overrides={D_LA: 20.0, 'parameters."terrain.phi_deg"': 18.0}),
        _paper(4.2),
        _paper(4.0, algorithm="jacobi-iterative"),
        _paper(4.0).replace(algorithm_options={"rtol": 1e-4}),
    ):
        assert upstream.fingerprint(other, LEADER) != base


def test_a_recording_of_another_subsystem_is_not_replayed():
    from orchestrator.sweep.shared import replay_into

    experiment = _paper(1.0)
    recording = upstream.record(experiment, LEADER)
    other = _paper(1.0, overrides={D_LA: 20.0, 'parameters."terrain.phi_deg"': 18.0})
    assert replay_into(other, recording) == (other, "")
    replayed, said = replay_into(_paper(1.0, overrides={D_LA: 40.0}), recording)
    assert replayed.recorded is recording and said.startswith("leader.engine, ") and recording.fingerprint[:12] in said


def test_a_recording_is_checked_where_it_is_used():
    from orchestrator.fmi.recorded import RecordedSlave

    experiment = _paper(0.1)
    recording = upstream.record(experiment, LEADER)
    info = experiment.structure.fmus["leader.body"]
    slave = RecordedSlave(info, "leader.body", recording)
    x = next(v.value_reference for v in info.outputs if v.name == "x")
    assert slave.get_real([x]) == [recording.series["leader.body.x"][0]]
    assert slave.do_step(0.0, 0.02) and slave.get_real([x]) == [recording.series["leader.body.x"][1]]
    with pytest.raises(OrchestratorError, match="past its recording's last point"):
        slave.do_step(0.1, 0.02)
    with pytest.raises(OrchestratorError, match="are not outputs"):
        slave.get_real([next(v.value_reference for v in info.inputs)])
    partial = {k: v for k, v in recording.series.items() if k != "leader.body.x"}
    with pytest.raises(OrchestratorError, match="no values of leader.body's output"):
        RecordedSlave(info, "leader.body", Recording(recording.fingerprint, LEADER, 0.0, 0.02, 6, partial))
    with pytest.raises(OrchestratorError, match="other than 7 values"):
        Recording("f" * 64, LEADER, 0.0, 0.02, 7, recording.series)


def test_a_recording_that_cannot_be_made_is_none_and_its_cases_run_whole():
    """record_task never raises: another fingerprint on the worker, the sweep's timeout, a scenario the
    worker cannot read each give None (the cases then run whole and report their own outcome)."""
    from orchestrator.sweep import case_spec, load_sweep
    from orchestrator.sweep.shared import plan, record_task

    sweep = load_sweep(ROOT / "scenarios" / "sweeps" / "smoke.toml")
    cases = sweep.cases()
    shared = plan(sweep, cases)
    first = shared[cases[0].case_id]
    spec = case_spec(sweep, cases[0])
    recording = record_task(spec, first.members, first.fingerprint)
    assert isinstance(recording, Recording) and recording.fingerprint == first.fingerprint
    assert record_task(spec, first.members, "0" * 64) is None
    assert record_task({**spec, "timeout": 1e-9}, first.members, first.fingerprint) is None
    assert record_task({**spec, "scenario": ("absolute", "/no/such/scenario.toml")}, first.members, "0" * 64) is None
