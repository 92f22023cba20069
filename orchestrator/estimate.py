"""How sure a run is: its error estimated by step doubling, signal by signal, against the step study's budget.

A fixed-step co-simulation of this kind converges at first order in the communication step h (the inputs
are held, or iterated to their end-of-step values, over each step; the controllers' samples are taken on
the first communication point at or after k Ts). For a first-order method the error of the run at h is
about the difference to the same run at 2h: e_h = y_h - y* ~ C h, y_2h - y_h ~ C h. So every run has a
*companion*: the same experiment at twice the step (:mod:`orchestrator.companion` runs it on the other core
while the run itself goes on), and the estimate of a signal at a compared point is

    FACTOR * |y_h(t) - y_2h(t)|

with the signals, their metrics (max or RMS over the run) and their limits those of the step study's
budget (:mod:`orchestrator.study_budget`), compared at the points both runs record, leaving out the
controller sample instants as the study does (a sampled command changes there).

Why FACTOR = 3 and not 1: the estimate has to stay above the true error where the run is not yet in its
asymptotic range. Measured on the regime scenarios at the shipped default (20 ms against 40 ms, the true
error against the monolithic reference; README, "How sure a run is"), |y_h - y_2h| / e_h lies between 0.67
and 2.99 for positions, heading, speed, drawbar and pressure, and drops to 0.37 over the first 30 s of
Swedish snow for the engine speed of a follower whose clutch slips (the factor makes that 1.1).

Where it still falls short: a bounded control at its limit (a throttle at 1.0) for a share of the time
that moves with the step. The run at 2h then sits at the limit for longer and drifts less, so its
difference to the run at h underestimates the error (Swedish snow past 30 s: 0.77 of the engine speed's
error). Both runs record every output feeding an input that declares both bounds; where the share of
points at a bound differs by LIMIT_SHIFT or more, the estimate carries a caveat and is checked against a
run at half the step (:func:`sharpened`; the run at h/2 does not sit at the limit longer than the run
at h does).
"""

from __future__ import annotations

import csv
import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from components.errors import TraverseError

from .experiment import Experiment
from .study_budget import _COLUMNS, DEFAULT_BUDGET, SIGNALS, Limit, error_rows, sample_mask, signal_errors

FACTOR = 3.0
_UNITS = {key: unit for key, _, unit in SIGNALS}
_LABELS = {key: label for key, label, _ in SIGNALS}


class NoEstimate(TraverseError):
    """The run cannot estimate its error (what it lacks is the message); the run itself goes on."""


class NotApplicable(NoEstimate):
    """The system has none of the budget's signals (no tractor): there is nothing to estimate."""


def vehicle_roles(experiment: Experiment) -> dict[str, str]:
    """vehicle -> "leader" | "follower": from the scenario's vehicles, else (an SSP system) from the
    structure: every ``<v>.body``, a leader where ``<v>.controller`` is the leader driver's FMU."""
    vehicles = getattr(experiment.description, "vehicles", None)
    if vehicles:
        return {v.name: ("leader" if v.controller == "leader_driver" else "follower") for v in vehicles}
    s = experiment.structure
    roles = {}
    for name in s.names:
        if name.endswith(".body"):
            v = name.removesuffix(".body")
            controller = s.fmus.get(f"{v}.controller")
            roles[v] = (
                "leader" if controller is not None and controller.model_name == "TraverseLeaderDriver" else "follower"
            )
    return roles


def controller_sample_time(experiment: Experiment) -> float | None:
    """The controllers' sample period: the experiment's (a scenario's), else (an SSP system) the
    ``scenario.Ts`` every ``<v>.controller`` component runs with, when they agree."""
    if experiment.sample_time:
        return experiment.sample_time
    s = experiment.structure
    periods = set()
    for c in s.components:
        var = s.fmus[c.name].variables.get("scenario.Ts") if c.name.endswith(".controller") else None
        if var is not None:
            value = c.parameters.get("scenario.Ts", var.start)
            if isinstance(value, (int, float)) and value > 0:
                periods.add(float(value))
    return periods.pop() if len(periods) == 1 else None


def _signal_columns(signal: str, vehicle: str) -> tuple[str, ...]:
    if signal.endswith("_position"):
        return (f"{vehicle}.body.x", f"{vehicle}.body.y")
    return (f"{vehicle}.{_COLUMNS[signal]}",)


@dataclass(frozen=True)
class EstimatePlan:
    """What a run and its companion record for the estimate, decided before either starts."""

    roles: Mapping[str, str]
    columns: tuple[str, ...]  # recorded by both runs
    budget: tuple[Limit, ...]  # the limits of the signals this system has
    sample_time: float | None
    companion: Experiment  # the same experiment at twice the step
    companion_interval: int  # its recording interval, in its own steps
    left_out: tuple[str, ...] = ()  # budget signals the system lacks (an FMU without that output)
    # (column, low, high): outputs feeding an input that declares both bounds (a throttle in [0, 1])
    limited: tuple[tuple[str, float, float], ...] = ()

    @property
    def companion_step(self) -> float:
        return self.companion.step


