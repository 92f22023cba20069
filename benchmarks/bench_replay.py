"""What the replay costs: its page's size, the time it adds to `traverse run`, and its frame time in Chromium.

Runs a scenario (default the eight-tractor convoy, 60 s; or reuses ``--results DIR`` of an earlier run),
times writing ``replay.html`` from its CSV (``--repeats`` times, in this process), and plays the page in
headless Chromium (Debian's, through Playwright as tests/test_replay_browser.py does): the median, 95th
percentile and worst time to draw a frame (the view, the trails, the way points and the six signal
cursors) over ``--frames`` frames spread across the run, in the "fit all" view and following the last
vehicle, and the median interval between animation frames while it plays at 1x. Prints medians; the target
is a frame under 16 ms (60 frames a second):

    python benchmarks/bench_replay.py [--scenario scenarios/convoy_8.toml] [--results DIR] [--frames 600]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from browser import chromium, launch, open_replay  # noqa: E402

from orchestrator.replay import load_replay, write_replay  # noqa: E402

# the intervals between 180 animation frames, with ``work`` (JavaScript) done in each
INTERVALS = """(work) => new Promise((done) => {
    const stamps = [], step = new Function("stamps", "ctx", work);
    const tick = (t) => {
        stamps.push(t);
        step(stamps, ctx);
        if (stamps.length < 180) requestAnimationFrame(tick);
        else done(stamps.slice(1).map((s, i) => s - stamps[i]));
    };
    requestAnimationFrame(tick);
})"""


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(q * (len(ordered) - 1)))]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default=str(ROOT / "scenarios" / "convoy_8.toml"))
    parser.add_argument("--results", help="directory of an earlier traverse run of the scenario (skips the run)")
    parser.add_argument("--frames", type=int, default=600)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    executable = chromium()
    if executable is None:
        sys.exit("bench_replay: needs Debian's chromium and playwright")
    with tempfile.TemporaryDirectory() as tmp:
        results = Path(args.results) if args.results else Path(tmp)
        if not args.results:
            argv = [sys.executable, "-m", "orchestrator.entry", "run", args.scenario, "--out", tmp, "-q"]
            subprocess.run(argv, cwd=ROOT, check=True, capture_output=True)
        csv_path = results / "results.csv"
        html = Path(tmp) / "bench_replay.html"
        writes = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            write_replay(load_replay(csv_path), html)
            writes.append(time.perf_counter() - t0)
        print(f"{csv_path}: {csv_path.stat().st_size / 1e6:.1f} MB of CSV")
        print(f"replay.html: {html.stat().st_size / 1e6:.2f} MB, written in {statistics.median(writes):.3f} s (median)")
        with launch(executable) as browser, open_replay(browser, html) as visit:
            page = visit.page
            last = page.evaluate("replay.state(0).vehicles.at(-1).name")
            for view in ("all", last):
                page.evaluate("v => replay.setFollow(v)", view)
                frames = page.evaluate("n => replay.benchmark(n)", args.frames)
                print(
                    f"frame time, view {view!r}: median {statistics.median(frames):.2f} ms, 95 % "
                    f"{percentile(frames, 0.95):.2f} ms, worst {max(frames):.2f} ms ({len(frames)} frames)"
                )
            page.evaluate("replay.setFollow('all'); replay.seek(0); replay.setSpeed(1); replay.play()")
            intervals = page.evaluate(INTERVALS, "")
            page.evaluate("replay.pause()")
            # the floor of this browser and machine: the view's canvas only filled, in another colour each frame
            fill = "ctx.fillStyle = stamps.length % 2 ? '#fff' : '#eee'; ctx.fillRect(0, 0, 2e4, 2e4)"
            floor = page.evaluate(INTERVALS, fill)
            print(
                f"while playing at 1x: median {statistics.median(intervals):.2f} ms between animation frames "
                f"(the same page only filling its view's canvas each frame: {statistics.median(floor):.2f} ms)"
            )
            if visit.errors:
                sys.exit(f"bench_replay: console errors: {visit.errors}")


if __name__ == "__main__":
    main()
