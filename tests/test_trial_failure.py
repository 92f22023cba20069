"""A trial evaluation a member refuses (orchestrator/algorithms/trial.py), on in-memory slaves (tests/fakes.py).

The system of tests/test_algorithms_fake.py: two integrators coupled both ways, a' = b and b' = a, each an
explicit Euler step over its held input; iterated to agreement, each step is the implicit Euler step
a' = (a + h b) / (1 - h^2), b' = (b + h a) / (1 - h^2). A member that refuses some trial evaluations must
leave that recursion unchanged (the iteration recovers from the refusal), and one that refuses every
guess must stop the run with its own error, not an IterationError, at the smallest half of the step.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from pathlib import Path
from types import MappingProxyType

import numpy as np
import pytest
from fakes import FakeSlave, fake_info, fake_structure, stepped

from orchestrator.algorithms import JacobiIterative
from orchestrator.algorithms.coupling import MAX_SPLITS
from orchestrator.errors import FmuCallError, NonFiniteValueError
from orchestrator.fmi import Variable

H = 0.1
H_NS = 100_000_000
STEPS = 6
REFUSED_STEP = 3  # the step whose trials the refusing member turns down
T_REFUSED = REFUSED_STEP * H_NS / 1e9  # its start, as the master computes it from integer time


class Refusing(FakeSlave):
    """A FakeSlave whose doStep from ``T_REFUSED`` answers ``status`` to its first ``times`` calls
    of that step (every call: ``times`` None), taking no step; ``nan`` hands back NaN states instead.
    ``terminates``: a discard reads as a request to end the run (no error logged), as the instances
    read a pythonfmu slave's failed step when its logging is off."""

    def __init__(self, *args, status: int = 2, times: int | None = 1, nan: bool = False, terminates: bool = False):
        super().__init__(*args)
        self.refuse_status, self.times, self.nan, self.terminates = status, times, nan, terminates
        self.refused = 0
        self.refused_at: list[float] = []
        self.held: list[float] = []  # the input held in each doStep of the refused step

    def _do_step(self, component, t, h, no_set_prior) -> int:
        if abs(t - T_REFUSED) < 1e-12:
            self.held.append(self.u[0])
        due = t >= T_REFUSED - 1e-12 and (self.times is None or self.refused < self.times)
        if not due:
            return super()._do_step(component, t, h, no_set_prior)
        self.refused += 1
        self.refused_at.append(t)
        self.calls.append("fmi2DoStep")
        if self.nan:
            self.x = [math.nan] * self.n
            return 0
        message = f"refused the step from {t!r} s"
        if self.terminates:  # what a pythonfmu slave's discard is with logging off: no message at all
            self.last_message = message
        else:  # as our FMUs refuse: an error message, then the status
            self._log(3, None, message.encode())
        return self.refuse_status

    def check_step(self, status: int, t: float) -> None:
        if self.terminates and status == 2:
            self.ended_at = t
            return
        super().check_step(status, t)


def run(a_slave=None, steps=STEPS):
    infos = {"A": fake_info("A"), "B": fake_info("B")}
    structure = fake_structure(infos, [("A.y0", "B.u0"), ("B.y0", "A.u0")])
    slaves = {"A": a_slave or FakeSlave(infos["A"], "A", [1.0]), "B": FakeSlave(infos["B"], "B", [0.0])}
    alg = JacobiIterative(rtol=1e-13)
    return stepped(alg, structure, slaves, H_NS, steps), alg, slaves


def implicit_euler(split: int = 0):
    """The implicit Euler recursion; with ``split``, step REFUSED_STEP taken as the iteration halves a step
    whose guesses are all refused ``split`` times over: h/2^split twice, then h/2^(split-1), ..., h/2."""
    a, b = 1.0, 0.0
    out = [(a, b)]
    for n in range(STEPS):
        steps = [H]
        if n == REFUSED_STEP and split:
            steps = [H / 2**split] + [H / 2**k for k in range(split, 0, -1)]
        for h in steps:
            a, b = (a + h * b) / (1 - h * h), (b + h * a) / (1 - h * h)
        out.append((a, b))
    return out


def flat(pairs):
    return [v for pair in pairs for v in pair]


def refusing(**kw) -> Refusing:
    return Refusing(fake_info("A"), "A", [1.0], **kw)


