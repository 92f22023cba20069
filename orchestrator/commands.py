"""What each ``traverse`` subcommand does (``cmd_<name>(args) -> exit code``); the parser and the error
boundary are in :mod:`orchestrator.cli`."""

from __future__ import annotations

import json
import logging
import sys
import time
from pathlib import Path

from components.errors import TraverseError
from orchestrator.api import prepare_system, run_reference_scenario

from .boundary import logger_levels
from .exit_codes import EXIT_BAD_INPUT, EXIT_FAILED, EXIT_OK, EXIT_SIGINT
from .interrupt import STOP_REQUEST, RunInterrupted
from .outputs import OutputDirectory
from .supervise import CAN_SUPERVISE, run_supervised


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
    from orchestrator.api import load_experiment
    from orchestrator.study_budget import parse_budget

    out = Path(args.out)
    with OutputDirectory(out, "results.csv.status.json") as outdir:
        budget = parse_budget(args.budget)
        experiment = load_experiment(
            args.scenario,
            step=args.step,
            stop=args.stop,
            algorithm=args.algorithm,
            output_interval=args.output_interval,
            tolerance=args.tolerance,
            algorithm_options=None if args.rtol is None else {"rtol": args.rtol},
        )
        if args.no_estimate and experiment.tolerance is not None:
            where = "--tolerance" if args.tolerance is not None else f"{experiment.source}: simulation.tolerance"
            raise TraverseError(f"{where} asks for the error estimate that --no-estimate turns off")
        STOP_REQUEST.check()  # a signal during set-up: nothing written yet
        for warning in experiment.warnings:
            print(f"traverse run: warning: {warning}", file=sys.stderr)
        outdir.begin()
        STOP_REQUEST.limit(args.timeout)

        def work() -> int:
            try:
                return _run_into(experiment, out, args, outdir, budget)
            finally:
                outdir.record_files()  # in the simulation's own process: the supervisor's list is empty

        if args.in_process or not CAN_SUPERVISE:
            return work()
        csv_path = outdir.wrote(out / "results.csv")  # listed here too: the simulation's process may die
        return run_supervised(
            work,
            csv_path=csv_path,
            name="traverse run",
            debug=args.debug,
            timeout=args.timeout,
            started=outdir.share_with,
        )


def _seconds(wall: float) -> str:
    """A wall time as people read it: tenths from a second on, two significant digits below (a short run's
    0.033 s is not "0.0 s")."""
    return f"{wall:.1f}" if wall >= 0.95 else f"{wall:.2g}"


def _run_into(experiment, out: Path, args, outdir, budget) -> int:
    from orchestrator.figures import FigureDrawers
    from orchestrator.plots import FIGURES, vehicles_of_instances

    kinds = FIGURES if _draws_figures(args, experiment.structure) else ()
    vehicles = vehicles_of_instances(experiment.structure.names)
    span = (experiment.start, experiment.stop)
    # forked before the FMUs are: matplotlib imported, the signals figure built and the results read
    # beside the steps
    with FigureDrawers(kinds, vehicles=vehicles, span=span, results=out / "results.csv") as drawers:
        return _simulate_and_report(experiment, out, args, outdir, budget, drawers)


