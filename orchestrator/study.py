"""The step study: how wrong and how fast co-simulation is, against the monolithic reference, per step.

``traverse study-step SCENARIO`` (and :func:`run_step_study`) runs a scenario in co-simulation at a range of
base communication steps with each master algorithm, and the monolithic reference
(``orchestrator.api.run_reference_scenario``, scipy Radau at rtol 1e-7) once over the same window. For each
run it records the error of every key signal against the reference, the wall time, and whether the coupling
stayed stable; then the observed convergence order of each algorithm, where it becomes unstable, and the
largest step that meets an error budget.

Signals (each the error against the reference on the output grid of the scenario, ``output_interval``):

* ``leader_position``, ``follower_position``: the distance between the co-simulated and the reference
  position of the tractor, max over the vehicles with that role (``leader_driver`` or ``follower``);
* ``heading`` [rad], ``speed`` [m/s], ``engine_speed`` [rpm], ``drawbar`` [rad] (drawbar angle) and
  ``pressure`` [Pa] (steering hose): over every vehicle.

Each has a max and an RMS over the window. The comparison grid leaves out the controller sample
instants t_k = k Ts: there the commands switch (a gear shift makes the locked engine's speed jump by some
250 rpm), the reference records the value just after the switch and the co-simulation the value of its
communication point, which precedes the step in which the switch acts. Kept in, that one point per shift
is an error of the full jump at every step size and swamps the convergence of the engine speed (its RMS
would stall near 11 rpm over 30 s whatever the step); every other instant is compared.

A run whose coupling diverges (an FMU reports a non-finite state, a NaN reaches a connection, or a coupling
iteration fails to converge) is recorded as ``unstable`` with the time it failed, not as an error of the
study.

The default error budget (:data:`DEFAULT_BUDGET`, ``--budget`` to change it) is what the co-simulation may
cost against the reference for the paper's section-4 questions (formation keeping 50 m behind and 1 m to
the side, Figs. 14-15):

* positions max 0.1 m: a tenth of the 1 m lateral offset D_lat the follower keeps, 0.2 % of the 50 m
  spacing D_long;
* heading max 1e-3 rad: 5 cm of lateral drift over the 50 m to the next tractor;
* speed max 0.02 m/s: 0.5 % of the ~4 m/s cruising speed, finer than Fig. 15 can show;
* engine speed RMS 20 rpm: 1 % of the ~2100 rpm operating speed; RMS because right after a shift the
  co-simulation lags the reference's jump by one step, a max would only measure that step;
* drawbar angle max 0.005 rad (0.3 deg): a tenth of the drawbar swing in the turn;
* hose pressure RMS 5e4 Pa: 4 % of the ~1.3 MPa the turn builds; RMS because the pressure rises at
  ~1e8 Pa/s when the steering angle steps, where any delay is a large instantaneous error.

The recommendation is, per algorithm, the largest step whose run is stable and within budget, and overall
the fastest of those (CPU time of the run: on a shared machine the wall time also measures the
neighbours), which is what the shipped scenarios use.
"""

from __future__ import annotations

import json
import logging
import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from components.errors import SimulationError

from .errors import ScenarioError
from .interrupt import RunInterrupted
from .study_budget import (  # noqa: F401 - the study's public names, re-exported
    _COLUMNS,
    BASELINE,
    DEFAULT_BUDGET,
    SIGNAL_KEYS,
    SIGNALS,
    Limit,
    parse_budget,
    recorded_columns,
    sample_mask,
    signal_errors,
    vehicle_roles,
)

log = logging.getLogger("traverse.study")

DEFAULT_STEPS = (0.25e-3, 0.5e-3, 1e-3, 2e-3, 5e-3, 10e-3, 20e-3)
DEFAULT_ALGORITHMS = (
    "jacobi",
    "gauss-seidel",
    "jacobi-extrapolated",
    "gauss-seidel-extrapolated",
    "jacobi-iterative",
    "gauss-seidel-iterative",
)
DEFAULT_STOP = 30.0  # s: the leader's turn at 20 s is inside, where the hose-driver coupling is stiffest

# ------------------------------------------------------------------------------------------------------
# runs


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


class Experiments:
    """Scenarios loaded once per (file, overrides, FMU directory): a study's cases differ only in master,
    step and stop, so each process (the study's own, or a worker's) loads and trims a scenario once."""

    def __init__(self) -> None:
        self._loaded: dict[tuple[str, str, str], Any] = {}

    def get(self, scenario_path: str, overrides, fmu_dir):
        key = (scenario_path, json.dumps(overrides, sort_keys=True, default=str), str(fmu_dir))
        if key not in self._loaded:
            from orchestrator.api import load_experiment

            self._loaded[key] = load_experiment(scenario_path, overrides=overrides, fmu_dir=fmu_dir, build_stale=False)
        return self._loaded[key]


