"""The paper scenario's step loop on this checkout against another commit, side by side in one run.

Each side runs in its own fresh interpreter on its own tree (the other commit is checked out into a
temporary git worktree, its FMUs built there), the two alternating ``--repeats`` times so that the
machine's load falls on both alike. Printed: per side the medians of the step loop's wall time
(``RunResult.wall_time``: instantiation, initialization and stepping) and of the whole run's CPU time,
and the ratios this checkout / the other, with a yardstick of how fast the machine ran Python meanwhile
(a fixed loop before each pair). Use it for "no slower than before" claims:

    python benchmarks/bench_commits.py --base 83f7715 [--repeats 5] [--stop 60] [--scenario ...]

``--setup`` times the whole ``traverse validate`` process instead: everything a run does before its first
step (start-up, the scenario, the trims, FMU loading, instantiation, the masters' set-up, initialization).
``--convoy N`` (with ``--setup``) validates a convoy of N tractors, each following the one ahead, made from
``scenarios/convoy_8.toml``'s leader, for the set-up's growth with the system.

``--whole`` times the whole ``traverse run`` process instead (start-up, FMU loading, the loop, CSV, the
plots and the replay page: what a user waits for), its wall and CPU time; ``--this-args`` are extra
``traverse run`` options for this checkout only (``--this-args=--no-estimate`` against a commit from
before the error estimate).

Both trees are byte-compiled first (``compileall``), as an installed package or any second start is: a
machine with ``PYTHONDONTWRITEBYTECODE=1`` (this one) would otherwise compile the project's ~80 modules
at every start (0.3-0.4 s of a 5 s run), or only on the side that has a ``__pycache__`` from earlier.
``--no-bytecode`` removes both trees' ``__pycache__`` folders instead: every start compiles.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shlex
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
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


def _whole(tree: Path, scenario: str, stop: float, extra: list[str], command: str = "run") -> dict[str, float]:
    env = {**os.environ, "PYTHONPATH": str(tree), "PYTHONHASHSEED": "0"}
    with tempfile.TemporaryDirectory(prefix="traverse_whole_") as out:
        if command == "run":
            argv = ["run", scenario, "--out", out, "--stop", str(stop), "-q", *extra]
        else:
            argv = ["validate", scenario, "--stop", str(stop)]
        t0, usage0 = time.perf_counter(), resource.getrusage(resource.RUSAGE_CHILDREN)
        command = [sys.executable, "-m", "orchestrator.entry", *argv]
        subprocess.run(command, cwd=tree, env=env, capture_output=True, check=True)
        wall, usage = time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (usage.ru_utime - usage0.ru_utime) + (usage.ru_stime - usage0.ru_stime)
    return {"loop_wall": wall, "cpu": cpu}


def convoy(tractors: int, path: Path) -> Path:
    """A scenario of ``tractors`` tractors in column, each following the one ahead, 50 m behind and 1 m to
    the right of it (convoy_8's formation), written to ``path``."""
    text = (ROOT / "scenarios" / "convoy_8.toml").read_text(encoding="utf-8").split("[vehicles.follower1]")[0]
    ahead = "leader"
    for k in range(1, tractors):
        text += f'\n[vehicles.follower{k}]\ncontroller = "follower"\nleader = "{ahead}"\n'
        text += f"position = [{120.0 - 50.0 * k!r}, {210.0 - k!r}]\n"
        ahead = f"follower{k}"
    path.write_text(text, encoding="utf-8")
    return path


_YARDSTICK = compile("total = 0\nfor i in range(10_000_000):\n    total += i\n", "<yardstick>", "exec")


def _yardstick() -> float:
    """Seconds of a fixed pure-Python loop (10^7 additions to a module-level name, as the README's figures
    of this machine were taken: 0.68 s at its usual speed): how fast this machine runs Python right now.
    The VM here has spells several times slower than usual; absolute targets (5x real time) are judged
    only in a spell where this takes its usual time, ratios in any."""
    t0 = time.perf_counter()
    exec(_YARDSTICK, {})
    return time.perf_counter() - t0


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


def _bytecode(tree: Path, compiled: bool) -> None:
    """The tree's own packages byte-compiled (``compiled``) or without any ``__pycache__``."""
    packages = [str(tree / p) for p in ("orchestrator", "components")]
    if compiled:
        subprocess.run([sys.executable, "-m", "compileall", "-q", *packages], check=True, capture_output=True)
        return
    for package in packages:
        for cache in Path(package).rglob("__pycache__"):
            shutil.rmtree(cache)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--base", required=True, help="the commit to compare with (any git revision)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--stop", type=float, default=60.0)
    ap.add_argument("--scenario", default="scenarios/leader_follower.toml")
    ap.add_argument("--whole", action="store_true", help="time the whole traverse run process, plots included")
    ap.add_argument("--setup", action="store_true", help="time the whole traverse validate process: the set-up")
    ap.add_argument("--convoy", type=int, help="with --setup: a convoy of this many tractors as the scenario")
    ap.add_argument("--this-args", default="", help="extra traverse run options for this checkout (with --whole)")
    ap.add_argument("--no-bytecode", action="store_true", help="no __pycache__ in either tree: every start compiles")
    args = ap.parse_args()
    extra = shlex.split(args.this_args)
    with tempfile.TemporaryDirectory(prefix="traverse_base_") as tmp:
        if args.convoy:
            args.scenario = str(convoy(args.convoy, Path(tmp) / f"convoy_{args.convoy}.toml"))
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
                _bytecode(tree, not args.no_bytecode)
            runs: dict[str, list[dict[str, float]]] = {"base": [], "this": []}
            yardsticks = []
            for _ in range(args.repeats):
                yardsticks.append(_yardstick())
                if args.setup:
                    runs["base"].append(_whole(base, args.scenario, args.stop, [], "validate"))
                    runs["this"].append(_whole(ROOT, args.scenario, args.stop, [], "validate"))
                elif args.whole:
                    runs["base"].append(_whole(base, args.scenario, args.stop, []))
                    runs["this"].append(_whole(ROOT, args.scenario, args.stop, extra))
                else:
                    runs["base"].append(_run(base, args.scenario, args.stop))
                    runs["this"].append(_run(ROOT, args.scenario, args.stop))
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(base)], check=False)
    med = {side: {k: statistics.median(r[k] for r in rs) for k in ("loop_wall", "cpu")} for side, rs in runs.items()}
    what = "set-up (validate)" if args.setup else "whole process" if args.whole else "step loop"
    print(
        f"{args.scenario}, {args.stop:g} s, medians of {args.repeats} alternating runs"
        + (f" ({what}; this checkout with {args.this_args})" if extra else "")
    )
    for side, label in (("base", args.base), ("this", "this checkout")):
        wall = med[side]["loop_wall"]
        walls = [r["loop_wall"] for r in runs[side]]
        pace = "" if args.setup else f"{args.stop / wall:.1f}x real time; "
        print(
            f"  {label:>14}: {what} {wall:.2f} s wall ({pace}runs {min(walls):.2f}-"
            f"{max(walls):.2f} s), {med[side]['cpu']:.2f} s CPU"
        )
    print(
        f"  this / base: {what} {med['this']['loop_wall'] / med['base']['loop_wall']:.3f}, "
        f"CPU {med['this']['cpu'] / med['base']['cpu']:.3f}"
    )
    print(
        f"  yardstick (10^7 pure-Python additions before each pair): median {statistics.median(yardsticks):.2f} s, "
        f"{min(yardsticks):.2f}-{max(yardsticks):.2f} s (about 0.7 s at this machine's usual speed)"
    )


if __name__ == "__main__":
    main()
