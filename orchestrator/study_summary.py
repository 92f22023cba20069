"""The step study's verdict from its runs: per algorithm the observed order, where it becomes unstable and
the largest step within budget, and the recommendation; for one scenario (:func:`summarize`) and over
several (:func:`combine`). :mod:`orchestrator.study` runs the cases and explains the choices.

Over several scenarios a case (algorithm, step) is stable only if it is stable on every scenario, and
meets the budget only if it meets it on every one; its cost (CPU and wall time) is the sum over the
scenarios, its error the worst budget ratio of any. With one scenario these are that scenario's numbers,
so one rule (:func:`verdict`) serves both.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .study_budget import SIGNAL_KEYS, Limit


@dataclass
class CaseResult:
    """One co-simulation run of the study."""

    algorithm: str
    step: float
    status: str  # "ok" | "unstable"
    failed_at: float | None = None  # s, where an unstable run stopped
    reason: str = ""
    wall_time: float = math.nan  # s, initialization and stepping
    cpu_time: float = math.nan  # s, this process's CPU time over the run (steadier on a shared machine)
    real_time_factor: float = math.nan
    errors: dict[str, dict[str, float]] = field(default_factory=dict)
    evaluations_per_step: float = math.nan  # iterative algorithms: mean group evaluations per group step
    profile: dict[str, Any] = field(default_factory=dict)
    scenario: str = ""  # the scenario file it ran
    output_interval: float = math.nan  # s, the interval it was compared at (a multiple of its step)

    def error(self, signal: str, metric: str) -> float:
        return self.errors.get(signal, {}).get(metric, math.nan)

    def budget_ratio(self, budget: Sequence[Limit]) -> float:
        """The largest error / limit over the budget (<= 1: within budget); inf if unstable."""
        if self.status != "ok":
            return math.inf
        ratios = [
            self.error(lim.signal, lim.metric) / lim.value
            for lim in budget
            if not math.isnan(self.error(lim.signal, lim.metric))
        ]
        return max(ratios) if ratios else math.nan

    def meets(self, budget: Sequence[Limit]) -> bool:
        return self.status == "ok" and self.budget_ratio(budget) <= 1.0


@dataclass(frozen=True)
class CombinedCase:
    """One (algorithm, step) over every scenario of the study: ``runs`` maps each scenario to its run
    (a scenario whose run is missing counts as not stable there)."""

    algorithm: str
    step: float
    runs: Mapping[str, CaseResult]
    scenarios: tuple[str, ...]

    @property
    def status(self) -> str:
        ok = all(s in self.runs and self.runs[s].status == "ok" for s in self.scenarios)
        return "ok" if ok else "unstable"

    @property
    def failed_at(self) -> float | None:
        """The earliest time any scenario's run failed."""
        times = [c.failed_at for c in self.runs.values() if c.status != "ok" and c.failed_at is not None]
        return min(times) if times else None

    @property
    def cpu_time(self) -> float:
        return sum(c.cpu_time for c in self.runs.values())

    @property
    def wall_time(self) -> float:
        return sum(c.wall_time for c in self.runs.values())

    @property
    def real_time_factor(self) -> float:
        """Simulated over wall time, both summed over the scenarios."""
        if len(self.runs) == 1:
            return next(iter(self.runs.values())).real_time_factor
        simulated = sum(c.real_time_factor * c.wall_time for c in self.runs.values())
        return simulated / self.wall_time if self.wall_time > 0 else math.nan

    def ratios(self, budget: Sequence[Limit]) -> dict[str, float]:
        return {s: self.runs[s].budget_ratio(budget) if s in self.runs else math.inf for s in self.scenarios}

    def budget_ratio(self, budget: Sequence[Limit]) -> float:
        """The worst error / limit over the budget and the scenarios; inf if unstable on any."""
        return max(self.ratios(budget).values())

    def meets(self, budget: Sequence[Limit]) -> bool:
        return self.status == "ok" and all(self.runs[s].meets(budget) for s in self.scenarios)


