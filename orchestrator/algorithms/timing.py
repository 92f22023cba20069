"""Time on the integer grid and what a master counts: the step counters and the run's profile."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from ..errors import OrchestratorError

NS_PER_S = 1_000_000_000


def to_ns(seconds: float, what: str) -> int:
    """Seconds as integer nanoseconds; a value that is not a whole number of nanoseconds is an error."""
    if isinstance(seconds, bool) or not isinstance(seconds, (int, float)) or not math.isfinite(seconds):
        raise OrchestratorError(f"{what} {seconds!r}: expected a finite number of seconds")
    exact = seconds * NS_PER_S
    if not abs(exact) < 2.0**63:
        raise OrchestratorError(f"{what} {seconds!r} s is beyond what integer time counts (about 292 years, in ns)")
    ns = round(exact)
    if abs(ns - exact) > 1e-3 + 1e-12 * abs(exact):
        raise OrchestratorError(f"{what} {seconds!r} s is not a whole number of nanoseconds (time is counted in ns)")
    return ns


@dataclass(kw_only=True)
class IterationCounts:
    """What the iterated masters count (zero for the others), in the counters and in the profile."""

    iterations: int = 0  # evaluations of iterated coupling groups (each: restore, step, exchange)
    iterated_steps: int = 0  # group steps iterated to convergence
    held_steps: int = 0  # group steps taken once with every input held at t_n (decisions kept flipping)
    event_steps: int = 0  # group steps begun with a micro-step for a discrete input change
    split_steps: int = 0  # iterated group steps (or halves of them) that did not converge and were halved
    refined_steps: int = 0  # iterated group intervals taken again in internal steps for a switch inside
    failed_evaluations: int = 0  # evaluations a member refused (a discard, an error, a NaN): trial.py


@dataclass
class Counters(IterationCounts):
    """What a master counts while it runs (wall times in ns)."""

    step_ns: list[int] = field(default_factory=list)  # per component: wall time in the doSteps timed
    step_calls: list[int] = field(default_factory=list)  # every doStep
    untimed_calls: list[int] = field(default_factory=list)  # doSteps of steps the sampled profile skipped
    exchange_ns: int = 0  # exchanges timed every time (set-up, iterated groups, deferred reads)
    sampled_exchange_ns: int = 0  # a step's own exchanges (in its sweep and at its point), timed steps only
    steps: int = 0
    timed_steps: int = 0
    state_ns: int = 0  # saving and restoring FMU states (iterative algorithms)

    def do_step_seconds(self, i: int) -> float:
        """Component i's doStep time: what was timed, scaled to every call."""
        timed = self.step_calls[i] - self.untimed_calls[i]
        return self.step_ns[i] * (self.step_calls[i] / timed) / NS_PER_S if timed else 0.0

    @property
    def exchange_seconds(self) -> float:
        sampled = self.sampled_exchange_ns * (self.steps / self.timed_steps) if self.timed_steps else 0.0
        return (self.exchange_ns + sampled) / NS_PER_S


# A step loop times its calls (doSteps and its exchanges) one step in PROFILE_EVERY: a clock reading costs
# as much as a C FMU's call; prime, so that no step pattern (multi-rate components, a controller's sample
# every 5 or 100 steps) is seen more or less often than it happens.
PROFILE_EVERY = 13


@dataclass
class Profile(IterationCounts):
    """Where the wall time of a run went (seconds)."""

    do_step: dict[str, float]
    do_step_calls: dict[str, int]
    exchange: float
    master: float
    total: float
    simulated: float
    state: float = 0.0  # saving and restoring FMU states (iterative algorithms)

    @property
    def real_time_factor(self) -> float:
        return self.simulated / self.total if self.total > 0 else math.inf
