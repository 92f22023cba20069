"""pythonfmu FMUs called directly against the same FMUs through their binary, side by side in one run.

Two measurements, each alternating the two ways so that the machine's load falls on both alike:

* per call (one process, the paper's body FMU): the medians of ``--calls`` gets of all its Real outputs,
  sets of its Real inputs and doSteps of 20 ms, each way;
* per run (fresh interpreters, ``TRAVERSE_PYTHON_FMUS=binary`` or ``direct``): the scenario's step loop
  (``RunResult.wall_time``) and the whole run's CPU time, ``--repeats`` times each, medians and ratios.

    python benchmarks/bench_direct.py [--repeats 5] [--stop 60] [--scenario scenarios/leader_follower.toml]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

_CHILD = """
import json, sys, time
from orchestrator.api import run_scenario
cpu0 = time.process_time()
result, _ = run_scenario(sys.argv[1], stop=float(sys.argv[2]), variables=[])
print(json.dumps({"loop_wall": result.wall_time, "cpu": time.process_time() - cpu0}))
"""


def _run(mode: str, scenario: str, stop: float) -> dict[str, float]:
    env = {**os.environ, "TRAVERSE_PYTHON_FMUS": mode, "PYTHONHASHSEED": "0"}
    out = subprocess.run(
        [sys.executable, "-c", _CHILD, scenario, str(stop)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def per_call(calls: int, rounds: int) -> dict[str, dict[str, float]]:
    """Microseconds per get, set and doStep of the body FMU, each way (medians over ``rounds``)."""
    from orchestrator.fmi import Extractions, make_instance, read_fmu

    info = read_fmu(ROOT / "fmus" / "body.fmu")
    ex = Extractions()
    insts, calls_of = {}, {}
    try:
        for mode in ("binary", "direct"):
            os.environ["TRAVERSE_PYTHON_FMUS"] = mode
            inst = make_instance(info, mode, ex.directory(info))
            inst.instantiate()
            inst.setup_experiment(0.0)
            inst.enter_initialization_mode()
            inst.exit_initialization_mode()
            get = inst.batch("get", "Real", [v.value_reference for v in info.outputs if v.call_type == "Real"])
            put = inst.batch("set", "Real", [v.value_reference for v in info.inputs if v.call_type == "Real"])
            get()
            step = inst.step_call(0.02)
            insts[mode] = inst
            calls_of[mode] = {
                "get": get,
                "set": put,
                "doStep": lambda s=step: s.fn(s.component, 0.0, s.h, 1),
            }
        samples: dict[str, dict[str, list[float]]] = {m: {k: [] for k in calls_of[m]} for m in calls_of}
        for _ in range(rounds):
            for mode, table in calls_of.items():
                for kind, fn in table.items():
                    n = calls if kind != "doStep" else max(1, calls // 20)
                    t0 = time.perf_counter_ns()
                    for _ in range(n):
                        fn()
                    samples[mode][kind].append((time.perf_counter_ns() - t0) / n / 1000)
        return {m: {k: statistics.median(v) for k, v in kinds.items()} for m, kinds in samples.items()}
    finally:
        os.environ.pop("TRAVERSE_PYTHON_FMUS", None)
        for inst in insts.values():
            inst.free()
        ex.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--stop", type=float, default=60.0)
    ap.add_argument("--scenario", default="scenarios/leader_follower.toml")
    ap.add_argument("--calls", type=int, default=20000)
    args = ap.parse_args()
    from components.fmu.build import DEFAULT_FMU_DIR, build_all

    build_all(DEFAULT_FMU_DIR, only_stale=True)  # both ways time the same FMUs
    micro = per_call(args.calls, 5)
    print("per call on the body FMU [us], medians of 5 rounds:")
    for kind in micro["binary"]:
        b, d = micro["binary"][kind], micro["direct"][kind]
        print(f"  {kind:7s} binary {b:7.2f}  direct {d:7.2f}  saved {b - d:6.2f}  ratio {d / b:.2f}")
    runs: dict[str, list[dict[str, float]]] = {"binary": [], "direct": []}
    for _ in range(args.repeats):
        for mode in runs:
            runs[mode].append(_run(mode, args.scenario, args.stop))
    med = {m: {k: statistics.median(r[k] for r in rs) for k in ("loop_wall", "cpu")} for m, rs in runs.items()}
    print(f"{args.scenario}, {args.stop:g} s, medians of {args.repeats} alternating runs:")
    for mode, m in med.items():
        speed = args.stop / m["loop_wall"]
        print(f"  {mode:6s} step loop {m['loop_wall']:6.2f} s ({speed:5.1f}x real time)  CPU {m['cpu']:6.2f} s")
    pairs = [d["loop_wall"] / b["loop_wall"] for b, d in zip(runs["binary"], runs["direct"], strict=True)]
    print(
        f"  direct / binary: step loop {med['direct']['loop_wall'] / med['binary']['loop_wall']:.3f} "
        f"(median of the paired ratios {statistics.median(pairs):.3f}), "
        f"CPU {med['direct']['cpu'] / med['binary']['cpu']:.3f}"
    )


if __name__ == "__main__":
    main()