def _simulate_and_report(experiment, out: Path, args, outdir, budget, drawers) -> int:
    from orchestrator.estimated import run_estimated
    from orchestrator.experiment import run_experiment
    from orchestrator.observers import CsvRecorder, Observer, ProgressObserver
    from orchestrator.run_metadata import status_path

    csv_path = outdir.wrote(out / "results.csv")

    def observers(run) -> list[Observer]:
        chosen: list[Observer] = [CsvRecorder(csv_path, interval=run.recording_interval)]
        if not args.quiet:
            chosen.append(ProgressObserver(_Progress().observe))
        return chosen

    def attempt(estimate, finer) -> None:  # the tolerance's ladder, said as it climbs
        if finer is not None:
            print(
                f"  tolerance {experiment.tolerance:g}: the error estimate at step {estimate.step:g} s is "
                f"{estimate.largest.ratio:.2f} of the budget ({estimate.largest.signal}); again at {finer.step:g} s",
                file=sys.stderr,
            )

    if args.no_estimate:
        ran, result, estimated = experiment, run_experiment(experiment, observers(experiment)), None
    else:

        def check(estimate, half_step: float) -> None:
            names = ", ".join(c.variable for c in estimate.caveats)
            print(
                f"  checking the error estimate against a run at half the step ({half_step:g} s): the time "
                f"{names} spends at a limit moves with the step",
                file=sys.stderr,
            )

        estimated = run_estimated(
            experiment, observers, budget=budget, tolerance=experiment.tolerance, on_attempt=attempt, on_check=check
        )
        ran, result = estimated.experiment, estimated.result
    prof = result.profile
    print(
        f"wrote {csv_path}: {experiment.description.path.name}, {ran.algorithm}, step {ran.step:g} s, "
        f"{ran.stop - ran.start:g} s "
        f"simulated in {_seconds(result.wall_time)} s wall ({result.real_time_factor:.1f}x real time)"
    )
    busiest = sorted(prof.do_step.items(), key=lambda kv: -kv[1])
    print(
        "  time: "
        + ", ".join(f"{name} {t:.2f} s" for name, t in busiest[:6])
        + f"; exchange {prof.exchange:.2f} s; master {prof.master:.2f} s"
    )
    # the Boolean switches the master resolved (a clutch breaking away, locking again): where a regime changed
    flips = [s for s in result.diagnostics.get("switches", ()) if isinstance(s["to"], bool)]
    if flips:
        shown = ", ".join(f"{s['variable']} {str(s['to']).lower()} at {s['time']:.4f} s" for s in flips[:4])
        more = f" and {len(flips) - 4} more" if len(flips) > 4 else ""
        print(f"  switches: {shown}{more} (all in {status_path(csv_path).name}, diagnostics)")
    code = EXIT_OK if estimated is None else _report_estimate(estimated, csv_path, outdir)
    _figures(csv_path, out, outdir, args, ran.structure, drawers)
    return code


def _report_estimate(estimated, csv_path: Path, outdir) -> int:
    """The estimate into the status file and beside the CSV, its summary printed, a warning for every signal
    over its budget (over the tolerance, if one was asked: then exit 1 when it was not met)."""
    from orchestrator.run_metadata import add_to_status, estimate_path

    est, tolerance = estimated.estimate, estimated.tolerance
    if est is None:
        add_to_status(csv_path, error_estimate={"complete": False, "note": estimated.note})
        if estimated.applicable or tolerance is not None:
            print(f"traverse run: warning: {estimated.note}", file=sys.stderr)
        else:  # nothing to estimate: said, not warned
            print(f"  {estimated.note}")
        return EXIT_FAILED if tolerance is not None else EXIT_OK
    path = outdir.wrote(est.write_csv(estimate_path(csv_path)))
    record = est.record(tolerance)
    record["attempts"] = [{"step": a.step, "largest_ratio": a.largest.ratio} for a in estimated.attempts]
    record["companion_cpu_time"] = estimated.companion_cpu_time
    add_to_status(csv_path, error_estimate=record)
    largest = est.largest
    print(
        f"  error estimate: largest {largest.ratio:.2f} of the budget, {largest.describe()}; "
        f"against the run at {est.companion_step:g} s (per point in {path.name})"
    )
    limit = 1.0 if tolerance is None else tolerance
    for s in sorted(est.over(limit), key=lambda s: -s.ratio):
        what = "its budget" if tolerance is None else f"the tolerance ({tolerance:g} of its budget)"
        print(
            f"traverse run: warning: the estimated error of {s.signal} is over {what}: {s.describe()}",
            file=sys.stderr,
        )
    for caveat in est.caveats:
        if est.checked_at is None:
            print(f"traverse run: warning: the error estimate may be low: {caveat.describe()}", file=sys.stderr)
        else:
            print(f"  {caveat.describe()}: checked against a run at half the step ({est.checked_at:g} s)")
    if not est.complete:
        print(
            f"traverse run: warning: the error estimate covers the run only to {est.until:g} s of "
            f"{est.stop:g} s ({est.companion_error or 'the companion run ended there'})",
            file=sys.stderr,
        )
    if tolerance is not None and not estimated.within_tolerance:
        print(
            f"traverse run: the tolerance {tolerance:g} was not met down to step {est.step:g} s "
            f"(largest estimate {largest.ratio:.2f} of the budget); the results of that step are kept",
            file=sys.stderr,
        )
        return EXIT_FAILED
    return EXIT_OK


