"""Co-simulation against the monolithic reference: speed of the paper scenario, cost per tractor, where the time goes.

Three figures, each measured side by side in one run (runs alternate, medians over ``--repeats``):

1. the paper's section-4 scenario (scenarios/leader_follower.toml, 60 s) co-simulated at the scenario's own
   step and algorithm (the step study's recommendation) against the monolithic reference
   (``traverse reference``: scipy Radau, rtol 1e-7): wall time of each, their ratio, the real-time factor,
   and the co-simulation's errors against the reference with the step study's default budget;
2. the cost per tractor of convoys of 1, 2, 4 and 8 tractors (the first n vehicles of
   scenarios/convoy_8.toml, ``--convoy-stop`` seconds): wall seconds per simulated second and tractor,
   which must stay flat as the convoy grows (linear cost), for the co-simulation and the reference;
3. where the co-simulation's time goes, from Simulation's profile of the paper-scenario runs: doStep per
   component slot, value exchange (including the FMUs' output computation it triggers), FMU state save and
   restore (iterative algorithms), and the master itself.

Wall times on a shared machine move with the load; CPU times (time.process_time of this process) are printed
next to them and are the steadier of the two.

    python benchmarks/bench_cosim.py [--repeats 3] [--stop 60] [--convoy-stop 10] [--sizes 1 2 4 8]
"""

from __future__ import annotations

import argparse
import logging
import platform
import statistics
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from components.fmu.build import build_all  # noqa: E402
from orchestrator.api import prepare_system, run_reference_scenario, sample_time, vehicle_specs  # noqa: E402
from orchestrator.observers import MemoryRecorder  # noqa: E402
from orchestrator.scenario import load_scenario  # noqa: E402
from orchestrator.simulation import Simulation  # noqa: E402
from orchestrator.study import DEFAULT_BUDGET, recorded_columns, signal_errors, vehicle_roles  # noqa: E402

PAPER = ROOT / "scenarios" / "leader_follower.toml"
CONVOY = ROOT / "scenarios" / "convoy_8.toml"
SLOTS = ("engine", "clutch_transmission", "steering", "body", "controller")


def timed(fn):
    w0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w0, time.process_time() - c0


def cosim(path, stop, *, record=False):
    """One co-simulation at the scenario's step and algorithm: (RunResult, recorder or None)."""
    scenario, structure = prepare_system(path, build_stale=False)
    roles = vehicle_roles(scenario)
    observers = []
    rec = None
    if record:
        rec = MemoryRecorder(recorded_columns(roles), interval=max(1, round(scenario.output_interval / scenario.step)))
        observers.append(rec)
    with Simulation(structure, scenario.step, scenario.algorithm, observers) as sim:
        result = sim.run(stop, scenario.start)
    return result, rec


def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r} as TOML")


def toml_text(doc: dict, prefix: str = "") -> str:
    """A scenario document as TOML (tables of scalars and lists, nested tables)."""
    lines, tables = [], []
    for k, v in doc.items():
        if isinstance(v, dict):
            tables.append((k, v))
        else:
            lines.append(f"{k} = {toml_value(v)}")
    out = "\n".join(lines) + ("\n" if lines else "")
    for k, v in tables:
        name = f"{prefix}{k}"
        out += f"\n[{name}]\n" + toml_text(v, name + ".")
    return out