def plan_estimate(experiment: Experiment, budget: Sequence[Limit] = DEFAULT_BUDGET) -> EstimatePlan:
    """The estimate's plan for ``experiment``; :class:`NoEstimate` says why there is none (a system without
    tractors, a span that is not a whole number of doubled steps)."""
    from .algorithms.base import to_ns

    roles = vehicle_roles(experiment)
    if not roles:
        raise NotApplicable("no error estimate: the system has no tractor body (the budget's signals are a tractor's)")
    outputs = {f"{c}.{o.name}" for c in experiment.structure.names for o in experiment.structure.fmus[c].outputs}
    kept, left_out = [], []
    for limit in budget:
        needs = [
            c for v, role in roles.items() if _applies(limit.signal, role) for c in _signal_columns(limit.signal, v)
        ]
        if needs and all(c in outputs for c in needs):
            kept.append(limit)
        else:
            left_out.append(limit.signal)
    if not kept:
        raise NotApplicable("no error estimate: the system has none of the budget's signals")
    columns = tuple(
        dict.fromkeys(
            c
            for lim in kept
            for v, role in roles.items()
            if _applies(lim.signal, role)
            for c in _signal_columns(lim.signal, v)
        )
    )
    h2 = 2 * to_ns(experiment.step, "step")
    span = to_ns(experiment.stop, "stop time") - to_ns(experiment.start, "start time")
    if span < h2:
        raise NoEstimate(f"no error estimate: the run ({span / 1e9:g} s) is shorter than twice its step")
    grid = math.lcm(to_ns(experiment.output_interval, "output interval"), h2)
    # a span that is not a whole number of doubled steps: the companion ends at the last one before the stop
    stop_ns = to_ns(experiment.start, "start time") + (span // h2) * h2
    companion = experiment.replace(step=h2 / 1e9, output_interval=grid / 1e9, stop=stop_ns / 1e9)
    s = experiment.structure
    limited: dict[str, tuple[float, float]] = {}
    for cn in s.connections.values():
        target = s.variable(*cn.target)
        if target.kind == "Real" and target.min is not None and target.max is not None:
            gain, offset = s.conversions.get(cn.target, (1.0, 0.0))
            if gain == 1.0 and offset == 0.0:  # the source's own value at the bound (no unit conversion between)
                limited.setdefault(".".join(cn.source), (target.min, target.max))
    return EstimatePlan(
        roles=dict(roles),
        columns=columns + tuple(c for c in limited if c not in columns),
        budget=tuple(kept),
        sample_time=controller_sample_time(experiment),
        companion=companion,
        companion_interval=grid // h2,
        left_out=tuple(left_out),
        limited=tuple((c, lo, hi) for c, (lo, hi) in limited.items()),
    )


def _applies(signal: str, role: str) -> bool:
    """leader_position is the leaders' signal, follower_position the followers'; the others every vehicle's."""
    return not signal.endswith("_position") or signal == f"{role}_position"


@dataclass(frozen=True)
class Series:
    """Recorded values at the times a run recorded them (a MemoryRecorder's, or one sent between processes)."""

    time: np.ndarray
    data: Mapping[str, np.ndarray]

    @classmethod
    def of(cls, recorder: Any) -> Series:
        return cls(recorder.time, recorder.data)


@dataclass(frozen=True)
class SignalEstimate:
    signal: str
    metric: str  # "max" | "rms", the budget's
    value: float  # FACTOR * the metric of |y_h - y_2h|, in the signal's unit
    limit: float  # the budget's limit
    time: float  # where the compared difference was largest

    @property
    def ratio(self) -> float:
        return self.value / self.limit

    @property
    def unit(self) -> str:
        return _UNITS[self.signal]

    def describe(self) -> str:
        return (
            f"{_LABELS[self.signal]} {self.value:.3g} {self.unit} ({self.metric}; largest at {self.time:.2f} s), "
            f"{self.ratio:.2f} of its budget {self.limit:g} {self.unit}"
        )


@dataclass(frozen=True)
class ErrorEstimate:
    """A run's estimated error (see the module doc): per signal, and per compared point in ``points``."""

    step: float
    companion_step: float
    signals: tuple[SignalEstimate, ...]
    time: np.ndarray  # the compared points
    points: Mapping[str, np.ndarray]  # signal -> FACTOR |y_h - y_2h| at each point (the largest over vehicles)
    until: float  # the end of what both runs cover
    stop: float  # where the run ended
    covers: float = math.inf  # where the companion was to end (its last doubled step up to the run's stop)
    companion_error: str | None = None  # why the companion stopped early, if it did
    left_out: tuple[str, ...] = ()
    caveats: tuple[LimitShift, ...] = ()  # signals whose time at a limit moves with the step
    checked_at: float | None = None  # the half step of the run that sharpened it (:func:`sharpened`)
    before_check: Mapping[str, float] | None = None  # each signal's estimate against 2h alone, then

    @property
    def complete(self) -> bool:
        end = min(self.stop, self.covers)
        return self.companion_error is None and self.until >= end - 1e-9 * max(1.0, abs(end))

    @property
    def largest(self) -> SignalEstimate:
        return max(self.signals, key=lambda s: s.ratio)

    def over(self, tolerance: float = 1.0) -> list[SignalEstimate]:
        """The signals whose estimate exceeds ``tolerance`` times their budget."""
        return [s for s in self.signals if not s.ratio <= tolerance]

    def record(self, tolerance: float | None = None) -> dict[str, Any]:
        """The status file's ``error_estimate``."""
        largest = self.largest
        return {
            "method": f"step doubling: {FACTOR:g} x |y(h) - y(2h)| against a companion run at twice the step",
            "factor": FACTOR,
            "step": self.step,
            "companion_step": self.companion_step,
            "complete": self.complete,
            "until": self.until,
            "companion_error": self.companion_error,
            "largest": _signal_record(largest),
            "largest_ratio": largest.ratio,
            "tolerance": tolerance,
            "within_tolerance": None if tolerance is None else largest.ratio <= tolerance,
            "signals": {s.signal: _signal_record(s) for s in self.signals},
            "left_out": list(self.left_out),
            "caveats": [dataclasses.asdict(c) | {"says": c.describe()} for c in self.caveats],
            "checked_at_half_step": self.checked_at,
            "before_check": None if self.before_check is None else dict(self.before_check),
        }

    def write_csv(self, path: Path) -> Path:
        """The estimate per compared point: ``time`` and one column per signal, in the signal's unit."""
        names = [s.signal for s in self.signals]
        with open(path, "w", newline="", encoding="utf-8") as f:
            f.write(
                f"# estimated error per compared point: {FACTOR:g} x |y(h = {self.step:g} s) - "
                f"y(2h = {self.companion_step:g} s)|; units: " + ", ".join(f"{n} {_UNITS[n]}" for n in names) + "\n"
            )
            w = csv.writer(f, lineterminator="\n")
            w.writerow(["time", *names])
            for i, t in enumerate(self.time):
                w.writerow([float(t), *(float(self.points[n][i]) for n in names)])
            if not self.complete:
                f.write(f"# estimate ends at t = {self.until!r} s: {self.companion_error or 'the run went on'}\n")
        return path


# A signal at a limit for a share of the compared points that differs by this much between the run and its
# companion: the limit moves with the step. Measured on the regimes (h = 20 ms): the follower's throttle on
# Swedish snow 0.35 of the points at 1.0 against 0.40 at 40 ms, where the estimate of the engine speed is
# low; every other throttle and clutch command within 0.005.
LIMIT_SHIFT = 0.03


@dataclass(frozen=True)
class LimitShift:
    """A bounded signal whose time at its limit moves with the step: step doubling assumes the run is
    smooth in the step, and a saturating control is not (the estimate may be low downstream of it)."""

    variable: str
    low: float
    high: float
    run_share: float  # of the compared points at a limit, in the run
    companion_share: float  # in the companion run at twice the step

    def describe(self) -> str:
        return (
            f"{self.variable} is at its limit ({self.low:g} or {self.high:g}) at {100 * self.run_share:.0f} % of the "
            f"compared points, {100 * self.companion_share:.0f} % at twice the step: the limit moves with the step, "
            f"where step doubling can underestimate what depends on it"
        )


def _at_limit(v: np.ndarray, lo: float, hi: float) -> float:
    """The share of ``v`` at ``lo`` or ``hi`` (to a billionth of the range)."""
    eps = 1e-9 * max(1.0, hi - lo)
    return float(np.mean((v <= lo + eps) | (v >= hi - eps))) if len(v) else 0.0


def _limit_shifts(
    plan: EstimatePlan, a: Mapping[str, np.ndarray], b: Mapping[str, np.ndarray]
) -> tuple[LimitShift, ...]:
    out = []
    for column, lo, hi in plan.limited:
        fa, fb = _at_limit(a[column], lo, hi), _at_limit(b[column], lo, hi)
        if abs(fa - fb) >= LIMIT_SHIFT:
            out.append(LimitShift(column, lo, hi, fa, fb))
    return tuple(out)


def _signal_record(s: SignalEstimate) -> dict[str, Any]:
    return {
        "signal": s.signal,
        "metric": s.metric,
        "value": s.value,
        "unit": s.unit,
        "limit": s.limit,
        "ratio": s.ratio,
        "time": s.time,
    }


def estimate_error(
    plan: EstimatePlan, run: Series, companion: Series, *, step: float, stop: float, companion_error: str | None = None
) -> ErrorEstimate:
    """The estimate of the run at ``step`` (which recorded ``run``, ended at ``stop``) from its companion
    at twice the step; :class:`NoEstimate` when they share no point to compare."""
    ta, tb = np.round(np.asarray(run.time, float), 9), np.round(np.asarray(companion.time, float), 9)
    t, ia, ib = np.intersect1d(ta, tb, return_indices=True)
    if plan.sample_time:
        keep = sample_mask(t, plan.sample_time)
        t, ia, ib = t[keep], ia[keep], ib[keep]
    if len(t) == 0:
        why = f": {companion_error}" if companion_error else ""
        raise NoEstimate(f"no error estimate: the companion run at {2 * step:g} s compared no point with the run{why}")
    a = {c: np.asarray(run.data[c], float)[ia] for c in plan.columns}
    b = {c: np.asarray(companion.data[c], float)[ib] for c in plan.columns}
    # the sample instants are left out above; only the signals this system has (a system may lack one)
    totals = signal_errors(a, t, b, t, plan.roles, None, [lim.signal for lim in plan.budget])
    points = _point_errors(a, b, plan)
    signals = []
    for limit in plan.budget:
        p = points[limit.signal]
        signals.append(
            SignalEstimate(
                limit.signal,
                limit.metric,
                FACTOR * totals[limit.signal][limit.metric],
                limit.value,
                float(t[int(np.nanargmax(p))]) if np.any(np.isfinite(p)) else float(t[0]),
            )
        )
    return ErrorEstimate(
        step=step,
        companion_step=2 * step,
        signals=tuple(signals),
        time=t,
        points={k: FACTOR * v for k, v in points.items()},
        until=float(min(ta[-1], tb[-1])),  # what both runs cover (the last point may be a sample instant)
        stop=stop,
        covers=plan.companion.stop,
        companion_error=companion_error,
        left_out=plan.left_out,
        caveats=_limit_shifts(plan, a, b),
    )


HALF_FACTOR = 2 * FACTOR  # first order: e_h ~ 2 (y_h - y_h/2), with the same safety as FACTOR


def sharpened(
    estimate: ErrorEstimate, plan: EstimatePlan, run: Series, half: Series, half_step: float
) -> ErrorEstimate:
    """``estimate`` (the run against its companion at twice the step) checked against a run at half the
    step: at each of its points and for each signal, the larger of FACTOR |y_h - y_2h| and HALF_FACTOR
    |y_h - y_h/2| (an RMS signal: the larger of the two RMS). Where a limit moves with the step
    (``caveats``) the run at twice the step can sit at the limit for longer and drift less, so the coarse
    difference underestimates; the fine one does not see that limit more than the run does. Raises
    :class:`NoEstimate` when the half-step run does not cover the estimate's points."""
    on = np.isin(np.round(np.asarray(half.time, float), 9), np.round(estimate.time, 9))
    fine = estimate_error(
        plan,
        run,
        Series(np.asarray(half.time)[on], {c: np.asarray(v)[on] for c, v in half.data.items()}),
        step=estimate.step,
        stop=estimate.stop,
    )
    if len(fine.time) != len(estimate.time):
        raise NoEstimate(f"the run at half the step ({half_step:g} s) ended before the estimate's last point")
    scale = HALF_FACTOR / FACTOR
    points = {k: np.maximum(v, scale * fine.points[k]) for k, v in estimate.points.items()}
    signals = []
    for coarse, f in zip(estimate.signals, fine.signals, strict=True):
        p = points[coarse.signal]
        value = max(coarse.value, scale * f.value)
        signals.append(dataclasses.replace(coarse, value=value, time=float(estimate.time[int(np.nanargmax(p))])))
    before = {c.signal: c.value for c in estimate.signals}
    return dataclasses.replace(
        estimate, signals=tuple(signals), points=points, checked_at=half_step, before_check=before
    )


def _point_errors(
    a: Mapping[str, np.ndarray], b: Mapping[str, np.ndarray], plan: EstimatePlan
) -> dict[str, np.ndarray]:
    """signal -> |a - b| at each point, the largest over the vehicles it applies to."""
    n = len(next(iter(a.values())))
    rows = error_rows(a, b, plan.roles, n, [lim.signal for lim in plan.budget])
    return {key: np.max(np.abs(np.vstack(r)), axis=0) for key, r in rows.items()}