_WORKER_EXPERIMENTS = Experiments()  # a worker process's: the cases it runs share it


def run_case(
    scenario_path: str,
    algorithm: str,
    step: float,
    stop: float,
    *,
    overrides=None,
    fmu_dir=None,
    reference=None,
    algorithm_options=None,
    experiments: Experiments | None = None,
) -> tuple[CaseResult, dict[str, np.ndarray] | None]:
    """Co-simulate one (algorithm, step) to ``stop``; with ``reference`` = (time, columns, roles, Ts) the
    errors are filled in. Returns the result and the recorded columns (None if unstable). ``experiments``
    keeps the loaded scenario for the next case (default: loaded for this case alone)."""
    from orchestrator.experiment import run_experiment
    from orchestrator.observers import MemoryRecorder

    experiment = (
        (experiments or Experiments())
        .get(scenario_path, overrides, fmu_dir)
        .replace(step=step, stop=stop, algorithm=algorithm, algorithm_options=dict(algorithm_options or {}))
    )
    scenario, roles = experiment.description, vehicle_roles(experiment.description)
    interval = round(scenario.output_interval / step)
    if interval < 1 or abs(interval * step - scenario.output_interval) > 1e-9 * scenario.output_interval:
        raise ScenarioError(
            f"step {step!r} s: the output interval {scenario.output_interval!r} s of "
            f"{scenario.path} is not a whole number of steps"
        )
    rec = MemoryRecorder(recorded_columns(roles), interval=interval)
    case = CaseResult(algorithm=algorithm, step=step, status="ok")
    try:
        cpu0 = time.process_time()
        result = run_experiment(experiment, [rec])
        case.cpu_time = time.process_time() - cpu0
    except RunInterrupted:
        raise  # a signal ends the study; it says nothing about this case's stability
    except SimulationError as exc:
        case.status = "unstable"
        case.failed_at = float(getattr(exc, "time", math.nan))
        case.reason = " ".join(str(exc).split())[:300]
        return case, None
    p = result.profile
    case.wall_time = result.wall_time
    case.real_time_factor = result.real_time_factor
    group_steps = p.iterated_steps + p.held_steps
    if group_steps:
        case.evaluations_per_step = p.iterations / group_steps
    case.profile = {
        "do_step": dict(p.do_step),
        "exchange": p.exchange,
        "master": p.master,
        "state": p.state,
        "total": p.total,
        "iterations": p.iterations,
        "iterated_steps": p.iterated_steps,
        "held_steps": p.held_steps,
    }
    data = {name: rec[name] for name in rec.columns}
    data["time"] = rec.time
    if reference is not None:
        ref_time, ref_cols, ref_roles, Ts = reference
        case.errors = signal_errors(data, data["time"], ref_cols, ref_time, ref_roles, Ts)
    return case, data


def _worker(args, experiments: Experiments = _WORKER_EXPERIMENTS):
    scenario_path, algorithm, step, stop, overrides, fmu_dir, reference, options = args
    case, _ = run_case(
        scenario_path,
        algorithm,
        step,
        stop,
        overrides=overrides,
        fmu_dir=fmu_dir,
        reference=reference,
        algorithm_options=options,
        experiments=experiments,
    )
    return case


# ------------------------------------------------------------------------------------------------------
# the study


@dataclass
class StudyResult:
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

    def case(self, algorithm: str, step: float) -> CaseResult | None:
        return next((c for c in self.cases if c.algorithm == algorithm and abs(c.step - step) < 1e-15), None)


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


def _machine() -> str:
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


