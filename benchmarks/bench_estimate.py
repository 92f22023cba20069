"""What the error estimate costs `traverse run`, side by side in one run.

Alternates whole `traverse run` processes of a scenario (default the paper's, 60 s) with the estimate (its
companion at twice the step, forked onto the other core) and with ``--no-estimate`` (fresh interpreters, no
plots, quiet), ``--repeats`` times each, and prints the medians of the process's wall time, of its CPU time
(its own and its children's: the supervised simulation and the companion) and of the step loop's wall
time (the line "simulated in ... s wall"), and the ratios with / without:

    python benchmarks/bench_estimate.py [--repeats 3] [--scenario scenarios/leader_follower.toml] [--stop 60]
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "scenarios" / "leader_follower.toml"


def one(scenario: Path, out: Path, stop: float | None, estimate: bool) -> tuple[float, float, float]:
    argv = [sys.executable, "-m", "orchestrator.entry", "run", str(scenario), "--out", str(out), "--no-plots", "-q"]
    argv += ([] if stop is None else ["--stop", str(stop)]) + ([] if estimate else ["--no-estimate"])
    before = os.times()
    t0 = time.perf_counter()
    done = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, check=True)
    wall = time.perf_counter() - t0
    after = os.times()
    cpu = (after.children_user - before.children_user) + (after.children_system - before.children_system)
    loop = re.search(r"simulated in ([0-9.]+) s wall", done.stdout)
    if loop is None:
        raise SystemExit(f"unexpected output: {done.stdout}")
    return wall, cpu, float(loop.group(1))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--scenario", type=Path, default=PAPER)
    parser.add_argument("--stop", type=float, default=None)
    args = parser.parse_args()
    runs: dict[bool, list[tuple[float, float, float]]] = {True: [], False: []}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeats):
            for estimate in (False, True) if i % 2 == 0 else (True, False):
                runs[estimate].append(one(args.scenario, Path(tmp) / f"r{i}{estimate}", args.stop, estimate))
    med = {k: [statistics.median(x[j] for x in v) for j in range(3)] for k, v in runs.items()}
    print(f"{args.scenario.name}, medians of {args.repeats} (alternated)")
    print(f"{'':20s} {'process wall':>13s} {'CPU':>9s} {'step loop':>10s}")
    for estimate, label in ((False, "--no-estimate"), (True, "with the estimate")):
        w, c, s = med[estimate]
        print(f"{label:20s} {w:11.2f} s {c:7.2f} s {s:8.2f} s")
    w0, c0, s0 = med[False]
    w1, c1, s1 = med[True]
    print(f"{'ratio':20s} {w1 / w0:13.3f} {c1 / c0:9.3f} {s1 / s0:10.3f}")


if __name__ == "__main__":
    main()
