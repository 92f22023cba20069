"""Sweep throughput on Dask with 1 and 2 worker processes, and Dask's per-case overhead against a plain loop.

One sweep of N cases (the section-4 scenario, ``--stop`` seconds each, the follower's lateral offset swept
so that no two cases are alike) is run three ways, interleaved in each repeat so that a change of machine
load hits all three alike:

* a plain loop calling ``orchestrator.sweep.run_case`` in this process (no Dask, no files);
* ``run_sweep`` on a LocalCluster of 1 worker process;
* ``run_sweep`` on a LocalCluster of 2 worker processes.

The clusters are started once, before timing (their start-up is reported apart), and warmed with one case
per worker so that imports and the first FMU load are not counted. Reported: medians over the repeats of the
wall time of the N cases, the throughput, the 2-worker speed-up over 1 worker, and Dask's overhead per case
(1-worker sweep minus plain loop, over N).

    python benchmarks/bench_sweep.py [--cases 8] [--stop 2.0] [--repeats 3]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
from pathlib import Path
from time import perf_counter

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from orchestrator.sweep import case_spec, load_sweep, local_cluster, run_case, run_sweep  # noqa: E402

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "leader_follower.toml"


def sweep_file(directory: Path, cases: int, stop: float) -> Path:
    values = ", ".join(f"{-1.0 - 0.05 * i:.2f}" for i in range(cases))
    path = directory / "bench.toml"
    path.write_text(f"""
[sweep]
scenario = "{SCENARIO}"
[sweep.overrides]
"simulation.stop" = {stop}
[[axes]]
name = "D_lat"
key = "vehicles.follower.parameters.control.D_lat"
values = [{values}]
[[metrics]]
name = "lat_err_max"
kind = "max_abs"
variable = "follower.controller.lateral_error"
[[metrics]]
name = "energy"
kind = "integral"
variable = "follower.engine.power"
""")
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", type=int, default=8)
    ap.add_argument("--stop", type=float, default=2.0, help="simulated seconds per case")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)

    from dask.distributed import Client

    load_start = os.getloadavg()[0]

    with tempfile.TemporaryDirectory() as tmp:
        sweep = load_sweep(sweep_file(Path(tmp), args.cases, args.stop))
        cases = sweep.cases()
        warm_dir = Path(tmp) / "warm"
        warm_dir.mkdir()
        warm = load_sweep(sweep_file(warm_dir, 1, 0.1))
        warm_spec = case_spec(warm, warm.cases()[0])

        clusters, starts = {}, {}
        for n in (1, 2):
            t0 = perf_counter()
            cluster = local_cluster(n)
            client = Client(cluster)
            client.wait_for_workers(n)
            starts[n] = perf_counter() - t0
            client.run(run_case, warm_spec)  # on every worker: imports and the first FMU load
            clusters[n] = (cluster, client)
        run_case(warm_spec)

        walls = {"loop": [], 1: [], 2: []}
        case_walls = []
        for r in range(args.repeats):
            t0 = perf_counter()
            for c in cases:
                res = run_case(case_spec(sweep, c))
                assert res["row"]["status"] == "ok", res["row"]["error"]
                case_walls.append(res["row"]["wall_time"])
            walls["loop"].append(perf_counter() - t0)
            for n in (1, 2):
                t0 = perf_counter()
                table = run_sweep(sweep, client=clusters[n][1])
                walls[n].append(perf_counter() - t0)
                assert (table["status"] == "ok").all(), table["error"].tolist()
            print(
                f"repeat {r + 1}/{args.repeats}: loop {walls['loop'][-1]:.2f} s, 1 worker {walls[1][-1]:.2f} s, "
                f"2 workers {walls[2][-1]:.2f} s",
                file=sys.stderr,
            )
        for cluster, client in clusters.values():
            client.close()
            cluster.close()

    load_end = os.getloadavg()[0]
    n = args.cases
    med = {k: statistics.median(v) for k, v in walls.items()}
    from orchestrator.scenario import load_scenario

    sc = load_scenario(SCENARIO)
    print(
        f"sweep of {n} cases x {args.stop:g} s simulated (section-4 scenario, {sc.algorithm} at "
        f"{sc.step * 1e3:g} ms), medians of {args.repeats} repeats; one case alone: "
        f"{statistics.median(case_walls):.2f} s wall"
    )
    print(f"  {'':12s} {'wall [s]':>9s} {'cases/min':>10s} {'s/case':>8s}")
    for key, label in (("loop", "plain loop"), (1, "1 worker"), (2, "2 workers")):
        print(f"  {label:12s} {med[key]:9.2f} {60 * n / med[key]:10.1f} {med[key] / n:8.3f}")
    print(f"  2 workers / 1 worker throughput: {med[1] / med[2]:.2f}x")
    print(
        f"  Dask overhead per case (1 worker - plain loop): {(med[1] - med['loop']) / n * 1e3:+.0f} ms "
        f"({(med[1] / med['loop'] - 1) * 100:+.1f} %)"
    )
    print(f"  cluster start-up (not in the above): 1 worker {starts[1]:.1f} s, 2 workers {starts[2]:.1f} s")
    # other processes on the machine take cores from the workers: the speed-up is only meaningful on an
    # otherwise idle machine (1-minute load average about 2 during a 2-worker sweep)
    print(f"  machine: {os.cpu_count()} cores; 1-minute load average {load_start:.1f} before, {load_end:.1f} after")
    return 0


if __name__ == "__main__":
    sys.exit(main())
