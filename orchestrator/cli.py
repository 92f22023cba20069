"""The ``traverse`` command line.

Exit codes: 0 success; 1 the simulation failed (the output says where it stopped); 2 bad input (scenario,
parameter file, arguments: every problem is listed).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import sys
import time
from pathlib import Path

from components.errors import ParameterError, ScenarioError, SimulationError, TraverseError

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2


def _vehicle_specs(scenario):
    """Scenario vehicles -> the monolithic reference's VehicleSpecs (parameter file + overrides)."""
    from components.monolithic import VehicleSpec
    from components.parameters import apply_overrides, load_parameters

    specs, problems = [], []
    base = load_parameters(scenario.parameter_file)
    try:
        apply_overrides(base, scenario.parameters, source=f"{scenario.path}: parameters")
    except TraverseError as exc:
        problems += exc.problems
    import copy

    for v in scenario.vehicles:
        params = copy.deepcopy(base)
        try:
            apply_overrides(params, v.parameters, source=f"{scenario.path}: vehicles.{v.name}.parameters")
        except TraverseError as exc:
            problems += exc.problems
        specs.append(VehicleSpec(name=v.name, params=params, controller=v.controller, position=v.position,
                                 heading=v.heading, leader=v.leader, driver=dict(v.driver)))
    if problems:
        raise ScenarioError("\n".join(problems), problems=problems)
    return specs


def prepare_system(scenario_path, *, fmu_dir=None, build_stale=True, step=None):
    """Scenario file -> (scenario, validated SystemStructure): FMUs built if stale, tractors trimmed."""
    from components.fmu.build import DEFAULT_FMU_DIR, build_all
    from components.monolithic import initial_trims
    from components.tractor import STATE_NAMES
    from orchestrator.expand import expand_scenario
    from orchestrator.scenario import load_scenario
    from orchestrator.structure import build_structure
    from orchestrator.vehicles import trim_parameters

    scenario = load_scenario(scenario_path)
    if step is not None:
        scenario = dataclasses.replace(scenario, step=step)
    fmu_dir = Path(fmu_dir) if fmu_dir is not None else DEFAULT_FMU_DIR
    if build_stale and fmu_dir == DEFAULT_FMU_DIR:
        for path in build_all(fmu_dir, only_stale=True):
            print(f"built {path}", file=sys.stderr)
    specs = _vehicle_specs(scenario) if scenario.vehicles else []
    initial = {}
    if specs:
        for spec, (gear, state) in zip(specs, initial_trims(specs)):
            initial[spec.name] = trim_parameters(dict(zip(STATE_NAMES, state.tolist())), gear)
    Ts = float(specs[0].params["scenario"]["Ts"]) if specs else 0.1
    comps, conns, events = expand_scenario(scenario, fmu_dir=fmu_dir, vehicle_params={s.name: s.params for s in specs},
                                           initial_values=initial, sample_time=Ts)
    return scenario, build_structure(comps, conns, events)


class _Progress:
    """One self-overwriting line on a terminal: simulated time, real-time factor, ETA."""

    def __init__(self, stream=sys.stderr):
        self.stream = stream
        self.t0 = time.perf_counter()
        self.last = 0.0
        self.tty = stream.isatty()

    def __call__(self, t: float, stop: float) -> None:
        now = time.perf_counter()
        if now - self.last < 0.5 and t < stop:
            return
        self.last = now
        wall = now - self.t0
        rtf = t / wall if wall > 0 else float("inf")
        eta = (stop - t) / rtf if rtf > 0 else float("inf")
        msg = f"t = {t:7.2f} / {stop:g} s   {rtf:6.2f}x real time   ETA {eta:5.0f} s"
        self.stream.write(("\r" + msg) if self.tty else (msg + "\n"))
        if t >= stop and self.tty:
            self.stream.write("\n")
        self.stream.flush()


def cmd_reference(args) -> int:
    from orchestrator.scenario import load_scenario
    from components.monolithic import run_reference

    scenario = load_scenario(args.scenario)
    specs = _vehicle_specs(scenario)
    stop = args.stop if args.stop is not None else scenario.stop
    if scenario.start != 0.0:
        raise ScenarioError(f"{scenario.path}: simulation.start = {scenario.start}: the reference starts at 0")
    Ts = float(specs[0].params["scenario"]["Ts"])
    result = run_reference(specs, stop, sample_time=Ts, output_interval=scenario.output_interval,
                           rtol=args.rtol, progress=None if args.quiet else _Progress())
    out = Path(args.out)
    csv_path = result.write_csv(out / "reference.csv")
    (out / "waypoints.json").write_text(json.dumps(result.waypoints))
    print(f"wrote {csv_path} ({len(result.time)} rows, {len(result.columns)} signals) "
          f"in {result.wall_time:.1f} s wall, {stop / result.wall_time:.1f}x real time; "
          f"{result.stats['clutch_events']} clutch events, {result.stats['shifts']} shifts")
    if not args.no_plots:
        from orchestrator.plots import plot_results

        for path in plot_results(csv_path, out, waypoints=result.waypoints):
            print(f"wrote {path}")
    return EXIT_OK


def cmd_build(args) -> int:
    from components.fmu.build import build_all, stale_fmus

    if args.check:
        stale = stale_fmus(args.out)
        for _, reason in stale:
            print(reason)
        if not stale:
            print(f"all FMUs in {args.out} are current")
        return EXIT_FAILED if stale else EXIT_OK
    for path in build_all(args.out, only_stale=args.stale_only):
        print(f"built {path}")
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="traverse", description=__doc__.splitlines()[0])
    p.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("reference", help="monolithic reference solve of a scenario (scipy Radau)")
    r.add_argument("scenario", help="scenario file (TOML)")
    r.add_argument("--out", default="results", help="output directory (default: results)")
    r.add_argument("--stop", type=float, help="stop time [s] (default: the scenario's)")
    r.add_argument("--rtol", type=float, default=1e-7, help="relative tolerance (default: 1e-7)")
    r.add_argument("--no-plots", action="store_true", help="write the CSV only")
    r.add_argument("-q", "--quiet", action="store_true", help="no progress line")
    r.set_defaults(func=cmd_reference)

    from components.fmu.build import DEFAULT_FMU_DIR

    b = sub.add_parser("build", help="build the project's FMUs (reproducibly) into fmus/")
    b.add_argument("--out", default=str(DEFAULT_FMU_DIR), help=f"FMU directory (default: {DEFAULT_FMU_DIR})")
    b.add_argument("--check", action="store_true", help="only list missing or stale FMUs (exit 1 if any)")
    b.add_argument("--stale-only", action="store_true", help="rebuild only missing or stale FMUs")
    b.set_defaults(func=cmd_build)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        return args.func(args)
    except SimulationError as exc:
        print(f"traverse {args.command}: simulation failed: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except TraverseError as exc:
        print(f"traverse {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(main())