def run_step_study(
    scenario_path: str | Path,
    *,
    steps: Sequence[float] = DEFAULT_STEPS,
    algorithms: Sequence[str] = DEFAULT_ALGORITHMS,
    budget: Sequence[Limit] = DEFAULT_BUDGET,
    stop: float | None = DEFAULT_STOP,
    out: str | Path | None = None,
    jobs: int = 1,
    overrides: Mapping[str, Any] | None = None,
    fmu_dir=None,
    algorithm_options: Mapping[str, Mapping[str, Any]] | None = None,
    progress: Callable[[str], None] | None = None,
) -> StudyResult:
    """Run the study (see the module docstring); with ``out`` write its table, plots and recommendation.

    ``jobs`` > 1 runs the co-simulations in that many processes (wall times then share the machine).
    ``algorithm_options`` maps an algorithm name to its class's keyword arguments.
    """
    from components.fmu.build import DEFAULT_FMU_DIR, build_all
    from orchestrator.algorithms import ALGORITHMS
    from orchestrator.api import run_reference_scenario
    from orchestrator.scenario import load_scenario

    problems = [
        f"algorithm {a!r}: unknown; expected one of {sorted(ALGORITHMS)}" for a in algorithms if a not in ALGORITHMS
    ]
    steps = tuple(sorted({float(h) for h in steps}))
    problems += [f"step {h!r}: expected a positive number of seconds" for h in steps if not h > 0]
    if not algorithms or not steps:
        problems.append("the study needs at least one algorithm and one step")
    if problems:
        raise ScenarioError("; ".join(problems), problems=problems)
    scenario_path = str(scenario_path)
    scenario = load_scenario(scenario_path, overrides=overrides)
    stop = scenario.stop if stop is None else float(stop)
    if scenario.start != 0.0:
        raise ScenarioError(f"{scenario.path}: simulation.start = {scenario.start}: the reference starts at 0")
    if not scenario.vehicles:
        raise ScenarioError(
            f"{scenario.path}: the step study compares vehicles with the monolithic reference; the scenario has none"
        )
    say = progress or (lambda text: None)
    fmu_dir = Path(fmu_dir) if fmu_dir is not None else DEFAULT_FMU_DIR
    if fmu_dir == DEFAULT_FMU_DIR:
        for path in build_all(fmu_dir, only_stale=True):
            say(f"built {path}")
    say(f"reference: {scenario.path.name} to {stop:g} s")
    cpu0 = time.process_time()
    from .interrupt import STOP_REQUEST

    # once per controller sample: under the command line, a signal stops the reference there
    ref = run_reference_scenario(
        scenario_path, stop=stop, overrides=overrides, progress=lambda t, _stop: STOP_REQUEST.check(t)
    )
    ref_cpu = time.process_time() - cpu0
    roles = vehicle_roles(scenario)
    from orchestrator.api import sample_time, vehicle_specs

    Ts = sample_time(vehicle_specs(scenario))
    reference = (ref.time, {k: np.asarray(v) for k, v in ref.columns.items()}, roles, Ts)
    say(f"reference: {ref.wall_time:.1f} s wall")
    tasks = [
        (
            scenario_path,
            a,
            h,
            stop,
            dict(overrides or {}),
            str(fmu_dir),
            reference,
            dict((algorithm_options or {}).get(a, {})),
        )
        for a in algorithms
        for h in steps
    ]
    cases: list[CaseResult] = []

    def report(case: CaseResult) -> None:
        if case.status == "ok":
            say(
                f"{case.algorithm:26s} h = {case.step * 1e3:6.3g} ms: {case.cpu_time:6.1f} s CPU, "
                f"{case.wall_time:6.1f} s wall, {case.real_time_factor:5.2f}x real time, "
                f"worst error/budget {case.budget_ratio(budget):.3g}"
            )
        else:
            say(f"{case.algorithm:26s} h = {case.step * 1e3:6.3g} ms: unstable at t = {case.failed_at:.3f} s")

    if jobs > 1:
        from .interrupt import STOP_REQUEST
        from .workers import WorkerPool

        with WorkerPool(jobs, interrupt=STOP_REQUEST.check) as pool:
            for case in pool.map(_worker, tasks):
                report(case)
                cases.append(case)
    else:
        experiments = Experiments()
        for task in tasks:
            case = _worker(task, experiments)
            report(case)
            cases.append(case)
    result = summarize(scenario_path, stop, steps, algorithms, budget, cases, ref.wall_time, ref_cpu)
    if out is not None:
        from .study_report import write_study  # the report imports this module

        result.files = [str(p) for p in write_study(result, out)]
    return result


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
    """Orders, stability limits and the recommendation from the study's runs."""
    metric_of = {lim.signal: lim.metric for lim in budget}
    orders, limits, recommended = {}, {}, {}
    for a in algorithms:
        mine = [c for c in cases if c.algorithm == a]
        orders[a] = observed_orders(mine, metric_of)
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
    picks = [
        c
        for a in algorithms
        for c in cases
        if c.algorithm == a and (r := recommended[a]) is not None and abs(c.step - r) < 1e-15
    ]
    best = min(picks, key=lambda c: c.cpu_time) if picks else None
    recommendation = (
        None
        if best is None
        else {
            "algorithm": best.algorithm,
            "step": best.step,
            "wall_time": best.wall_time,
            "cpu_time": best.cpu_time,
            "real_time_factor": best.real_time_factor,
            "budget_ratio": best.budget_ratio(budget),
        }
    )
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
        machine=_machine(),
    )
