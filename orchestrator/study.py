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

The tables give, per algorithm, the largest step whose run is stable and within budget; the recommendation
is the fastest run of all that are (least CPU time: on a shared machine the wall time also measures the
neighbours; an iterated master needs more evaluations per step as the step grows, so the largest step
need not be the fastest), the most accurate of those within 5 % of its CPU time (the machine's
run-to-run spread: ``study_summary.CPU_TIE``), which is what the shipped scenarios use.

Several scenarios (``traverse study-step A.toml B.toml``): each gets its own reference over the same
window and its own grid of runs; a case (algorithm, step) is stable and within budget only if it is on
every scenario, its cost is the CPU time summed over them, and the recommendation is chosen by the rule
above from those combined cases (:mod:`orchestrator.study_summary`). Every scenario is read and set up
before anything runs, and the problems of all of them are reported together.

A step of which the scenario's output interval is no whole multiple (0.025 or 0.05 s against the paper's
0.02 s) is run with the output interval following the step: its first multiple from the scenario's
interval on (:func:`case_output_interval`), and compared with the reference at the times it recorded. The
reference is solved once per scenario on the grid that holds every case's times (:func:`reference_interval`,
the greatest common divisor of the intervals and the controllers' sample time). That, rather than
comparing at the times the 0.02 s and 0.025 s grids share, is the right comparison: those shared times
are the multiples of 0.1 s, exactly the controller sample instants the comparison leaves out, so nothing
would be compared; and the reference's values do not depend on its output grid (its solver steps as it
would and evaluates its dense output at the requested times), so a finer reference grid measures the
same reference. The errors of such a case are its max and RMS over its own output times, which sample
the window as densely as the others'.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from components.errors import SimulationError, TraverseError
from components.problems import Problems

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
from .study_summary import (  # noqa: F401 - the study's public names, re-exported
    NOISE_FLOOR,
    CaseResult,
    CombinedCase,
    StudyResult,
    combine,
    observed_orders,
    summarize,
    verdict,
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
FINEST_REFERENCE_GRID = 1e-3  # s: finer would make each case's copy of the reference large (71 columns)

# ------------------------------------------------------------------------------------------------------
# the output grids


def _ns(seconds: float) -> int:
    return round(seconds * 1e9)


def case_output_interval(output_interval: float, step: float) -> float:
    """The interval a case at ``step`` records and is compared at: the scenario's ``output_interval`` if
    it is a whole number of steps, else its first multiple of the step from there on."""
    oi, h = _ns(output_interval), _ns(step)
    if h > 0 and oi % h == 0:
        return output_interval
    return max(1, -(-oi // h)) * h / 1e9


def reference_interval(output_interval: float, steps: Sequence[float], sample_time: float) -> float:
    """The reference's output interval that holds every case's output times: the greatest common divisor
    of the cases' intervals and the sample time (which the reference's interval must divide)."""
    grid = math.gcd(_ns(sample_time), *(_ns(case_output_interval(output_interval, h)) for h in steps))
    return output_interval if grid == _ns(output_interval) else grid / 1e9


def reference_rows(reference_time: np.ndarray, time: np.ndarray) -> np.ndarray:
    """The indices of the reference's output times at ``time`` (all of them must be there)."""
    ref, t = np.round(reference_time * 1e9).astype(np.int64), np.round(time * 1e9).astype(np.int64)
    idx = np.minimum(np.searchsorted(ref, t), len(ref) - 1)
    missing = ref[idx] != t
    if missing.any():
        raise ScenarioError(
            f"the reference has no output at t = {time[missing][0]:g} s, where the run recorded one: solve it at "
            f"an output interval that divides the run's (orchestrator.study.reference_interval)"
        )
    return idx


# ------------------------------------------------------------------------------------------------------
# runs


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
    errors are filled in (the reference's times must include the run's: :func:`reference_interval`).
    Returns the result and the recorded columns (None if unstable). ``experiments`` keeps the loaded
    scenario for the next case (default: loaded for this case alone)."""
    from orchestrator.experiment import run_experiment
    from orchestrator.observers import MemoryRecorder

    loaded = (experiments or Experiments()).get(scenario_path, overrides, fmu_dir)
    interval = case_output_interval(loaded.output_interval, step)
    experiment = loaded.replace(
        step=step,
        stop=stop,
        algorithm=algorithm,
        algorithm_options=dict(algorithm_options or {}),
        output_interval=interval,
    )
    roles = vehicle_roles(experiment.description)
    rec = MemoryRecorder(recorded_columns(roles), interval=experiment.recording_interval)
    case = CaseResult(algorithm=algorithm, step=step, status="ok", scenario=scenario_path, output_interval=interval)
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
        rows = reference_rows(ref_time, data["time"])
        at = {k: v[rows] for k, v in ref_cols.items()}
        case.errors = signal_errors(data, data["time"], at, ref_time[rows], ref_roles, Ts)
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


def _scenario_paths(scenarios: str | Path | Sequence[str | Path]) -> list[str]:
    return [str(scenarios)] if isinstance(scenarios, (str, Path)) else [str(p) for p in scenarios]


def check_scenarios(
    scenarios: str | Path | Sequence[str | Path],
    *,
    steps: Sequence[float] = DEFAULT_STEPS,
    stop: float | None = DEFAULT_STOP,
    overrides: Mapping[str, Any] | None = None,
    fmu_dir=None,
    experiments: Experiments | None = None,
    progress: Callable[[str], None] | None = None,
) -> tuple[list[Any], float]:
    """Every scenario of a study read and set up as its runs will be (stale project FMUs built first,
    trims, the master), and the window checked against each one's steps and sample time; returns the
    experiments and the window's end (``stop``, or the earliest stop time of the scenarios). Raises
    ScenarioError with the problems of all the scenarios at once, each naming its file."""
    from components.fmu.build import DEFAULT_FMU_DIR, build_all

    paths = _scenario_paths(scenarios)
    experiments = experiments or Experiments()
    fmu_dir = Path(fmu_dir) if fmu_dir is not None else DEFAULT_FMU_DIR
    if fmu_dir == DEFAULT_FMU_DIR:
        for built in build_all(fmu_dir, only_stale=True):
            (progress or log.info)(f"built {built}")
    problems = Problems()
    if not paths:
        problems.add("the study needs at least one scenario")
    problems.extend(f"step {h!r}: expected a positive number of seconds" for h in steps if not h > 0)
    loaded = []
    for i, path in enumerate(paths):
        name = str(Path(path))
        if any(Path(path).resolve() == Path(p).resolve() for p in paths[:i]):
            problems.add(f"{name}: given twice: each scenario once")
            continue
        try:
            experiment = experiments.get(path, dict(overrides or {}), fmu_dir)
        except TraverseError as exc:
            problems.extend(p if p.startswith(name) else f"{name}: {p}" for p in exc.problems)
            continue
        scenario = experiment.description
        if scenario.start != 0.0:
            problems.add(f"{name}: simulation.start = {scenario.start}: the reference starts at 0")
        if not scenario.vehicles:
            problems.add(f"{name}: the step study compares vehicles with the monolithic reference; it has none")
        else:
            loaded.append(experiment)
    end = min((e.stop for e in loaded), default=math.nan) if stop is None else float(stop)
    for experiment in loaded:
        name = str(experiment.source)
        Ts = experiment.sample_time
        if not (end > 0 and _ns(end) % _ns(Ts) == 0):
            problems.add(f"{name}: the window 0-{end:g} s is not a whole number of its controller samples ({Ts:g} s)")
        bad = [h for h in steps if h > 0 and _ns(end) % _ns(h)]
        if bad:
            problems.add(f"{name}: the window 0-{end:g} s is not a whole number of steps of {bad} s")
        grid = reference_interval(experiment.output_interval, [h for h in steps if h > 0], Ts)
        if grid < FINEST_REFERENCE_GRID - 1e-12:
            odd = [h for h in steps if h > 0 and _ns(experiment.output_interval) % _ns(h)]
            problems.add(
                f"{name}: steps {odd} s record at multiples of themselves that share with the output interval "
                f"({experiment.output_interval:g} s) and the sample time ({Ts:g} s) only a {grid:g} s grid, "
                f"finer than the reference can be compared on ({FINEST_REFERENCE_GRID:g} s): choose steps that "
                f"divide {experiment.output_interval:g} s or a multiple of {FINEST_REFERENCE_GRID:g} s"
            )
    problems.raise_if_any(ScenarioError, paths[0] if len(paths) == 1 else f"the study's {len(paths)} scenario files")
    return loaded, end


def run_step_study(
    scenario_path: str | Path | Sequence[str | Path],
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
    """Run the study (see the module docstring) on one scenario file or a sequence of them; with ``out``
    write its table, plots and recommendation.

    ``jobs`` > 1 runs the co-simulations in that many processes (wall times then share the machine).
    ``algorithm_options`` maps an algorithm name to its class's keyword arguments. ``stop`` None: the
    earliest stop time of the scenarios.
    """
    from components.fmu.build import DEFAULT_FMU_DIR
    from orchestrator.algorithms import ALGORITHMS
    from orchestrator.api import run_reference_scenario

    problems = [
        f"algorithm {a!r}: unknown; expected one of {sorted(ALGORITHMS)}" for a in algorithms if a not in ALGORITHMS
    ]
    steps = tuple(sorted({float(h) for h in steps}))
    problems += [f"step {h!r}: expected a positive number of seconds" for h in steps if not h > 0]
    if not algorithms or not steps:
        problems.append("the study needs at least one algorithm and one step")
    if problems:
        raise ScenarioError("; ".join(problems), problems=problems)
    paths = _scenario_paths(scenario_path)
    say = progress or (lambda text: None)
    fmu_dir = Path(fmu_dir) if fmu_dir is not None else DEFAULT_FMU_DIR
    experiments = Experiments()
    loaded, stop = check_scenarios(
        paths, steps=steps, stop=stop, overrides=overrides, fmu_dir=fmu_dir, experiments=experiments, progress=say
    )
    from .interrupt import STOP_REQUEST

    tasks = []
    references: dict[str, tuple[float, float, float]] = {}  # scenario -> wall, CPU, output interval
    for path, experiment in zip(paths, loaded):
        Ts = experiment.sample_time
        grid = reference_interval(experiment.output_interval, steps, Ts)
        say(f"reference: {experiment.source.name} to {stop:g} s")
        cpu0 = time.process_time()
        # once per controller sample: under the command line, a signal stops the reference there
        ref = run_reference_scenario(
            path,
            stop=stop,
            overrides=overrides,
            output_interval=grid,
            progress=lambda t, _stop: STOP_REQUEST.check(t),
        )
        references[path] = (ref.wall_time, time.process_time() - cpu0, grid)
        reference = (
            ref.time,
            {k: np.asarray(v) for k, v in ref.columns.items()},
            vehicle_roles(experiment.description),
            Ts,
        )
        say(f"reference: {ref.wall_time:.1f} s wall")
        tasks += [
            (
                path,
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
    several = len(paths) > 1

    def report(case: CaseResult) -> None:
        where = f"{Path(case.scenario).name}: " if several else ""
        if case.status == "ok":
            say(
                f"{where}{case.algorithm:26s} h = {case.step * 1e3:6.3g} ms: {case.cpu_time:6.1f} s CPU, "
                f"{case.wall_time:6.1f} s wall, {case.real_time_factor:5.2f}x real time, "
                f"worst error/budget {case.budget_ratio(budget):.3g}"
            )
        else:
            say(f"{where}{case.algorithm:26s} h = {case.step * 1e3:6.3g} ms: unstable at t = {case.failed_at:.3f} s")

    cases: list[CaseResult] = []
    if jobs > 1:
        from .workers import WorkerPool

        with WorkerPool(jobs, interrupt=STOP_REQUEST.check) as pool:
            for case in pool.map(_worker, tasks):
                report(case)
                cases.append(case)
    else:
        for task in tasks:
            case = _worker(task, experiments)
            report(case)
            cases.append(case)
    parts = []
    for path in paths:
        wall, cpu, grid = references[path]
        part = summarize(path, stop, steps, algorithms, budget, [c for c in cases if c.scenario == path], wall, cpu)
        part.reference_output_interval = grid
        parts.append(part)
    result = combine(parts)
    if out is not None:
        from .study_report import write_study  # the report imports this module

        result.files = [str(p) for p in write_study(result, out)]
    return result
