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

from components.errors import ScenarioError, SimulationError, TraverseError
from orchestrator.api import prepare_system, vehicle_specs

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2


class _Progress:
    """One self-overwriting line on a terminal (a line per update otherwise): time, real-time factor, ETA."""

    def __init__(self, stream=sys.stderr):
        self.stream = stream
        self.t0 = time.perf_counter()
        self.last = 0.0
        self.tty = stream.isatty()

    def __call__(self, t: float, stop: float, done: bool = False) -> None:
        now = time.perf_counter()
        if now - self.last < 0.5 and not done and t < stop:
            return
        self.last = now
        wall = now - self.t0
        rtf = t / wall if wall > 0 else float("inf")
        eta = (stop - t) / rtf if rtf > 0 else float("inf")
        width = 30
        filled = int(width * min(1.0, t / stop)) if stop > 0 else width
        bar = "#" * filled + "-" * (width - filled)
        msg = f"[{bar}] t = {t:7.2f} / {stop:g} s  {rtf:6.2f}x real time  ETA {eta:5.0f} s"
        self.stream.write(("\r" + msg) if self.tty else (msg + "\n"))
        if (done or t >= stop) and self.tty:
            self.stream.write("\n")
        self.stream.flush()

    def observe(self, p) -> None:
        """Adapter for orchestrator.observers.ProgressObserver."""
        self(p.time - p.start_time, p.stop_time - p.start_time, p.done)


def cmd_run(args) -> int:
    from orchestrator.observers import CsvRecorder, ProgressObserver
    from orchestrator.plots import plot_results
    from orchestrator.simulation import Simulation

    scenario, structure = prepare_system(args.scenario, step=args.step)
    stop = args.stop if args.stop is not None else scenario.stop
    algorithm = args.algorithm or scenario.algorithm
    step = scenario.step
    interval = max(1, round(scenario.output_interval / step))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / "results.csv"
    observers = [CsvRecorder(csv_path, interval=interval)]
    if not args.quiet:
        observers.append(ProgressObserver(_Progress().observe))
    with Simulation(structure, step, algorithm, observers) as sim:
        result = sim.run(stop, scenario.start)
    prof = result.profile
    print(f"wrote {csv_path}: {scenario.path.name}, {algorithm}, step {step:g} s, {stop - scenario.start:g} s "
          f"simulated in {result.wall_time:.1f} s wall ({result.real_time_factor:.1f}x real time)")
    busiest = sorted(prof.do_step.items(), key=lambda kv: -kv[1])
    print("  time: " + ", ".join(f"{name} {t:.2f} s" for name, t in busiest[:6])
          + f"; exchange {prof.exchange:.2f} s; master {prof.master:.2f} s")
    if not args.no_plots:
        for path in plot_results(csv_path, out):
            print(f"wrote {path}")
    return EXIT_OK


def cmd_expand(args) -> int:
    from orchestrator.structure import describe

    _, structure = prepare_system(args.scenario, build_stale=not args.no_build)
    print(describe(structure))
    return EXIT_OK


def cmd_validate(args) -> int:
    scenario, structure = prepare_system(args.scenario, build_stale=not args.no_build)
    n_conn = len(structure.connections)
    print(f"{scenario.path}: valid ({len(structure.components)} components, {n_conn} connections, "
          f"{len(structure.events)} events, {len(structure.unconnected_inputs())} unconnected inputs)")
    return EXIT_OK


def cmd_inspect(args) -> int:
    from orchestrator.fmi import read_fmu

    info = read_fmu(args.fmu, strict=False)
    print(f"{info.path}: {info.model_name} (FMI {info.fmi_version} co-simulation, {info.generation_tool})")
    if info.description:
        print(f"  {info.description}")
    rows = [("name", "causality", "variability", "type", "unit", "start", "description")]
    for v in info.variables.values():
        if args.causality and v.causality != args.causality:
            continue
        rows.append((v.name, v.causality, v.variability, v.type, v.unit or "", "" if v.start is None else str(v.start),
                     v.description or ""))
    widths = [min(40, max(len(r[i]) for r in rows)) for i in range(6)]
    for r in rows:
        print("  " + "  ".join(c.ljust(w) for c, w in zip(r[:6], widths)) + "  " + r[6])
    for p in info.problems:
        print(f"  problem: {p}")
    return EXIT_OK


def cmd_plot(args) -> int:
    from orchestrator.plots import plot_results

    for path in plot_results(args.results, args.out or Path(args.results).parent):
        print(f"wrote {path}")
    return EXIT_OK


def cmd_reference(args) -> int:
    from orchestrator.scenario import load_scenario
    from components.monolithic import run_reference

    scenario = load_scenario(args.scenario)
    specs = vehicle_specs(scenario)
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
    from components.fmu.build import DEFAULT_FMU_DIR

    p = argparse.ArgumentParser(prog="traverse", description="FMI co-simulation of tracked tractors towing polar "
                                "sleds. " + __doc__.split("\n\n", 1)[1].replace("\n", " "))
    p.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("run", help="co-simulate a scenario with the FMUs; CSV and plots into --out")
    r.add_argument("scenario", help="scenario file (TOML)")
    r.add_argument("--out", default="results", help="output directory (default: results)")
    r.add_argument("--stop", type=float, help="stop time [s] (default: the scenario's)")
    r.add_argument("--step", type=float, help="base communication step [s] (default: the scenario's)")
    r.add_argument("--algorithm", choices=("jacobi", "gauss-seidel"), help="master algorithm (default: the scenario's)")
    r.add_argument("--no-plots", action="store_true", help="write the CSV only")
    r.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=cmd_run)

    r = sub.add_parser("reference", help="monolithic reference solve of a scenario (scipy Radau)")
    r.add_argument("scenario", help="scenario file (TOML)")
    r.add_argument("--out", default="results", help="output directory (default: results)")
    r.add_argument("--stop", type=float, help="stop time [s] (default: the scenario's)")
    r.add_argument("--rtol", type=float, default=1e-7, help="relative tolerance (default: 1e-7)")
    r.add_argument("--no-plots", action="store_true", help="write the CSV only")
    r.add_argument("-q", "--quiet", action="store_true", help="no progress line")
    r.set_defaults(func=cmd_reference)

    for name, func, text in (("expand", cmd_expand, "print the fully expanded system of a scenario"),
                             ("validate", cmd_validate, "check a scenario and its FMUs without running")):
        e = sub.add_parser(name, help=text)
        e.add_argument("scenario", help="scenario file (TOML)")
        e.add_argument("--no-build", action="store_true", help="do not build stale project FMUs first")
        e.set_defaults(func=func)

    i = sub.add_parser("inspect", help="list an FMU's variables")
    i.add_argument("fmu", help="FMU file")
    i.add_argument("--causality", choices=("input", "output", "parameter", "local", "calculatedParameter",
                                           "independent"), help="only variables of this causality")
    i.set_defaults(func=cmd_inspect)

    pl = sub.add_parser("plot", help="the paper's Figs. 14-15 from a results CSV")
    pl.add_argument("results", help="results CSV (traverse run or reference)")
    pl.add_argument("--out", help="output directory (default: the CSV's directory)")
    pl.set_defaults(func=cmd_plot)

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