def _draws_figures(args, structure) -> bool:
    return not args.no_plots and any(n.endswith(".body") for n in structure.names)  # an SSP may hold no tractor


def _figures(csv_path: Path, out: Path, outdir, args, structure, drawers) -> None:
    from orchestrator.replay import ReplayError, load_replay, write_replay
    from orchestrator.replay_csv import ResultsCsvError

    if _draws_figures(args, structure):
        drawers.ask(csv_path, out)  # the replay is written while the drawer draws
        page: Path | None = None
        note = ""
        try:
            replay = load_replay(csv_path)
        except (ReplayError, ResultsCsvError) as exc:  # another body FMU, say: the run itself went well
            note = f"no replay: {exc}"
        else:
            page = outdir.wrote(write_replay(replay, out / "replay.html"))
        for path in drawers.collect():
            print(f"wrote {outdir.wrote(path)}")
        if page is not None:
            print(f"wrote {page}")
        else:
            print(f"traverse run: warning: {note}", file=sys.stderr)


def cmd_view(args) -> int:
    from orchestrator.replay import load_replay, write_replay
    from orchestrator.run_metadata import status_path

    csv_path = Path(args.results)
    out = Path(args.out) if args.out else csv_path.with_name("replay.html")
    if out.is_dir():
        out = out / "replay.html"
    replay = load_replay(csv_path)  # bad input: nothing written, no directory made
    if replay.incomplete:
        print(f"traverse view: warning: {csv_path}: incomplete run ({replay.incomplete})", file=sys.stderr)
    # locked like the plots: refused while a run writes there; listed in the status file beside the CSV
    with OutputDirectory(out.parent, status_path(csv_path).name) as outdir:
        print(f"wrote {outdir.wrote(write_replay(replay, out))}")
    return EXIT_OK


def cmd_export_ssp(args) -> int:
    from orchestrator.ssp import export_scenario

    result = export_scenario(args.scenario, args.out, stop=args.stop, step=args.step)
    print(f"wrote {result.path}: {len(result.elements)} components (SSP 1.0; element names: '.' -> '__')")
    for w in result.warnings:
        print(f"  warning: {w}")
    return EXIT_OK


def cmd_expand(args) -> int:
    from orchestrator.slots import conversion_report
    from orchestrator.structure import describe

    scenario, structure = prepare_system(args.scenario, build_stale=not args.no_build)
    print(describe(structure))
    conversions = conversion_report(scenario, structure)
    print(f"unit conversions ({len(conversions)}):")
    for line in conversions:
        print(f"  {line}")
    return EXIT_OK


def cmd_check_slot(args) -> int:
    from orchestrator.fmi import read_fmu
    from orchestrator.slots import check_slot, contract, conversions, roles

    c = contract(args.slot, args.role)
    problems = check_slot(args.fmu, args.slot, args.role)
    if problems:
        print(f"{args.fmu}: does not fit slot {c.label}: {len(problems)} problem(s)")
        for p in problems:
            print(f"  {p}")
        return EXIT_BAD_INPUT
    print(f"{args.fmu}: fits slot {c.label}")
    for line in conversions(read_fmu(args.fmu, strict=False), args.slot, args.role):
        print(f"  converted on its connections: {line}")
    if args.role is None and roles(args.slot):
        print(f"  (checked the part every role needs; --role {' | '.join(roles(args.slot))} checks a role)")
    return EXIT_OK


