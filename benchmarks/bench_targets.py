"""The "twice as fast" issue's absolute targets on this checkout, in one go, each judged only in a normal spell.

Real-time factors depend on how fast the machine runs at the time, and this VM has spells several times
slower than usual. So before each measurement the yardstick of ``bench_commits.py`` (a fixed pure-Python
loop, 0.68 s at this machine's usual speed) is timed, and a target counts as met or missed only where the
yardstick's median over that measurement's runs is within ``--spell`` (1.25) of its usual time; otherwise
the figure is printed as "not judged". Measured, each the median of ``--repeats`` runs:

- the paper scenario's step loop (``RunResult.wall_time``, no recording): >= 20x real time;
- the paper scenario's whole ``traverse run`` process, plots and estimate included: >= 14x;
- ``scenarios/convoy_8.toml``'s whole ``traverse run`` process: >= 5x.

The master's own cost (``bench_master.py``, a ratio) and the sweep's (against the commit before the
issue's work, ``bench_commits``-style worktree: ``--sweep``) are ratios measured side by side, judged in
any spell. Run it alone on the machine:

    python benchmarks/bench_targets.py [--repeats 3] [--sweep]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_commits as bc  # noqa: E402 - a sibling script, not a package

ROOT = bc.ROOT
PAPER = "scenarios/leader_follower.toml"
CONVOY = "scenarios/convoy_8.toml"
USUAL_YARDSTICK = 0.68  # s, the yardstick at this machine's usual speed (README, "What each change bought")
SWEEP = "scenarios/sweeps/payload_stability.toml"
SWEEP_BASE = "c40b5d0"  # the commit before the work


def _judged(factor: float, target: float, yardsticks: list[float], spell: float) -> str:
    y = statistics.median(yardsticks)
    if y > spell * USUAL_YARDSTICK:
        return f"not judged (the yardstick {y:.2f} s, {y / USUAL_YARDSTICK:.1f}x its usual time)"
    return ("met" if factor >= target else "MISSED") + f" (target {target:g}x; the yardstick {y:.2f} s)"


def _factors(measure, repeats: int, span: float) -> tuple[float, list[float], list[float]]:
    yardsticks, walls = [], []
    for _ in range(repeats):
        yardsticks.append(bc._yardstick())
        walls.append(measure())
    return span / statistics.median(walls), walls, yardsticks


def _sweep_seconds(tree: Path, out: Path) -> float:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    command = [sys.executable, "-m", "orchestrator.entry", "sweep", SWEEP, "--workers", "2", "--out", str(out)]
    t0 = time.perf_counter()
    subprocess.run(command, cwd=tree, env=env, capture_output=True, check=True)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--spell", type=float, default=1.25, help="the yardstick's largest ratio to its usual time")
    ap.add_argument("--sweep", action="store_true", help=f"also the shipped sweep against {SWEEP_BASE} (minutes)")
    args = ap.parse_args()
    subprocess.run([sys.executable, "-m", "components.fmu.build"], cwd=ROOT, check=True, capture_output=True)
    bc._bytecode(ROOT, True)
    for label, measure, span, target in (
        ("paper, step loop", lambda: bc._run(ROOT, PAPER, 60.0)["loop_wall"], 60.0, 20.0),
        ("paper, whole traverse run", lambda: bc._whole(ROOT, PAPER, 60.0, [])["loop_wall"], 60.0, 14.0),
        ("convoy_8, whole traverse run", lambda: bc._whole(ROOT, CONVOY, 60.0, [])["loop_wall"], 60.0, 5.0),
    ):
        factor, walls, yardsticks = _factors(measure, args.repeats, span)
        print(
            f"  {label:30s} {factor:5.1f}x real time (runs {min(walls):.2f}-{max(walls):.2f} s): "
            + _judged(factor, target, yardsticks, args.spell),
            flush=True,
        )
    master = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "bench_master.py"), "--stop", "50", "--repeats", "7"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=False,
    )
    print("  the master's own cost (bench_master.py; target: traverse <= 1.25x the calls alone, paired):")
    print("".join(f"    {line}\n" for line in (master.stdout or master.stderr).strip().splitlines()[-8:]), end="")
    if args.sweep:
        with tempfile.TemporaryDirectory(prefix="traverse_sweep_") as tmp:
            base = Path(tmp) / "tree"
            subprocess.run(
                ["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(base), SWEEP_BASE], check=True
            )
            try:
                env = {**os.environ, "PYTHONPATH": str(base)}
                subprocess.run([sys.executable, "-m", "components.fmu.build"], cwd=base, env=env, check=True)
                bc._bytecode(base, True)
                times: dict[str, list[float]] = {"base": [], "this": []}
                for k in range(2):  # alternating, each from an empty results directory
                    times["base"].append(_sweep_seconds(base, Path(tmp) / f"base{k}"))
                    times["this"].append(_sweep_seconds(ROOT, Path(tmp) / f"this{k}"))
            finally:
                subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(base)], check=False)
        ratio = statistics.median(times["this"]) / statistics.median(times["base"])
        verdict = "met" if ratio <= 0.5 else "MISSED"
        said = {side: ", ".join(f"{t:.1f}" for t in ts) for side, ts in times.items()}
        print(
            f"  the payload sweep (42 cases, 2 workers, alternating): {SWEEP_BASE} {said['base']} s, this "
            f"{said['this']} s: {ratio:.3f} of it, {verdict} (target 0.5)"
        )


if __name__ == "__main__":
    main()