@dataclass
class StudyResult:
    """The study of one scenario, or of several: then ``parts`` holds each scenario's own study and the
    fields here are the combined verdict (cases: every run, of every scenario; orders: the lowest over the
    scenarios; reference times: summed)."""

    scenario: str
    stop: float
    steps: tuple[float, ...]
    algorithms: tuple[str, ...]
    budget: tuple[Limit, ...]
    cases: list[CaseResult]
    reference_wall_time: float
    reference_cpu_time: float
    orders: dict[str, dict[str, float]]  # algorithm -> signal -> observed order
    stability_limit: dict[str, dict[str, Any]]  # algorithm -> largest stable step, smallest unstable step
    recommended: dict[str, float | None]  # algorithm -> largest step within budget
    recommendation: dict[str, Any] | None  # {"algorithm", "step", "wall_time", ...} or None
    machine: str = ""
    files: list[str] = field(default_factory=list)
    parts: list[StudyResult] = field(default_factory=list)  # one per scenario, when there are several
    combined: list[CombinedCase] = field(default_factory=list)  # per (algorithm, step), over the scenarios
    reference_output_interval: float | None = None  # s, the reference's grid (one scenario's study)

    @property
    def scenarios(self) -> list[str]:
        return [p.scenario for p in self.parts] if self.parts else [self.scenario]

    def case(self, algorithm: str, step: float) -> CaseResult | None:
        """The run of (algorithm, step): of this scenario; with several, of the first that has it (a
        scenario's own runs: ``parts``)."""
        return next((c for c in self.cases if c.algorithm == algorithm and abs(c.step - step) < 1e-15), None)

    def combined_case(self, algorithm: str, step: float) -> CombinedCase | None:
        return next((c for c in self.combined if c.algorithm == algorithm and abs(c.step - step) < 1e-15), None)


# Errors below these are at the accuracy of the reference itself (its absolute tolerances, components/
# monolithic.py): no convergence order is read from them.
NOISE_FLOOR = {
    "leader_position": 1e-5,
    "follower_position": 1e-5,
    "heading": 1e-7,
    "speed": 1e-5,
    "engine_speed": 1e-3,
    "drawbar": 1e-7,
    "pressure": 10.0,
}


def observed_orders(cases: Sequence[CaseResult], metric_of: Mapping[str, str], points: int = 4) -> dict[str, float]:
    """Least-squares slope of log(error) over log(step) per signal, from the smallest stable steps of one
    algorithm (at most ``points`` of them); NaN where fewer than two errors stand above
    :data:`NOISE_FLOOR` (a signal the window does not excite, such as the pressure before the turn)."""
    stable = sorted((c for c in cases if c.status == "ok"), key=lambda c: c.step)
    out = {}
    for signal in SIGNAL_KEYS:
        metric = metric_of.get(signal, "max")
        pts = [(c.step, c.error(signal, metric)) for c in stable[:points]]
        pts = [(h, e) for h, e in pts if e > NOISE_FLOOR[signal] and math.isfinite(e)]
        if len(pts) < 2:
            out[signal] = math.nan
            continue
        x = np.log([h for h, _ in pts])
        y = np.log([e for _, e in pts])
        out[signal] = float(np.polyfit(x, y, 1)[0])
    return out


def machine() -> str:
    import platform

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}"


CPU_TIE = 0.05  # relative CPU-time difference below which two cases cost the same (see verdict)


