"""Python API mirroring the ``traverse`` command line: prepare, run and compare scenarios from a notebook.

Like the CLI (and unlike the orchestrator's core, which sees only FMUs) it may reach the physics: the
straight-line trim that starts every tractor and the monolithic reference come from ``components``.
"""

from __future__ import annotations

import copy
import dataclasses
import sys
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING

from components.errors import TraverseError

from .errors import ScenarioError

if TYPE_CHECKING:  # imported where used: reading a scenario needs no FMI machinery
    from orchestrator.experiment import Experiment


def vehicle_specs(scenario):
    """Scenario vehicles -> the monolithic reference's VehicleSpecs, each with its own copy of the parameter
    set load_scenario assembled and checked (orchestrator.scenario.vehicle_parameters)."""
    from components.convoy import VehicleSpec

    return [
        VehicleSpec(
            name=v.name,
            params=copy.deepcopy(scenario.vehicle_params[v.name]),
            controller=v.controller,
            position=v.position,
            heading=v.heading,
            leader=v.leader,
            driver=dict(v.driver),
        )
        for v in scenario.vehicles
    ]


def sample_time(specs) -> float | None:
    """The controllers' sample period Ts of a scenario's vehicles (one for the whole convoy: the monolithic
    reference checks that every vehicle's parameter set agrees), None without vehicles."""
    return float(specs[0].params["scenario"]["Ts"]) if specs else None


def prepare_system(scenario_path, *, fmu_dir=None, build_stale=True, step=None, overrides=None):
    """Scenario file -> (scenario, validated SystemStructure): FMUs built if stale, tractors trimmed.

    ``overrides`` change the scenario document before it is validated: dotted keys of the TOML file
    (``"simulation.stop"``, ``"vehicles.follower.parameters.control.D_LA"``, ``"parameters.terrain.preset"``).
    """
    experiment = load_experiment(
        scenario_path, fmu_dir=fmu_dir, build_stale=build_stale, step=step, overrides=overrides
    )
    return experiment.description, experiment.structure


def load_experiment(
    path,
    *,
    fmu_dir=None,
    build_stale=True,
    step=None,
    stop=None,
    algorithm=None,
    algorithm_options=None,
    overrides=None,
    output_interval=None,
    tolerance=None,
) -> Experiment:
    """A TOML scenario or an SSP system (``.ssp``, ``.ssd`` or an unpacked directory) -> the Experiment
    to run: the one loader of the command line, the API, sweeps and the step study. ``step``, ``stop``,
    ``algorithm`` (and its ``algorithm_options``), ``output_interval`` and ``tolerance`` (the largest error
    estimate asked for, a fraction of the error budget: :mod:`orchestrator.estimated`) override the file's;
    ``overrides`` (TOML scenarios only) change the scenario document before it is validated."""
    from orchestrator.experiment import Experiment

    options = MappingProxyType(dict(algorithm_options or {}))
    if Path(path).suffix in (".ssp", ".ssd") or Path(path).is_dir():
        from orchestrator.ssp import import_ssp

        system, structure = import_ssp(path, step=step, stop=stop)
        assert system.stop is not None  # import_ssp refuses a system without a stop time
        return Experiment(
            structure=structure,
            start=system.start,
            stop=system.stop,
            step=system.step,
            output_interval=system.output_interval if output_interval is None else output_interval,
            algorithm=algorithm or system.algorithm,
            algorithm_options=options,
            tolerance=tolerance,
            source=Path(path),
            description=system,
        )
    scenario, structure, sample_time = _prepare_scenario(
        path, fmu_dir=fmu_dir, build_stale=build_stale, step=step, overrides=overrides
    )
    return Experiment(
        structure=structure,
        start=scenario.start,
        stop=scenario.stop if stop is None else stop,
        step=scenario.step,
        output_interval=scenario.output_interval if output_interval is None else output_interval,
        algorithm=algorithm or scenario.algorithm,
        algorithm_options=options,
        sample_time=sample_time,
        tolerance=scenario.tolerance if tolerance is None else tolerance,
        source=scenario.path,
        description=scenario,
    )


def _prepare_scenario(scenario_path, *, fmu_dir, build_stale, step, overrides):
    from components.convoy import initial_trims
    from components.fmu.build import DEFAULT_FMU_DIR, build_all
    from components.tractor import STATE_NAMES
    from orchestrator.expand import expand_scenario
    from orchestrator.scenario import read_scenario
    from orchestrator.structure import build_structure
    from orchestrator.vehicles import trim_parameters

    scenario, problems = read_scenario(scenario_path, overrides=overrides)
    if step is not None:
        scenario = dataclasses.replace(scenario, step=step)
    fmu_dir = Path(fmu_dir) if fmu_dir is not None else DEFAULT_FMU_DIR
    if build_stale and fmu_dir == DEFAULT_FMU_DIR:
        for path in build_all(fmu_dir, only_stale=True):
            print(f"built {path}", file=sys.stderr)
    if problems:  # the system's problems too, in the same report: a bad event time hides no missing FMU
        problems.extend(p for p in _system_problems(scenario, fmu_dir) if p not in problems)
        problems.raise_if_any(ScenarioError, scenario.path)
    specs = vehicle_specs(scenario) if scenario.vehicles else []
    initial = {}
    if specs:
        try:
            trims = initial_trims(specs)
        except (ArithmeticError, ValueError) as exc:  # the values are in range, but no tractor moves so
            if isinstance(exc, TraverseError):
                raise
            raise ScenarioError(
                f"{scenario.path}: no straight-line steady state (trim) of the convoy with these parameters "
                f"({type(exc).__name__}: {exc}); each value is within its range, together they describe no "
                f"tractor that can start: check masses, terrain and the first gear and throttle"
            ) from None
        for spec, (gear, state) in zip(specs, trims):
            initial[spec.name] = trim_parameters(dict(zip(STATE_NAMES, state.tolist())), gear)
    Ts = sample_time(specs) or 0.1  # without vehicles nothing samples; expand needs a number
    comps, conns, events = expand_scenario(
        scenario,
        fmu_dir=fmu_dir,
        vehicle_params={s.name: s.params for s in specs},
        initial_values=initial,
        sample_time=Ts,
    )
    return scenario, build_structure(comps, conns, events), sample_time(specs)


