"""The ``traverse`` command line: the parser and the one error boundary every subcommand runs inside.

Exit codes: 0 success (also when an FMU ended the run itself); 1 the simulation failed (the output says where
it stopped), or its error estimate did not meet the --tolerance asked for; 2 bad input (scenario, parameter
file, arguments, output location: every problem is listed); 3 an internal error (a bug: rerun with --debug for
the traceback); 130 / 143 interrupted by SIGINT / SIGTERM (the results so far kept, marked)."""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import os
import sys
from collections.abc import Callable, Iterator

from .boundary import guarded
from .commands import (
    cmd_build,
    cmd_check_slot,
    cmd_compare_followers,
    cmd_expand,
    cmd_export_ssp,
    cmd_inspect,
    cmd_plot,
    cmd_plot_sweep,
    cmd_reference,
    cmd_run,
    cmd_study_step,
    cmd_sweep,
    cmd_validate,
    cmd_view,
)
from .exit_codes import EXIT_BAD_INPUT, EXIT_FAILED, EXIT_INTERNAL, EXIT_OK
from .interrupt import stop_on_signals

__all__ = ["EXIT_BAD_INPUT", "EXIT_FAILED", "EXIT_INTERNAL", "EXIT_OK", "build_parser", "main"]


def _positive_int(text: str) -> int:
    """An argparse type: a whole number of at least 1 (0 workers would wait forever)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {value}")
    return value


def _float_in(ok: Callable[[float], bool], expected: str) -> Callable[[str], float]:
    """An argparse type: a number for which ``ok`` holds, else "expected <expected>, got <text>"."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}") from None
        if not ok(value):
            raise argparse.ArgumentTypeError(f"expected {expected}, got {text}")
        return value

    return parse


_positive_seconds = _float_in(lambda v: 0 < v < math.inf, "a number of seconds > 0")
# a tolerance relative to a scale
_open_fraction = _float_in(lambda v: 0 < v < 1, "a number between 0 and 1")
_positive_fraction = _float_in(lambda v: 0 < v < math.inf, "a number > 0 (a fraction of the error budget)")


@contextlib.contextmanager
def _python_fmus(mode: str | None) -> Iterator[None]:
    """``--python-fmus`` for this command, through the environment so that its worker processes inherit it."""
    from orchestrator.fmi.direct import ENVIRONMENT

    before = os.environ.get(ENVIRONMENT)
    if mode is not None:
        os.environ[ENVIRONMENT] = mode
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(ENVIRONMENT, None)
        else:
            os.environ[ENVIRONMENT] = before


