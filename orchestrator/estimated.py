"""A run with its error estimate (:mod:`orchestrator.estimate`), and a run to a tolerance: the step halved
until the estimate meets it.

``run_estimated`` starts the companion at twice the step (:mod:`orchestrator.companion`), runs the
experiment with the caller's observers and a recorder of the estimate's columns, and compares the two.
With a ``tolerance`` (a fraction of the budget: 0.5 asks every signal's estimate to be within half its
limit) a run whose largest estimate exceeds it is run again at half the step, and the run before becomes
the new one's companion (it is exactly its run at twice the step), so each halving costs one run. It stops
at the first step that meets the tolerance, or after ``MAX_HALVINGS`` halvings (a sixteenth of the step
asked for: a run that needs more has a problem a smaller step does not solve), and the results of its last
run are the ones kept. The estimate itself never stops a run: without one (an SSP system without
tractors) the run goes on and ``note`` says why.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from components.errors import TraverseError

from .companion import CompanionLost, CompanionRun
from .errors import ScenarioError
from .estimate import ErrorEstimate, NoEstimate, NotApplicable, Series, estimate_error, plan_estimate, sharpened
from .experiment import Experiment, run_experiment
from .interrupt import RunInterrupted
from .observers import MemoryRecorder, Observer
from .simulation import RunResult
from .study_budget import DEFAULT_BUDGET, Limit

MAX_HALVINGS = 4


@dataclass
class EstimatedRun:
    result: RunResult
    experiment: Experiment  # as run last: its step is the one the kept results have
    estimate: ErrorEstimate | None
    note: str | None = None  # why there is no estimate, or why it covers less than the run
    tolerance: float | None = None
    attempts: list[ErrorEstimate] = field(default_factory=list)  # every run's estimate, the kept one last
    companion_cpu_time: float = 0.0
    applicable: bool = True  # False: the system has none of the budget's signals (no tractor)

    @property
    def within_tolerance(self) -> bool | None:
        if self.tolerance is None or self.estimate is None:
            return None
        return self.estimate.largest.ratio <= self.tolerance


def run_estimated(
    experiment: Experiment,
    observers: Callable[[Experiment], Sequence[Observer]],
    *,
    budget: Sequence[Limit] = DEFAULT_BUDGET,
    tolerance: float | None = None,
    on_attempt: Callable[[ErrorEstimate, Experiment | None], None] | None = None,
    on_check: Callable[[ErrorEstimate, float], None] | None = None,
) -> EstimatedRun:
    """Run ``experiment`` with ``observers(experiment)`` (fresh for every run of the tolerance's ladder) and
    estimate its error; ``on_attempt(estimate, next)`` hears of every run's estimate and of the experiment
    run next (None: this one is kept), ``on_check(estimate, half_step)`` of a check at half the step
    before it runs."""
    run = experiment
    previous: Series | None = None  # the last run's recording: the companion of the next, at half its step
    attempts: list[ErrorEstimate] = []
    companion_cpu = 0.0
    for halving in range(MAX_HALVINGS + 1):
        try:
            plan = plan_estimate(run, budget)
        except NoEstimate as exc:
            result = run_experiment(run, list(observers(run)))
            applicable = not isinstance(exc, NotApplicable)
            return EstimatedRun(result, run, None, str(exc), tolerance, attempts, companion_cpu, applicable)
        companion = CompanionRun(plan).start() if previous is None else None
        recorder = MemoryRecorder(plan.columns, interval=run.recording_interval)
        try:
            result = run_experiment(run, [*observers(run), recorder])
            if companion is not None:
                done = companion.result()
                other, error, companion_cpu = done.series, done.error, companion_cpu + done.cpu_time
            else:
                assert previous is not None
                other, error = previous, None
        except CompanionLost as exc:
            return EstimatedRun(result, run, None, f"no error estimate: {exc}", tolerance, attempts, companion_cpu)
        finally:
            if companion is not None:
                companion.cancel()
        try:
            estimate = estimate_error(
                plan, Series.of(recorder), other, step=run.step, stop=result.stop_time, companion_error=error
            )
        except NoEstimate as exc:
            return EstimatedRun(result, run, None, str(exc), tolerance, attempts, companion_cpu)
        attempts.append(estimate)
        finer = None
        if tolerance is not None and estimate.largest.ratio > tolerance and halving < MAX_HALVINGS:
            finer = _at_half_step(run)
        if on_attempt is not None:
            on_attempt(estimate, finer)
        if finer is None:
            if estimate.caveats:
                if on_check is not None:
                    on_check(estimate, run.step / 2)
                estimate = _checked_at_half_step(estimate, plan, Series.of(recorder), run)
                attempts[-1] = estimate
            note = None if estimate.complete else f"the error estimate ends at {estimate.until:g} s"
            return EstimatedRun(result, run, estimate, note, tolerance, attempts, companion_cpu)
        previous, run = Series.of(recorder), finer
    raise AssertionError("unreachable: the last halving returns")


def _at_half_step(run: Experiment) -> Experiment | None:
    """``run`` at half its step; None where half the step is no longer a whole number of nanoseconds."""
    try:
        return run.replace(step=run.step / 2)
    except ScenarioError:
        return None


def _checked_at_half_step(estimate: ErrorEstimate, plan, recorded: Series, run: Experiment) -> ErrorEstimate:
    """Where a limit moves with the step, the estimate checked against a run at half the step (recording
    only the estimate's columns; :func:`orchestrator.estimate.sharpened`). Its cost (about twice the run's)
    is paid only there; a half step that is not a whole number of nanoseconds, or a run that fails, leaves
    the estimate as it was (its caveat still says it may be low)."""
    half = _at_half_step(run)
    if half is None:
        return estimate
    recorder = MemoryRecorder(plan.columns, interval=half.recording_interval)
    try:
        run_experiment(half, [recorder], logging_on=False)
    except RunInterrupted:  # a signal stops the command, as during the run itself (--timeout: the check ends)
        raise
    except TraverseError:
        return estimate
    try:
        return sharpened(estimate, plan, recorded, Series.of(recorder), half.step)
    except NoEstimate:
        return estimate