def _system_problems(scenario, fmu_dir: Path) -> list[str]:
    """The problems the expansion and the structure find in a scenario that has problems of its own (read
    as far as it could be, orchestrator.scenario.read_scenario): its FMUs (missing, unknown parameters),
    connections and events. Best effort: no trim (the tractors start from the parameter set's defaults),
    and a stage that cannot go on with the values left out adds nothing."""
    from components.parameters import load_parameters
    from orchestrator.expand import expand_scenario
    from orchestrator.structure import build_structure

    params = {
        v.name: scenario.vehicle_params[v.name] if v.name in scenario.vehicle_params else load_parameters()
        for v in scenario.vehicles
    }
    try:
        comps, conns, events = expand_scenario(
            scenario, fmu_dir=fmu_dir, vehicle_params=params, initial_values={}, sample_time=0.1
        )
        build_structure(comps, conns, events)
    except TraverseError as exc:
        return list(exc.problems)
    except Exception:  # noqa: BLE001 - a value left out stops this stage; the file's own problems are reported
        return []
    return []


def run_scenario(
    scenario_path,
    *,
    out=None,
    stop=None,
    step=None,
    algorithm=None,
    overrides=None,
    variables=None,
    progress=None,
    fmu_dir=None,
    estimate=False,
    tolerance=None,
    budget=None,
):
    """Co-simulate a scenario and write ``out/results.csv`` if given; returns an ExperimentRun, which unpacks
    as (RunResult, MemoryRecorder) and has the series as a DataFrame (``.series``) and ``.metadata``.

    ``estimate=True`` also runs its companion at twice the step (on the other core) and gives the run's
    error estimate as ``.estimate`` (:mod:`orchestrator.estimate`; None with ``.estimate_note`` saying why
    when it has none); a ``tolerance`` (a fraction of the ``budget``, by default the step study's) halves
    the step until the estimate meets it (:mod:`orchestrator.estimated`): ``.experiment`` is the one kept."""
    from orchestrator.estimated import run_estimated
    from orchestrator.experiment import ExperimentRun, run_experiment
    from orchestrator.observers import CsvRecorder, MemoryRecorder, Observer, ProgressObserver
    from orchestrator.study_budget import DEFAULT_BUDGET

    experiment = load_experiment(
        scenario_path,
        step=step,
        stop=stop,
        algorithm=algorithm,
        overrides=overrides,
        fmu_dir=fmu_dir,
        tolerance=tolerance,
    )
    memory = MemoryRecorder(variables, interval=experiment.recording_interval)

    def observers(run) -> list[Observer]:
        memory.interval = run.recording_interval
        chosen: list[Observer] = [memory]
        if out is not None:
            Path(out).mkdir(parents=True, exist_ok=True)
            chosen.append(CsvRecorder(Path(out) / "results.csv", variables, interval=run.recording_interval))
        if progress is not None:
            chosen.append(ProgressObserver(progress))
        return chosen

    if not (estimate or experiment.tolerance is not None):
        return ExperimentRun(run_experiment(experiment, observers(experiment)), memory, experiment)
    done = run_estimated(experiment, observers, budget=budget or DEFAULT_BUDGET, tolerance=experiment.tolerance)
    run = ExperimentRun(done.result, memory, done.experiment)
    run.estimate, run.estimate_note = done.estimate, done.note
    return run


def run_reference_scenario(scenario_path, *, stop=None, rtol=1e-7, overrides=None, progress=None, output_interval=None):
    """The monolithic reference of a scenario (components.monolithic); returns its ReferenceResult, at the
    scenario's output interval or ``output_interval`` (it must divide the controllers' sample time)."""
    from components.monolithic import run_reference
    from orchestrator.scenario import load_scenario

    scenario = load_scenario(scenario_path, overrides=overrides)
    specs = vehicle_specs(scenario)
    ts = sample_time(specs)
    if ts is None:
        raise ScenarioError(f"{scenario.path}: the monolithic reference needs [vehicles]")
    if scenario.start != 0.0:
        raise ScenarioError(f"{scenario.path}: simulation.start = {scenario.start}: the reference starts at 0")
    return run_reference(
        specs,
        stop if stop is not None else scenario.stop,
        sample_time=ts,
        output_interval=scenario.output_interval if output_interval is None else output_interval,
        rtol=rtol,
        progress=progress,
    )
