"""Both figures of a results CSV (`orchestrator.plots.plot_results`), this checkout against another commit's
plots module, side by side: each run in a fresh interpreter (its peak memory is its own), alternating.

Printed per side: the medians of the in-process time of ``plot_results`` and of the process's peak
resident memory, with the interpreter's and matplotlib's own share measured by a run that imports the same
and plots nothing, and the ratios this checkout / the other:

    python benchmarks/bench_plots.py RESULTS.csv [--base 9fc4eb8] [--repeats 5]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_CHILD = """
import json, resource, sys, time, importlib.util
import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot  # imported by both sides and the baseline alike
spec = importlib.util.spec_from_file_location("plots_under_test", sys.argv[1])
mod = importlib.util.module_from_spec(spec)
spec.loader.exec_module(mod)
t0 = time.perf_counter()
if sys.argv[2] != "-":
    mod.plot_results(sys.argv[2], sys.argv[3])
seconds = time.perf_counter() - t0
print(json.dumps({"s": seconds, "rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def _run(module: Path, csv: str, out: str) -> dict[str, float]:
    r = subprocess.run(
        [sys.executable, "-c", _CHILD, str(module), csv, out], cwd=ROOT, capture_output=True, text=True, check=True
    )
    return json.loads(r.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("csv")
    ap.add_argument("--base", default="9fc4eb8", help="the commit whose orchestrator/plots.py is the other side")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp) / "plots_base.py"
        base.write_text(
            subprocess.run(
                ["git", "show", f"{args.base}:orchestrator/plots.py"],
                cwd=ROOT,
                capture_output=True,
                text=True,
                check=True,
            ).stdout
        )
        sides = {args.base: base, "this checkout": ROOT / "orchestrator" / "plots.py"}
        got: dict[str, list[dict[str, float]]] = {k: [] for k in sides}
        floor = []
        for _ in range(args.repeats):
            for name, module in sides.items():
                got[name].append(_run(module, args.csv, tmp))
            floor.append(_run(sides["this checkout"], "-", tmp)["rss_mb"])
    med = {k: {m: statistics.median(r[m] for r in v) for m in ("s", "rss_mb")} for k, v in got.items()}
    print(f"{args.csv}: both figures, medians of {args.repeats} alternating runs (fresh interpreters)")
    print(f"  interpreter + matplotlib alone: {statistics.median(floor):.0f} MB peak")
    for name, m in med.items():
        print(f"  {name:>14}: {m['s']:.3f} s in plot_results, {m['rss_mb']:.0f} MB peak")
    b, t = med[args.base], med["this checkout"]
    print(f"  this / base: time {t['s'] / b['s']:.3f}, peak memory {t['rss_mb'] / b['rss_mb']:.3f}")


if __name__ == "__main__":
    main()