@pytest.mark.parametrize(
    "kind", [{"status": 2}, {"status": 3}, {"status": 2, "terminates": True}, {"nan": True}], ids=str
)
@pytest.mark.parametrize("times", [1, 2, 5])
def test_a_refused_trial_is_a_guess_rejected_and_the_step_goes_on(kind, times, caplog):
    """Refused once: the retry from the values of t_n converges to the very step. Refused again there, the
    step is halved (nothing else to fall back on), each half iterated from the values of its start."""
    slave = refusing(times=times, **kind)
    with caplog.at_level(logging.DEBUG, logger="traverse"):
        values, alg, slaves = run(slave)
    split = times - 1  # the full step takes two refusals, each half one more
    assert flat(values) == pytest.approx(flat(implicit_euler(split)), rel=1e-12, abs=1e-12)
    assert slave.refused == times and set(slave.refused_at) == {T_REFUSED}
    assert alg.counters.failed_evaluations == times
    assert alg.counters.split_steps == split
    assert slave.ended_at is None  # a refused trial asks nothing of the run, however it reads
    # said once, at the first refusal the run goes on from (a split's refusals are rejected guesses too)
    warnings = [r for r in caplog.records if r.levelno >= logging.WARNING]
    assert [r.name for r in warnings] == ["traverse.orchestrator"]
    assert "a trial evaluation failed" in warnings[0].getMessage() and "group A+B" in warnings[0].getMessage()
    if not kind.get("nan"):  # what the FMU said comes with it
        said = "discard" if kind["status"] == 2 else "error"
        assert f"instance 'A': doStep returned {said}: refused the step from" in warnings[0].getMessage()
    if not kind.get("nan") and not kind.get("terminates"):  # the FMU's own error: a rejected trial's, at DEBUG
        own = [r for r in caplog.records if r.name == "traverse.instance.A"]
        assert len(own) == times and all(r.levelno == logging.DEBUG for r in own)
        assert all("refused the step from" in r.getMessage() and "rejected" in r.getMessage() for r in own)
    assert alg.state == "stepping"


def test_the_first_refused_guess_is_retried_from_the_values_at_t_n():
    """An extrapolated first guess refused: the second evaluation holds the coupling input at the value of
    t_n (where the members were when the step began), not at another extrapolation."""
    slave = refusing(times=1)
    run(slave, steps=REFUSED_STEP + 1)
    exact = implicit_euler()
    b_prev, b_n = exact[REFUSED_STEP - 1][1], exact[REFUSED_STEP][1]
    assert slave.held[0] == pytest.approx(2 * b_n - b_prev, rel=1e-12)  # refused: the extrapolation
    assert slave.held[1] == b_n  # the retry: exactly the value of t_n
    assert slave.held[-1] == pytest.approx(exact[REFUSED_STEP + 1][1], rel=1e-12)  # converged


@pytest.mark.parametrize("status", [2, 3])
def test_a_member_refusing_every_guess_stops_the_run_with_its_own_error_at_the_smallest_half(status, caplog):
    slave = refusing(status=status, times=None)
    with caplog.at_level(logging.DEBUG, logger="traverse"), pytest.raises(FmuCallError) as err:
        run(slave)
    assert err.value.instance == "A" and err.value.call == "fmi2DoStep" and err.value.status == status
    # the FMU's error said as it gave it once, for the evaluation the run stops at; the others dismissed
    own = [r.levelno for r in caplog.records if r.name == "traverse.instance.A"]
    assert own == [logging.DEBUG] * (1 + MAX_SPLITS) + [logging.ERROR]
    assert err.value.message == f"refused the step from {T_REFUSED!r} s"
    assert err.value.time == T_REFUSED
    # the full step: the extrapolated guess and the values of t_n; each half down to 1/2^MAX_SPLITS: one
    # evaluation from the values of its start (nothing else to fall back on)
    assert slave.refused == 2 + MAX_SPLITS
    # the halves are never taken past the first: it is refused
    assert set(slave.refused_at) == {T_REFUSED}


def test_a_member_asking_every_guess_to_end_the_run_ends_it_within_the_step():
    slave = refusing(times=None, terminates=True)
    infos = {"A": slave.info, "B": fake_info("B")}
    structure = fake_structure(infos, [("A.y0", "B.u0"), ("B.y0", "A.u0")])
    alg = JacobiIterative(rtol=1e-13)
    alg.setup(structure, {"A": slave, "B": FakeSlave(infos["B"], "B", [0.0])}, H_NS, 0, STEPS * H_NS)
    alg.initialize()
    for n in range(REFUSED_STEP + 1):
        alg.do_step(n)
    assert slave.ended_at == T_REFUSED  # what a master without iteration reads from the same answer
    assert slave.refused == 2 + MAX_SPLITS  # and not one doStep more once it asked


def test_nan_values_every_guess_stop_the_run_naming_the_source():
    slave = refusing(times=None, nan=True)
    with pytest.raises(NonFiniteValueError) as err:
        run(slave)
    assert err.value.variable in ("A.y0", "B.y0") and math.isnan(err.value.value)


def test_a_fatal_status_is_never_retried():
    slave = refusing(status=4, times=1)
    with pytest.raises(FmuCallError) as err:
        run(slave)
    assert err.value.status == 4 and slave.refused == 1