def verdict(
    combined: Sequence[CombinedCase], algorithms: Sequence[str], budget: Sequence[Limit]
) -> tuple[dict[str, dict[str, Any]], dict[str, float | None], dict[str, Any] | None]:
    """Stability limits, the largest step within budget per algorithm and the recommendation: of every case
    stable and within budget (on every scenario), the one of least CPU time (summed over the scenarios), the
    most accurate of those within ``CPU_TIE`` of it.
    Not simply the largest step: an iterated master needs more evaluations per step as the step grows (on
    the slipping clutch's regimes 3-5 at 25-50 ms against 1.5 at 20 ms), so a larger step can cost more."""
    limits: dict[str, dict[str, Any]] = {}
    recommended: dict[str, float | None] = {}
    for a in algorithms:
        mine = [c for c in combined if c.algorithm == a]
        stable = [c.step for c in mine if c.status == "ok"]
        unstable = [c for c in mine if c.status != "ok"]
        first_bad = min(unstable, key=lambda c: c.step) if unstable else None
        limits[a] = {
            "largest_stable": max(stable) if stable else None,
            "smallest_unstable": first_bad.step if first_bad else None,
            "failed_at": first_bad.failed_at if first_bad else None,
        }
        good = [c for c in mine if c.meets(budget)]
        recommended[a] = max(c.step for c in good) if good else None
    picks = [c for c in combined if c.algorithm in algorithms and c.meets(budget)]
    best = None
    if picks:
        # CPU times within CPU_TIE of the cheapest are one cost on this machine (its run-to-run spread): of
        # those, the most accurate (at 20 and 40 ms the regimes cost 11.2 and 11.1 s, the errors 0.15 and 0.28)
        cheapest = min(c.cpu_time for c in picks)
        tied = [c for c in picks if c.cpu_time <= cheapest * (1.0 + CPU_TIE)]
        best = min(tied, key=lambda c: (c.budget_ratio(budget), c.cpu_time))
    if best is None:
        return limits, recommended, None
    recommendation = {
        "algorithm": best.algorithm,
        "step": best.step,
        "wall_time": best.wall_time,
        "cpu_time": best.cpu_time,
        "real_time_factor": best.real_time_factor,
        "budget_ratio": best.budget_ratio(budget),
    }
    if len(best.scenarios) > 1:
        recommendation["budget_ratios"] = best.ratios(budget)
    return limits, recommended, recommendation


def combined_cases(
    runs: Mapping[str, Sequence[CaseResult]], algorithms: Sequence[str], steps: Sequence[float]
) -> list[CombinedCase]:
    """Each (algorithm, step) with its run on each scenario (``runs``: scenario -> its runs)."""
    scenarios = tuple(runs)
    out = []
    for a in algorithms:
        for h in steps:
            found = {s: c for s in scenarios for c in runs[s] if c.algorithm == a and abs(c.step - h) < 1e-15}
            if found:
                out.append(CombinedCase(a, h, found, scenarios))
    return out


def summarize(
    scenario: str,
    stop: float,
    steps: Sequence[float],
    algorithms: Sequence[str],
    budget: Sequence[Limit],
    cases: Sequence[CaseResult],
    reference_wall_time: float,
    reference_cpu_time: float,
) -> StudyResult:
    """Orders, stability limits and the recommendation from one scenario's runs."""
    metric_of = {lim.signal: lim.metric for lim in budget}
    orders = {a: observed_orders([c for c in cases if c.algorithm == a], metric_of) for a in algorithms}
    combined = combined_cases({scenario: cases}, algorithms, steps)
    limits, recommended, recommendation = verdict(combined, algorithms, budget)
    return StudyResult(
        scenario=scenario,
        stop=stop,
        steps=tuple(steps),
        algorithms=tuple(algorithms),
        budget=tuple(budget),
        cases=list(cases),
        reference_wall_time=reference_wall_time,
        reference_cpu_time=reference_cpu_time,
        orders=orders,
        stability_limit=limits,
        recommended=recommended,
        recommendation=recommendation,
        machine=machine(),
        combined=combined,
    )


def combine(parts: Sequence[StudyResult]) -> StudyResult:
    """The study over several scenarios from each one's own (same window, steps, algorithms, budget):
    the combined verdict (module docstring) with ``parts`` kept for the report."""
    if len(parts) == 1:
        return parts[0]
    first = parts[0]
    runs = {p.scenario: p.cases for p in parts}
    combined = combined_cases(runs, first.algorithms, first.steps)
    limits, recommended, recommendation = verdict(combined, first.algorithms, first.budget)
    orders = {a: {k: _lowest(p.orders[a][k] for p in parts) for k in SIGNAL_KEYS} for a in first.algorithms}
    return StudyResult(
        scenario=", ".join(runs),
        stop=first.stop,
        steps=first.steps,
        algorithms=first.algorithms,
        budget=first.budget,
        cases=[c for p in parts for c in p.cases],
        reference_wall_time=sum(p.reference_wall_time for p in parts),
        reference_cpu_time=sum(p.reference_cpu_time for p in parts),
        orders=orders,
        stability_limit=limits,
        recommended=recommended,
        recommendation=recommendation,
        machine=first.machine,
        parts=list(parts),
        combined=combined,
    )


def _lowest(values) -> float:
    finite = [v for v in values if not math.isnan(v)]
    return min(finite) if finite else math.nan
