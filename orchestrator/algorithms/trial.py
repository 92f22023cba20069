"""A trial evaluation of an iterated step that failed: what the iterated masters do with an FMU's refusal.

An evaluation of an iterated step runs the group's members from a saved state under a guess of the
coupling values, and the guess may be wild (a secant step far off, the torque of a sprocket at 1e123 N m).
A member may then refuse the step (fmi2Discard: our FMUs when the physics leaves its range, or "numerical
result out of range"; fmi2Error), or hand back a NaN that the exchange refuses to pass on. Such an
evaluation is a guess that failed, not the end of the run: FMI 2.0 lets a master restore a saved state after
fmi2Discard and fmi2Error (section 2.1.3) and try again, and the iteration does, from its best guess, as
for a diverging one (iterative.py). Only a trial that fails at every guess and at the smallest split ends
the run, with what the FMU said (:meth:`TrialFailure.final`).

Why not read the status as every other step does: a pythonfmu slave's failed step is fmi2Discard, which
reads as a request to end the run when no error message came with it, and pythonfmu passes its messages
only with logging on. Read that way, the same guess aborted a run with logging on and was waved through,
leaving its request behind, with it off (the companion of the error estimate runs with logging off). Here
the iteration takes the same path either way; logging decides only what the final message says.
"""

from __future__ import annotations

import logging
from time import perf_counter_ns
from typing import Any

from ..errors import FmuCallError, NonFiniteValueError

_LOG = logging.getLogger("traverse.orchestrator")
_RETRYABLE = (2, 3)  # fmi2Discard, fmi2Error: a saved state may be restored after either (fmi2Fatal: never)


class TrialFailure:
    """What made one trial evaluation fail: a member's doStep status (``op``, ``status``) or the exception
    its exchange raised (``error``), at ``time``."""

    __slots__ = ("op", "status", "error", "time")

    def __init__(self, time: float, op: Any = None, status: int = 0, error: Exception | None = None):
        self.time, self.op, self.status, self.error = time, op, status, error

    @property
    def where(self) -> str:
        if self.error is not None:
            return str(self.error)
        inst = self.op.instance
        said = f": {inst.last_message}" if getattr(inst, "last_message", "") else ""  # the FMU's own words, if logged
        return f"instance '{inst.name}': doStep returned {'discard' if self.status == 2 else 'error'}{said}"

    def final(self) -> None:
        """The trial failed at every guess and at the smallest split: raise what the FMU said, as a step
        of a master without iteration would (FmuCallError, NonFiniteValueError), or, for a member asking
        to end the run (fmi2Discard with fmi2Terminated and no error logged), mark the request and return."""
        if self.error is not None:
            raise self.error
        self.op.instance.check_step(self.status, self.time)


def trial_step(counters: Any, op: Any, t: float, h: float) -> TrialFailure | None:
    """One counted doStep of a trial evaluation: None, or the failure (a discard or an error) the
    iteration recovers from. A warning is logged and fmi2Fatal raised, as for every other step."""
    t0 = perf_counter_ns()
    status = op.fn(op.component, t, h, 0)  # 0: a state before this point may be set again
    counters.step_ns[op.index] += perf_counter_ns() - t0
    counters.step_calls[op.index] += 1
    if not status:
        return None
    if status in _RETRYABLE:
        return TrialFailure(t, op, status)
    op.instance.check_step(status, t)
    return None


def exchange_failure(exc: Exception, t: float) -> TrialFailure:
    """The failure of a trial's exchange (a non-finite value, a get or set returning discard or error), or
    ``exc`` raised again if no restore can undo it (fmi2Fatal)."""
    if isinstance(exc, NonFiniteValueError) or (isinstance(exc, FmuCallError) and exc.status in _RETRYABLE):
        return TrialFailure(t, error=exc)
    raise exc


def log_recovered(group: tuple[str, ...], start: float, h: float, failure: TrialFailure, *, first: bool) -> None:
    """Say why a run goes on after an FMU refused a trial: that evaluation was a trial, and was rejected. A
    warning for the ``first`` of an interval's iteration; its later ones at DEBUG (a wild guess is often
    backed off from over many evaluations, and one line says what happened). What the FMU itself logged
    during a rejected trial is said at DEBUG too (``fmi.instance.HeldMessages``)."""
    _LOG.log(
        logging.WARNING if first else logging.DEBUG,
        "group %s, step from t = %r s over %r s: a trial evaluation failed (%s); the guess is rejected and the "
        "step iterated on from a better one%s",
        "+".join(group),
        start,
        h,
        failure.where,
        " (what the FMUs said about rejected guesses: at DEBUG, --verbose)" if first else "",
    )