class Flipping(FakeSlave):
    """A FakeSlave with an Integer output ``mode`` (0), whose second evaluation of the step from
    ``T_REFUSED`` answers a wild ``y0`` (1e6, where the states are of order one) with ``mode`` 1: a guess
    gone far off that also flipped a decision, as the heavy sled's clutch broke away under a wild torque."""

    MODE_VR = 2

    def __init__(self, *args):
        super().__init__(*args)
        self.evaluations = 0
        self.wild = False

    def _do_step(self, component, t, h, no_set_prior) -> int:
        self.wild = False
        if abs(t - T_REFUSED) < 1e-12:
            self.evaluations += 1
            self.wild = self.evaluations == 2
        return super()._do_step(component, t, h, no_set_prior)

    def _get(self, component, vrs, n, values) -> int:
        reals = [vr for vr in vrs if vr != self.MODE_VR]
        got = [0.0] * len(reals)
        status = super()._get(component, reals, len(reals), got)
        answers = iter(got)
        for j, vr in enumerate(vrs):  # each value where its reference asked, whatever the order
            values[j] = int(self.wild) if vr == self.MODE_VR else 1e6 if self.wild else next(answers)
        return status


class Recording(FakeSlave):
    """A FakeSlave that keeps the input it holds in each doStep of the step from ``T_REFUSED``."""

    def __init__(self, *args):
        super().__init__(*args)
        self.held: list[float] = []

    def _do_step(self, component, t, h, no_set_prior) -> int:
        if abs(t - T_REFUSED) < 1e-12:
            self.held.append(self.u[0])
        return super()._do_step(component, t, h, no_set_prior)


def test_a_guess_gone_far_off_that_flips_a_decision_is_backed_off_from_the_best_guess():
    """After the flipped evaluation whose residual is 1e6 of the scales, the next guess is relaxed from the
    step's best guess (the first), not taken from the wild answer: the held input stays of order one."""
    a_info = fake_info("A")
    mode = Variable("mode", Flipping.MODE_VR, "Integer", "output", "discrete", None, None, None)
    a_info = dataclasses.replace(a_info, variables=MappingProxyType({**a_info.variables, "mode": mode}))
    infos = {"A": a_info, "B": fake_info("B")}
    structure = fake_structure(infos, [("A.y0", "B.u0"), ("B.y0", "A.u0")])
    a, b = Flipping(a_info, "A", [1.0]), Recording(infos["B"], "B", [0.0])
    alg = JacobiIterative(rtol=1e-13, switch_step=0.0)
    values = stepped(alg, structure, {"A": a, "B": b}, H_NS, STEPS)
    assert a.evaluations >= 3 and alg.counters.failed_evaluations == 0
    after_wild = b.held[2]  # B holds the guess of A.y0: the third evaluation's follows the wild second
    exact = implicit_euler()
    assert abs(after_wild - exact[REFUSED_STEP + 1][0]) < 0.5, b.held[:4]
    assert flat(values) == pytest.approx(flat(exact), rel=1e-9, abs=1e-9)


@pytest.mark.slow
def test_the_heavy_sled_at_40_ms_backs_off_a_wild_guess_whatever_the_fmus_logging(project_fmu_dir, caplog):
    """The regression, twice over. At 40 ms (the error estimate's companion of the shipped 20 ms) the heavy
    sled's iteration at 20.68 s takes a secant step 4e6 times the sources' scales away (a residual of 4e19
    of them), which also breaks the leader's clutch away. That flip used to drop the best guess, so the
    iteration went on from the wild one, to 1e120 and a sprocket torque of 1e123 N m that the body
    refused ("Numerical result out of range"): with the FMUs' logging on that once aborted the run, with
    it off it left a request to end the run behind, and when refusals were mended it still cost 24
    refused evaluations, 48 error lines, and a halved step. Now the guess gone far off is backed off from
    the best one: nothing is refused, nothing is said, and logging on or off, value for value the same."""
    from orchestrator.api import load_experiment
    from orchestrator.experiment import run_experiment
    from orchestrator.observers import MemoryRecorder

    path = Path(__file__).resolve().parents[1] / "scenarios" / "regimes" / "firm_heavy_sled.toml"
    # 40 evaluations before a halving, as when it was found (at the default 24 that iteration halves first)
    options = {"max_iterations": 40}
    exp = load_experiment(
        path, fmu_dir=project_fmu_dir, step=0.04, output_interval=0.04, stop=21.0, algorithm_options=options
    )
    runs = {}
    for logging_on in (True, False):
        rec = MemoryRecorder()
        with caplog.at_level(logging.DEBUG, logger="traverse"):
            result = run_experiment(exp, [rec], logging_on=logging_on)
        runs[logging_on] = (result, rec)
        if logging_on:
            loud = [r.getMessage()[:200] for r in caplog.records if r.levelno >= logging.WARNING]
            assert loud == []
            assert not any("out of range" in r.getMessage() for r in caplog.records)
        caplog.clear()
    (on, rec_on), (off, rec_off) = runs[True], runs[False]
    assert on.stop_time == off.stop_time == 21.0 and not on.ended_by and not off.ended_by
    assert on.profile.failed_evaluations == off.profile.failed_evaluations == 0
    assert rec_on.columns == rec_off.columns
    assert np.array_equal(rec_on.time, rec_off.time) and len(rec_on.time) == 526
    for name in rec_on.columns:
        assert np.array_equal(rec_on[name], rec_off[name]), name