def cmd_compare_followers(args) -> int:
    from orchestrator.api import load_experiment
    from orchestrator.compare import DEFAULT_SCENARIO, compare_followers, table_rows

    scenario = args.scenario or DEFAULT_SCENARIO
    with OutputDirectory(args.out, "results.csv.status.json") as outdir:
        load_experiment(scenario, stop=args.stop, step=args.step)  # bad input: the old results stay
        outdir.begin()
        numbers, paths = compare_followers(
            scenario,
            args.out,
            stop=args.stop,
            step=args.step,
            progress=None if args.quiet else _Progress().observe,
        )
        for path in paths:
            print(f"wrote {outdir.wrote(path)}")
    rows = table_rows(numbers)
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    for r in rows:
        print("  " + "  ".join(c.rjust(w) if i > 1 else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths))))
    return EXIT_OK


def cmd_validate(args) -> int:
    from orchestrator.api import load_experiment
    from orchestrator.experiment import check_experiment

    experiment = load_experiment(args.scenario, build_stale=not args.no_build, step=args.step, stop=args.stop)
    check_experiment(experiment)  # the FMUs instantiated and initialized, the master set up: as run does
    for warning in experiment.warnings:
        print(f"traverse validate: warning: {warning}", file=sys.stderr)
    s = experiment.structure
    print(
        f"{experiment.source}: valid ({len(s.components)} components, {len(s.connections)} connections, "
        f"{len(s.events)} events, {len(s.unconnected_inputs())} unconnected inputs; {experiment.algorithm} "
        f"from {experiment.start:g} to {experiment.stop:g} s, step {experiment.step:g} s: set up and initialized)"
    )
    return EXIT_OK


def cmd_inspect(args) -> int:
    from orchestrator.fmi import read_fmu

    if Path(args.fmu).suffix.lower() != ".fmu":  # a scenario or an SSP system: the FMU of every component
        from orchestrator.api import load_experiment

        structure = load_experiment(args.fmu, build_stale=False).structure
        for name in structure.names:
            print(f"component {name}:")
            _inspect(structure.fmus[name], args.causality)
        return EXIT_OK
    _inspect(read_fmu(args.fmu, strict=False), args.causality)
    return EXIT_OK


def _inspect(info, causality: str | None) -> None:
    print(f"{info.path}: {info.model_name} (FMI {info.fmi_version} co-simulation, {info.generation_tool})")
    if info.description:
        print(f"  {info.description}")
    rows = [("name", "causality", "variability", "type", "unit", "start", "description")]
    for v in info.variables.values():
        if causality and v.causality != causality:
            continue
        start = "" if v.start is None else (v.start.hex() if isinstance(v.start, bytes) else str(v.start))
        rows.append((v.name, v.causality, v.variability, v.type, v.unit or "", start, v.description or ""))
    widths = [min(40, max(len(r[i]) for r in rows)) for i in range(6)]
    for r in rows:
        print("  " + "  ".join(c.ljust(w) for c, w in zip(r[:6], widths)) + "  " + r[6])
    for p in info.problems:
        print(f"  problem: {p}")


def cmd_plot(args) -> int:
    from orchestrator.figures import FigureDrawers
    from orchestrator.plots import FIGURES
    from orchestrator.run_metadata import status_path

    # the directory is locked while the figures are written (refused while a run writes there); a status
    # file beside the CSV lists them, so that the next run there removes them with its own
    out = Path(args.out) if args.out else Path(args.results).parent
    with OutputDirectory(out, status_path(Path(args.results)).name) as outdir, FigureDrawers(FIGURES) as drawers:
        for path in drawers.draw(args.results, out):  # the two figures at once
            print(f"wrote {outdir.wrote(path)}")
    return EXIT_OK