def convoy_file(n: int, directory: Path) -> Path:
    """The first n vehicles of scenarios/convoy_8.toml as a scenario file."""
    with open(CONVOY, "rb") as fh:
        doc = tomllib.load(fh)
    names = list(doc["vehicles"])[:n]
    doc["vehicles"] = {k: doc["vehicles"][k] for k in names}
    path = directory / f"convoy_{n}.toml"
    path.write_text(toml_text(doc))
    return path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--stop", type=float, default=60.0, help="paper scenario window [s] (default 60)")
    ap.add_argument("--convoy-stop", type=float, default=10.0, help="convoy window [s] (default 10)")
    ap.add_argument("--sizes", type=int, nargs="+", default=[1, 2, 4, 8])
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    for path in build_all(only_stale=True):
        print(f"built {path}", file=sys.stderr)
    scenario = load_scenario(PAPER)
    cpu = next(
        (ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo") if ln.startswith("model name")),
        platform.processor(),
    )
    print(
        f"machine: {cpu}, {len(__import__('os').sched_getaffinity(0))} cores, Python {platform.python_version()}; "
        f"medians of {args.repeats} runs"
    )

    # 1. the paper scenario against the reference ------------------------------------------------------
    co_wall, co_cpu, ref_wall, ref_cpu, profiles, loops = [], [], [], [], [], []
    last = ref = None
    for i in range(args.repeats):
        (result, rec), w, c = timed(lambda i=i: cosim(PAPER, args.stop, record=(i == args.repeats - 1)))
        co_wall.append(w)
        co_cpu.append(c)
        profiles.append(result.profile)
        loops.append(result.wall_time)
        if rec is not None:
            last = rec
        ref, w, c = timed(lambda: run_reference_scenario(PAPER, stop=args.stop))
        ref_wall.append(w)
        ref_cpu.append(c)
    cw, cc, rw, rc = (statistics.median(x) for x in (co_wall, co_cpu, ref_wall, ref_cpu))
    print(
        f"\n1. {PAPER.name}, {args.stop:g} s: co-simulation ({scenario.algorithm}, h = {scenario.step * 1e3:g} ms) "
        f"against the monolithic reference"
    )
    print(f"   {'':28s}{'wall [s]':>10s}{'cpu [s]':>10s}{'x real time':>13s}")
    print(f"   {'co-simulation':28s}{cw:10.2f}{cc:10.2f}{args.stop / cw:13.2f}")
    print(f"   {'monolithic reference':28s}{rw:10.2f}{rc:10.2f}{args.stop / rw:13.2f}")
    print(
        f"   co-simulation / reference: wall {cw / rw:.2f}, cpu {cc / rc:.2f} (each: the whole run, scenario "
        f"reading and trim included; the co-simulation's instantiation and step loop alone: "
        f"{statistics.median(loops):.2f} s wall)"
    )
    data = {n: last[n] for n in last.columns}
    errors = signal_errors(
        data, last.time, ref.columns, ref.time, vehicle_roles(scenario), sample_time(vehicle_specs(scenario))
    )
    worst = 0.0
    print("   errors against the reference (budget of the step study):")
    for lim in DEFAULT_BUDGET:
        e = errors[lim.signal][lim.metric]
        worst = max(worst, e / lim.value)
        print(
            f"     {lim.signal:18s} {lim.metric} {e:10.3g}  (budget {lim.value:g}{', OVER' if e > lim.value else ''})"
        )
    print(f"   worst error / budget: {worst:.3f}")

    # 2. cost per tractor ----------------------------------------------------------------------------------
    print(
        f"\n2. cost per tractor, convoys of {', '.join(map(str, args.sizes))} (scenarios/convoy_8.toml, "
        f"{args.convoy_stop:g} s): wall [ms] per simulated second and tractor"
    )
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        files = {n: convoy_file(n, Path(tmp)) for n in args.sizes}
        for n in args.sizes:
            prepare_system(files[n], build_stale=False)  # trims and FMU reads outside the timing
        samples = {n: ([], [], [], []) for n in args.sizes}
        for _ in range(args.repeats):
            for n in args.sizes:
                _, w, c = timed(lambda n=n: cosim(files[n], args.convoy_stop))
                samples[n][0].append(w)
                samples[n][1].append(c)
                _, w, c = timed(lambda n=n: run_reference_scenario(files[n], stop=args.convoy_stop))
                samples[n][2].append(w)
                samples[n][3].append(c)
    print(
        f"   {'tractors':>8s}{'co-sim wall':>13s}{'co-sim cpu':>12s}{'x real time':>13s}{'per tractor':>13s}"
        f"{'vs 1':>7s}{'reference':>11s}{'per tractor':>13s}"
    )
    base = None
    for n in args.sizes:
        w, c, rw_, rc_ = (statistics.median(x) for x in samples[n])
        per = 1e3 * c / (n * args.convoy_stop)
        base = base or per
        rows.append((n, w, c, rw_, rc_))
        print(
            f"   {n:8d}{w:12.2f}s{c:11.2f}s{args.convoy_stop / w:13.2f}{per:11.1f}ms{per / base:7.2f}"
            f"{rc_:10.2f}s{1e3 * rc_ / (n * args.convoy_stop):11.1f}ms"
        )
    ns = np.array([r[0] for r in rows], dtype=float)
    cpu = np.array([r[2] for r in rows])
    slope, intercept = np.polyfit(ns, cpu, 1)
    fit = np.polyval([slope, intercept], ns)
    print(
        f"   linear fit of co-simulation cpu: {slope:.2f} s per tractor + {intercept:.2f} s "
        f"(largest deviation {np.max(np.abs(cpu - fit) / cpu) * 100:.1f} % of the run)"
    )

    # 3. where the time goes ------------------------------------------------------------------------------
    print(f"\n3. where the co-simulation's time goes ({PAPER.name}, median of {args.repeats} runs, wall)")
    med = lambda xs: statistics.median(xs)  # noqa: E731
    total = med([p.total for p in profiles])
    parts = []
    for slot in SLOTS:
        parts.append(
            (f"doStep {slot}", med([sum(t for k, t in p.do_step.items() if k.endswith("." + slot)) for p in profiles]))
        )
    parts += [
        ("exchange (get/set, outputs)", med([p.exchange for p in profiles])),
        ("FMU state save/restore", med([p.state for p in profiles])),
        ("master", med([p.master for p in profiles])),
    ]
    for name, t in parts:
        print(f"   {name:30s}{t:8.2f} s {100 * t / total:5.1f} %")
    print(f"   {'total step loop':30s}{total:8.2f} s")
    calls = profiles[-1].do_step_calls
    print(
        f"   doStep calls per component: {max(calls.values())}; "
        f"iterated group evaluations: {profiles[-1].iterations} over "
        f"{profiles[-1].iterated_steps + profiles[-1].held_steps} group steps"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
