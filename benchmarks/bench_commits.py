"""The paper scenario's step loop on this checkout against another commit, side by side in one run.

Each side runs in its own fresh interpreter on its own tree (the other commit is checked out into a
temporary git worktree, its FMUs built there), the two alternating ``--repeats`` times so that the
machine's load falls on both alike. Printed: per side the medians of the step loop's wall time
(``RunResult.wall_time``: instantiation, initialization and stepping) and of the whole run's CPU time,
and the ratios this checkout / the other. Use it for "no slower than before" claims:

    python benchmarks/bench_commits.py --base 83f7715 [--repeats 5] [--stop 60] [--scenario ...]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# Runs inside each tree: only what every version of the API has (run_scenario -> (result, recorder)).
_CHILD = """
import json, sys, time
from orchestrator.api import run_scenario
cpu0 = time.process_time()
result, _ = run_scenario(sys.argv[1], stop=float(sys.argv[2]), variables=[])
print(json.dumps({"loop_wall": result.wall_time, "cpu": time.process_time() - cpu0}))
"""


def _run(tree: Path, scenario: str, stop: float) -> dict[str, float]:
    env = {**os.environ, "PYTHONPATH": str(tree), "PYTHONHASHSEED": "0"}
    out = subprocess.run(
        [sys.executable, "-c", _CHILD, scenario, str(stop)],
        cwd=tree,
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--base", required=True, help="the commit to compare with (any git revision)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--stop", type=float, default=60.0)
    ap.add_argument("--scenario", default="scenarios/leader_follower.toml")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="traverse_base_") as tmp:
        base = Path(tmp) / "tree"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(base), args.base], check=True)
        try:
            for tree in (base, ROOT):  # build each side's FMUs before timing anything
                subprocess.run(
                    [sys.executable, "-m", "components.fmu.build"],
                    cwd=tree,
                    check=True,
                    env={**os.environ, "PYTHONPATH": str(tree)},
                    capture_output=True,
                )
            runs: dict[str, list[dict[str, float]]] = {"base": [], "this": []}
            for _ in range(args.repeats):
                runs["base"].append(_run(base, args.scenario, args.stop))
                runs["this"].append(_run(ROOT, args.scenario, args.stop))
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(base)], check=False)
    med = {side: {k: statistics.median(r[k] for r in rs) for k in ("loop_wall", "cpu")} for side, rs in runs.items()}
    print(f"{args.scenario}, {args.stop:g} s, medians of {args.repeats} alternating runs")
    for side, label in (("base", args.base), ("this", "this checkout")):
        print(f"  {label:>14}: step loop {med[side]['loop_wall']:.2f} s wall, run {med[side]['cpu']:.2f} s CPU")
    print(
        f"  this / base: step loop {med['this']['loop_wall'] / med['base']['loop_wall']:.3f}, "
        f"CPU {med['this']['cpu'] / med['base']['cpu']:.3f}"
    )


if __name__ == "__main__":
    main()