def cmd_study_step(args) -> int:
    from orchestrator.study import DEFAULT_ALGORITHMS, DEFAULT_STEPS, check_scenarios, parse_budget, run_step_study

    budget = parse_budget(args.budget)
    levels = {}
    if not args.verbose:  # a diverging run is an expected outcome of the study: its FMU's error log is noise
        levels = {"traverse.instance": logging.CRITICAL, "traverse.fmu": logging.CRITICAL}
        if args.jobs > 1:  # the local cluster's INFO chatter would bury the study's progress lines
            import distributed  # noqa: F401 - its import configures its loggers; quieten them after that

            levels["distributed"] = logging.WARNING
    with logger_levels(levels), OutputDirectory(args.out, "study.json") as outdir:
        # every scenario's problems at once, before anything runs; bad input leaves the old study as it was
        check_scenarios(
            args.scenarios,
            steps=args.steps or DEFAULT_STEPS,
            stop=args.stop,
            fmu_dir=args.fmu_dir,
            progress=lambda text: print(text, file=sys.stderr),
        )
        outdir.begin()
        result = run_step_study(
            args.scenarios,
            steps=args.steps or DEFAULT_STEPS,
            algorithms=args.algorithms or DEFAULT_ALGORITHMS,
            budget=budget,
            stop=args.stop,
            out=args.out,
            jobs=args.jobs,
            fmu_dir=args.fmu_dir,
            progress=None if args.quiet else (lambda text: print(text, file=sys.stderr, flush=True)),
        )
        for path in result.files:
            print(f"wrote {outdir.wrote(path)}")
    rec = result.recommendation
    if rec is None:
        everywhere = " on every scenario" if len(args.scenarios) > 1 else ""
        print(f"no step of any algorithm meets the budget{everywhere} (" + ", ".join(lim.label for lim in budget) + ")")
        return EXIT_OK
    several = ""
    if "budget_ratios" in rec:  # over several scenarios: its cost summed, its errors on each
        ratios = ", ".join(f"{Path(s).name} {r:.2f}" for s, r in rec["budget_ratios"].items())
        several = f" on every scenario ({ratios})"
    print(
        f"recommended: {rec['algorithm']} at h = {rec['step']:g} s ({rec['cpu_time']:.1f} s CPU, "
        f"{rec['wall_time']:.1f} s wall, {rec['real_time_factor']:.2f}x real time; "
        f"worst error {rec['budget_ratio']:.2f} of its budget{several})"
    )
    return EXIT_OK


def cmd_reference(args) -> int:
    from orchestrator.figures import FigureDrawers
    from orchestrator.plots import FIGURES
    from orchestrator.run_metadata import reference_record, status_path, write_json

    out = Path(args.out)
    drawers = FigureDrawers(() if args.no_plots else FIGURES)  # matplotlib imported beside the solve
    with OutputDirectory(out, "reference.csv.status.json") as outdir, drawers:
        bar = None if args.quiet else _Progress()

        def progress(t: float, stop: float) -> None:  # once per controller sample: a signal stops the solve here
            STOP_REQUEST.check(t)
            if bar is not None:
                bar(t, stop)

        result = run_reference_scenario(args.scenario, stop=args.stop, rtol=args.rtol, progress=progress)
        stop = result.time[-1]
        outdir.begin()
        csv_path = outdir.wrote(result.write_csv(out / "reference.csv"))
        wp = outdir.wrote(out / "waypoints.json")
        wp.write_text(json.dumps(result.waypoints))
        write_json(
            status_path(csv_path),
            {
                "completed": True,
                "stopped_at": stop,
                "rows": len(result.time),
                "csv": csv_path.name,
                "run": reference_record(args.scenario, result, stop=stop, rtol=args.rtol),
                "diagnostics": {"switches": result.switches},
            },
        )
        print(
            f"wrote {csv_path} ({len(result.time)} rows, {len(result.columns)} signals) "
            f"in {_seconds(result.wall_time)} s wall, {stop / result.wall_time:.1f}x real time; "
            f"{result.stats['clutch_events']} clutch events, {result.stats['shifts']} shifts"
        )
        if not args.no_plots:  # the way points from waypoints.json beside the CSV
            for path in drawers.draw(csv_path, out):
                print(f"wrote {outdir.wrote(path)}")
    return EXIT_OK


def cmd_build(args) -> int:
    from components.fmu.build import ALL_FMUS, build_all, stale_fmus

    if args.check:
        stale = stale_fmus(args.out, ALL_FMUS)
        for _, reason in stale:
            print(reason)
        if not stale:
            print(f"all FMUs in {args.out} are current")
        return EXIT_FAILED if stale else EXIT_OK
    for path in build_all(args.out, only_stale=args.stale_only):
        print(f"built {path}")
    return EXIT_OK