def build_parser() -> argparse.ArgumentParser:
    from components.fmu.build import DEFAULT_FMU_DIR
    from orchestrator.algorithms import ALGORITHMS

    p = argparse.ArgumentParser(
        prog="traverse",
        description="FMI co-simulation of tracked tractors towing polar "
        "sleds. " + __doc__.split("\n\n", 1)[1].replace("\n", " "),
    )
    p.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    p.add_argument("--debug", action="store_true", help="show the traceback of an internal error (exit 3)")
    p.add_argument(
        "--python-fmus",
        choices=("direct", "binary"),
        help="how FMUs made with pythonfmu are called: direct, their slave class in this interpreter without "
        "the C++ bridge (the default; the same results, faster), or binary, through their shared library as "
        "any other tool calls them (default: the environment's TRAVERSE_PYTHON_FMUS, else direct)",
    )
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("run", help="co-simulate a scenario with the FMUs; CSV, plots and replay into --out")
    r.add_argument("scenario", help="scenario file (TOML), or an SSP system (.ssp archive, .ssd file or SSP directory)")
    r.add_argument("--out", default="results", help="output directory (default: results)")
    r.add_argument("--stop", type=float, help="stop time [s] (default: the scenario's)")
    r.add_argument("--step", type=float, help="base communication step [s] (default: the scenario's)")
    r.add_argument(
        "--output-interval",
        type=float,
        help="time between CSV rows [s], a multiple of the step (default: the scenario's)",
    )
    r.add_argument("--algorithm", choices=tuple(ALGORITHMS), help="master algorithm (default: the scenario's)")
    r.add_argument(
        "--rtol",
        type=_open_fraction,
        help="an iterated master's tolerance (its option rtol): each coupling source within this fraction of "
        "its scale (its largest magnitude so far; default 5e-2 times the step in s, at most 1e-3). Finer removes "
        "the hose pressure's jitter from point to point, at a price (1e-5: about twice the evaluations)",
    )
    r.add_argument("--no-plots", action="store_true", help="write the CSV only (no plots, no replay)")
    r.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    r.add_argument(
        "--timeout",
        type=_positive_seconds,
        help="stop the run after this many wall seconds (exit 1, results kept and marked; a step that does "
        "not return is killed)",
    )
    r.add_argument(
        "--in-process",
        action="store_true",
        help="step the FMUs in this process, not in a supervised one (for debuggers and profilers; a crash "
        "or hang inside an FMU then leaves no marked results)",
    )
    r.add_argument(
        "--tolerance",
        type=_positive_fraction,
        help="the largest error estimate the run may have, as a fraction of the error budget (0.5: every "
        "signal within half its limit): the step is halved until the estimate meets it (at most 4 times; "
        "exit 1 if it never does; default: the scenario's simulation.tolerance, else the step is kept and a "
        "warning names every signal over its budget)",
    )
    r.add_argument(
        "--budget",
        help="the error budget the estimate is held to, as in study-step: "
        "'follower_position=0.05,engine_speed.rms=10' over the default",
    )
    r.add_argument(
        "--no-estimate",
        action="store_true",
        help="no error estimate (it runs the scenario again at twice the step, on the other core)",
    )
    r.set_defaults(func=cmd_run)

    r = sub.add_parser("export-ssp", help="write a scenario's expanded system as an SSP 1.0 archive for other tools")
    r.add_argument("scenario", help="scenario file (TOML)")
    r.add_argument("out", help="SSP archive to write (.ssp)")
    r.add_argument("--stop", type=float, help="stop time of the default experiment [s] (default: the scenario's)")
    r.add_argument("--step", type=float, help="base step [s] (default: the scenario's)")
    r.set_defaults(func=cmd_export_ssp)

    r = sub.add_parser("reference", help="monolithic reference solve of a scenario (scipy Radau)")
    r.add_argument("scenario", help="scenario file (TOML)")
    r.add_argument("--out", default="results", help="output directory (default: results)")
    r.add_argument("--stop", type=float, help="stop time [s] (default: the scenario's)")
    r.add_argument("--rtol", type=float, default=1e-7, help="relative tolerance (default: 1e-7)")
    r.add_argument("--no-plots", action="store_true", help="write the CSV only")
    r.add_argument("-q", "--quiet", action="store_true", help="no progress line")
    r.set_defaults(func=cmd_reference)

    r = sub.add_parser(
        "study-step",
        help="co-simulation error and wall time against the monolithic reference "
        "over a range of steps and algorithms; table, plots and the recommended step into --out",
    )
    r.add_argument(
        "scenarios",
        nargs="+",
        metavar="SCENARIO",
        help="scenario files (TOML); with several, a case meets the budget only if it does on every one",
    )
    r.add_argument(
        "--steps",
        type=float,
        nargs="+",
        metavar="H",
        help="base communication steps [s] (default: 0.00025 0.0005 0.001 0.002 0.005 0.01 0.02)",
    )
    r.add_argument(
        "--algorithms",
        nargs="+",
        choices=tuple(ALGORITHMS),
        metavar="NAME",
        help=f"master algorithms (default: all of {', '.join(ALGORITHMS)})",
    )
    r.add_argument(
        "--budget",
        help="error budget over the default, e.g. 'follower_position=0.05,engine_speed.rms=10' "
        "(signals: leader_position, follower_position, heading, speed, engine_speed, drawbar, pressure; "
        "see orchestrator/study.py for the defaults and why)",
    )
    r.add_argument(
        "--stop", type=float, default=30.0, help="end of the window [s] (default: 30, after the turn at 20 s)"
    )
    r.add_argument("--out", default="results/study", help="output directory (default: results/study)")
    r.add_argument(
        "--jobs",
        type=_positive_int,
        default=1,
        help="co-simulations run in parallel (default 1: undisturbed wall times)",
    )
    r.add_argument("--fmu-dir", help="FMU directory (default: the project's fmus/, stale FMUs built first)")
    r.add_argument("-q", "--quiet", action="store_true", help="no progress lines")
    r.set_defaults(func=cmd_study_step)

    for name, func, text in (
        ("expand", cmd_expand, "print the fully expanded system of a scenario"),
        ("validate", cmd_validate, "check a scenario or SSP system and its FMUs as run does, without stepping"),
    ):
        e = sub.add_parser(name, help=text)
        e.add_argument(
            "scenario", help="scenario file (TOML), or an SSP system (.ssp archive, .ssd file or SSP directory)"
        )
        e.add_argument("--no-build", action="store_true", help="do not build stale project FMUs first")
        if name == "validate":  # what run takes: the same system is checked as run would start it
            e.add_argument("--stop", type=float, help="stop time [s] (default: the scenario's)")
            e.add_argument("--step", type=float, help="base communication step [s] (default: the scenario's)")
        e.set_defaults(func=func)

    cs = sub.add_parser("check-slot", help="check an FMU against a slot's contract (orchestrator/slot_contracts.toml)")
    cs.add_argument("fmu", help="FMU file")
    cs.add_argument("slot", help="engine, clutch_transmission, steering, body or controller")
    cs.add_argument("--role", help="the controller's role: leader_driver or follower")
    cs.set_defaults(func=cmd_check_slot)

    cf = sub.add_parser(
        "compare-followers", help="the paper's case with the flexible and the rigid follower: figure and numbers"
    )
    cf.add_argument("scenario", nargs="?", help="comparison scenario (default: scenarios/compare_followers.toml)")
    cf.add_argument(
        "--out", default="results/compare_followers", help="output directory (default: results/compare_followers)"
    )
    cf.add_argument("--stop", type=float, help="stop time [s] (default: the scenario's)")
    cf.add_argument("--step", type=float, help="base communication step [s] (default: the scenario's)")
    cf.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    cf.set_defaults(func=cmd_compare_followers)

    i = sub.add_parser("inspect", help="list an FMU's variables (of every component's FMU, for a scenario or SSP)")
    i.add_argument("fmu", help="FMU file (FMI 2.0 or 3.0), or a scenario or SSP system")
    i.add_argument(
        "--causality",
        choices=("input", "output", "parameter", "local", "calculatedParameter", "independent"),
        help="only variables of this causality",
    )
    i.set_defaults(func=cmd_inspect)

    pl = sub.add_parser("plot", help="the paper's Figs. 14-15 from a results CSV")
    pl.add_argument("results", help="results CSV (traverse run or reference)")
    pl.add_argument("--out", help="output directory (default: the CSV's directory)")
    pl.set_defaults(func=cmd_plot)

    vw = sub.add_parser(
        "view", help="a self-contained HTML replay of a run: the convoy moving, with its signals (from its results CSV)"
    )
    vw.add_argument("results", help="results CSV of traverse run (its status file beside it holds the geometry)")
    vw.add_argument("--out", help="HTML file to write (default: replay.html beside the CSV)")
    vw.set_defaults(func=cmd_view)

    b = sub.add_parser("build", help="build the project's FMUs (reproducibly) into fmus/")
    b.add_argument("--out", default=str(DEFAULT_FMU_DIR), help=f"FMU directory (default: {DEFAULT_FMU_DIR})")
    b.add_argument("--check", action="store_true", help="only list missing or stale FMUs (exit 1 if any)")
    b.add_argument("--stale-only", action="store_true", help="rebuild only missing or stale FMUs")
    b.set_defaults(func=cmd_build)

    sw = sub.add_parser("sweep", help="run a parameter sweep (each case a Dask task in a worker process)")
    sw.add_argument("sweep", help="sweep file (TOML, see scenarios/sweeps/)")
    sw.add_argument(
        "--workers", type=_positive_int, help="worker processes of the local cluster (default: one per core)"
    )
    sw.add_argument("--scheduler", help="address of an existing Dask scheduler (tcp://host:8786), used unchanged")
    sw.add_argument(
        "--out", help="output directory (default: results/<sweep file name>); a rerun skips its finished cases"
    )
    sw.add_argument("--fmu-dir", help="project FMUs built here (and read by the workers) instead of fmus/")
    sw.add_argument("--retry-failed", action="store_true", help="also rerun cases that failed or were invalid")
    sw.add_argument(
        "--no-share",
        action="store_true",
        help="run every case whole; by default cases with the same upstream subsystem (the same leader) have "
        "it run once and replayed into each, with the same results",
    )
    sw.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    sw.set_defaults(func=cmd_sweep)

    ps = sub.add_parser("plot-sweep", help="plot a sweep's results: a metric against one axis or over two")
    ps.add_argument("results", help="results.csv of a sweep (or its directory)")
    ps.add_argument("--metric", help="metric column (default: the sweep's first metric)")
    ps.add_argument("--x", help="axis column along x (default: the sweep's first axis)")
    ps.add_argument("--y", help="second axis column: a heat map (default: the sweep's second axis, if any)")
    ps.add_argument("--out", help="PNG file (default: <metric>.png beside the results)")
    ps.set_defaults(func=cmd_plot_sweep)
    return p


def main(argv: list[str] | None = None) -> int:
    """Run one command; returns its exit code (never raises: whatever goes wrong is a message and a code)."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: --help (0) or a bad option value (2), already printed
        return exc.code if isinstance(exc.code, int) else EXIT_BAD_INPUT
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s"
    )

    def command() -> int:
        with stop_on_signals(), _python_fmus(args.python_fmus):
            return args.func(args)

    return guarded(f"traverse {args.command}", command, debug=args.debug)


if __name__ == "__main__":
    sys.exit(main())