def cmd_sweep(args) -> int:
    from orchestrator.sweep import STATUS_ERROR, STATUS_LOST, STATUS_OK, load_sweep, run_sweep

    if args.workers is not None and args.scheduler is not None:
        raise TraverseError("--workers sizes a local cluster; an existing cluster (--scheduler) is used as it is")
    sweep = load_sweep(args.sweep)
    out = Path(args.out) if args.out else Path("results") / sweep.path.stem
    stream = sys.stderr
    tty = stream.isatty()

    if not args.verbose:  # the cluster's own INFO chatter would bury the progress bar
        import distributed  # noqa: F401 - its import configures its loggers; quieten them after that

        logging.getLogger("distributed").setLevel(logging.WARNING)

    def progress(p) -> None:
        if args.quiet or p.total == 0:
            return
        if p.done == 0 and p.shared:  # before the bar: its first cases wait for the recordings
            print(
                f"traverse sweep: {p.shared} of {p.total} cases share {p.recordings} upstream subsystem(s) (the same "
                f"leader), each run once and replayed (--no-share: every case whole)",
                file=stream,
            )
        total = max(p.total, 1)
        width = 30
        filled = int(width * p.done / total)
        rate = p.throughput * 60.0
        eta = f"ETA {p.eta:5.0f} s" if p.done else "ETA     ? s"
        msg = (
            f"[{'#' * filled}{'-' * (width - filled)}] {p.done}/{p.total} cases ({p.failed} not ok, "
            f"{p.skipped} done before)  {rate:6.1f} cases/min  {eta}"
        )
        stream.write(("\r" + msg) if tty else (msg + "\n"))
        if tty and p.done == p.total:
            stream.write("\n")
        stream.flush()

    t0 = time.perf_counter()
    try:
        table = run_sweep(
            sweep,
            out=out,
            workers=args.workers,
            scheduler=args.scheduler,
            progress=progress,
            retry_failed=args.retry_failed,
            share=not args.no_share,
            fmu_dir=args.fmu_dir,
            interrupt=STOP_REQUEST.check,
        )
    except (KeyboardInterrupt, RunInterrupted) as exc:
        name = exc.signal_name if isinstance(exc, RunInterrupted) else "SIGINT"
        print(
            f"\ntraverse sweep: interrupted by {name}; the cases finished so far are in {out / 'results.csv'} "
            f"(the cases running were cancelled and left no row): rerun the same command to run the rest",
            file=sys.stderr,
        )
        return exc.exit_code if isinstance(exc, RunInterrupted) else EXIT_SIGINT
    wall = time.perf_counter() - t0
    counts = table["status"].value_counts().to_dict()
    ran = len(table.attrs["ran"])
    print(
        f"wrote {table.attrs['path']}: {len(table)} cases ("
        + ", ".join(f"{n} {s}" for s, n in sorted(counts.items()))
        + f"); ran {ran} in {wall:.1f} s"
        + (f" ({ran / wall * 60:.1f} cases/min)" if ran else "")
        + f", {len(table.attrs['skipped'])} done before"
        + (f", {len(table.attrs['stale'])} rerun because their FMUs changed" if table.attrs["stale"] else "")
    )
    ran_rows = table[table["case_id"].isin(table.attrs["ran"])]
    replayed = ran_rows["replayed"].fillna("").astype(bool).sum() if "replayed" in ran_rows else 0
    if replayed:
        print(f"  {replayed} of them replayed an upstream subsystem shared with other cases (column 'replayed')")
    bad = table[table["status"] != STATUS_OK]
    for _, row in bad.head(20).iterrows():
        print(f"  case {row['case']} ({row['case_id']}) {row['status']}: {row['error']}")
    if len(bad) > 20:
        print(f"  ... and {len(bad) - 20} more cases not ok (column 'error' of the table)")
    return EXIT_FAILED if table["status"].isin((STATUS_LOST, STATUS_ERROR)).any() else EXIT_OK


def cmd_plot_sweep(args) -> int:
    from orchestrator.plot_sweep import plot_sweep

    for path in plot_sweep(args.results, metric=args.metric, x=args.x, y=args.y, out=args.out):
        print(f"wrote {path}")
    return EXIT_OK
