"""The master's own cost on C FMUs we did not write, side by side in one run: traverse, a bare ctypes loop of
the same FMI calls, ecos and libcosim.

The system (the Modelica Association's Reference FMUs, FMI 2.0, ``../shared/reference-fmus``):
VanDerPol.x0 -> Feedthrough f1 -> Feedthrough f2, plus a Dahlquist on its own; Jacobi at 1 ms for
``--stop`` s (default 100: 100 000 macro steps), every Real output recorded every 20 ms (all sides record
the same seven values: a Feedthrough's Integer, Boolean and String outputs would be six more calls per row
for traverse alone).

* **traverse**: ``Simulation`` with the Jacobi master and a ``MemoryRecorder`` every 20 steps (status,
  range and NaN checks, integer time, profiling: everything a run does but writing a CSV).
* **bare**: the calls a Jacobi master must make, through the library's ctypes function pointers (fmpy's
  argument types, not its checking wrappers) on preallocated arrays, no checks, float time: per step one
  fmi2GetReal of VanDerPol.x0 and of f1's output, the two fmi2SetReal of the connected inputs, four
  fmi2DoStep; every 20 steps one fmi2GetReal per FMU of every Real output, appended to a list. What is
  left of Python's floor for this loop.
* **calls**: the bare loop's ten FMI calls per step and nothing else, no recording at all (the issue's
  own yardstick); traverse's paired ratio to it is printed last.
* **straight**: the bare calls plus everything traverse checks and keeps per step, written out as a
  generated step function of this system would be (``time_straight``): where the master's own cost can go.
* **ecos** (ecospy) and **libcosim** (libcosimpy): the same system built with their APIs, stepped to the
  stop time (ecos: its own fixed-step algorithm; libcosim: its fixed-step algorithm), in a process of
  their own each (either may segfault on a bad FMU).

Each is run ``--repeats`` times (alternated); printed: medians in microseconds per macro step, the ratio
to the bare loop's median, and the median of each round's ratio to the bare loop run beside it (this VM
changes speed in spells; the paired ratio is the steadier number):

    python benchmarks/bench_master.py [--stop 100] [--repeats 3]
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
from time import perf_counter

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

H = 1e-3
EVERY = 20
ROOT = Path(__file__).resolve().parents[1]
CORPUS = Path(os.environ.get("TRAVERSE_REFERENCE_FMUS", ROOT.parent / "shared" / "reference-fmus"))
MODELS = {"vdp": "VanDerPol", "f1": "Feedthrough", "f2": "Feedthrough", "dq": "Dahlquist"}
LINKS = [
    ("vdp", "x0", "f1", "Float64_continuous_input"),
    ("f1", "Float64_continuous_output", "f2", "Float64_continuous_input"),
]


def fmu(name: str) -> Path:
    return CORPUS / "fmi2" / f"{MODELS[name]}.fmu"


def time_traverse(stop: float) -> float:
    from orchestrator.observers import MemoryRecorder
    from orchestrator.simulation import Simulation
    from orchestrator.structure import Component, Connection, build_structure

    structure = build_structure(
        [Component(n, fmu(n)) for n in MODELS], [Connection(f"{a}.{x}", f"{b}.{y}") for a, x, b, y in LINKS]
    )
    reals = [f"{n}.{v.name}" for n in MODELS for v in structure.fmus[n].outputs if v.kind == "Real"]
    rec = MemoryRecorder(reals, interval=EVERY)
    with Simulation(structure, H, "jacobi", [rec]) as sim:
        result = sim.run(stop)
    assert len(rec) == round(stop / H) // EVERY + 1
    return result.wall_time / result.steps


def _raw_system():
    """The four FMUs instantiated and initialized through fmpy's FMU2Slave, with the raw calls of a Jacobi
    step: (slaves, links, records, steps); links (get, its component, vrs, values, set, its component, vrs,
    values), records (get, component, vrs, values, count) of every Real output, steps (doStep, component)."""
    import ctypes

    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    slaves, mds = {}, {}
    for n in MODELS:
        md = read_model_description(fmu(n))
        d = extract(fmu(n))
        s = FMU2Slave(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier, instanceName=n)
        s.instantiate()
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.exitInitializationMode()
        slaves[n], mds[n] = s, md
    vr = {n: {v.name: v.valueReference for v in mds[n].modelVariables} for n in MODELS}
    one = ctypes.c_uint * 1
    links = []
    for a, x, b, y in LINKS:
        src_vr, src_val = one(vr[a][x]), (ctypes.c_double * 1)()
        dst_vr, dst_val = one(vr[b][y]), (ctypes.c_double * 1)()
        links.append(
            (
                slaves[a].dll.fmi2GetReal,
                slaves[a].component,
                src_vr,
                src_val,
                slaves[b].dll.fmi2SetReal,
                slaves[b].component,
                dst_vr,
                dst_val,
            )
        )
    records = []
    for n in MODELS:
        outs = [v.valueReference for v in mds[n].modelVariables if v.causality == "output" and v.type == "Real"]
        records.append(
            (
                slaves[n].dll.fmi2GetReal,
                slaves[n].component,
                (ctypes.c_uint * len(outs))(*outs),
                (ctypes.c_double * len(outs))(),
                len(outs),
            )
        )
    steps = [(slaves[n].dll.fmi2DoStep, slaves[n].component) for n in MODELS]
    return slaves, links, records, steps


def _row(t: float, records) -> list[float]:
    return [t, *(v for get, c, vrs, vals, m in records for v in (get(c, vrs, m, vals), list(vals))[1])]


def _free(slaves) -> None:
    for s in slaves.values():
        s.terminate()
        s.freeInstance()


def _bare_steps(links, steps, first: int, last: int) -> None:
    """The bare calls of steps ``first`` to ``last`` - 1: the links' gets and sets, then every doStep."""
    for k in range(first, last):
        for get, c, svr, sval, put, d, dvr, dval in links:
            get(c, svr, 1, sval)
            dval[0] = sval[0]
            put(d, dvr, 1, dval)
        t = k * H
        for do_step, c in steps:
            do_step(c, t, H, 1)


def time_bare(stop: float) -> float:
    slaves, links, records, steps = _raw_system()
    rows = []
    n_steps = round(stop / H)
    t0 = perf_counter()
    for k in range(0, n_steps, EVERY):  # a row, then the steps to the next one
        rows.append(_row(k * H, records))
        _bare_steps(links, steps, k, min(k + EVERY, n_steps))
    rows.append(_row(n_steps * H, records))
    wall = perf_counter() - t0
    _free(slaves)
    return wall / n_steps


def time_calls(stop: float) -> float:
    """The bare loop's ten FMI calls per step and nothing else: no recording (the issue's yardstick)."""
    slaves, links, _, steps = _raw_system()
    n_steps = round(stop / H)
    t0 = perf_counter()
    _bare_steps(links, steps, 0, n_steps)
    wall = perf_counter() - t0
    _free(slaves)
    return wall / n_steps


def time_straight(stop: float) -> float:
    """The step a generated step function of traverse would run, written out for this system: the bare
    calls plus what traverse checks and keeps (every status, a set value's non-finiteness, integer time,
    call counters, one attention flag per point, the recorder's call with its interval test). Not in the
    project: where the master's own cost can go."""
    slaves, links, records, steps = _raw_system()
    (g1, c1, v1, s1, p1, d1, w1, t1), (g2, c2, v2, s2, p2, d2, w2, t2) = links  # the system's two links
    (st1, k1), (st2, k2), (st3, k3), (st4, k4) = steps
    calls = [0, 0, 0, 0]
    attention = [False]  # what an instance would raise on a logged error or a termination
    rows: list[list[float]] = []

    def on_step(n: int, t: float) -> None:
        if n % EVERY == 0:
            rows.append(_row(t, records))

    def fail() -> None:
        raise RuntimeError("a call failed")

    h_ns = round(H * 1e9)

    def step(n: int) -> None:  # the two links written out, not looped: the straight line is what is measured
        t = n * h_ns / 1e9
        if g1(c1, v1, 1, s1):
            fail()
        v = s1[0]
        if v - v != 0.0:
            fail()
        t1[0] = v
        if p1(d1, w1, 1, t1):
            fail()
        if g2(c2, v2, 1, s2):
            fail()
        v = s2[0]
        if v - v != 0.0:
            fail()
        t2[0] = v
        if p2(d2, w2, 1, t2):
            fail()
        if st1(k1, t, H, 1) or st2(k2, t, H, 1) or st3(k3, t, H, 1) or st4(k4, t, H, 1):
            fail()
        calls[0] += 1
        calls[1] += 1
        calls[2] += 1
        calls[3] += 1

    n_steps = round(stop / H)
    observers = [on_step]
    t0 = perf_counter()
    on_step(0, 0.0)
    for n in range(n_steps):
        step(n)
        if attention[0]:
            fail()
        t = (n + 1) * h_ns / 1e9
        for ob in observers:
            ob(n + 1, t)
    wall = perf_counter() - t0
    _free(slaves)
    return wall / n_steps


def time_ecos(stop: float) -> float:
    from ecospy import EcosSimulation, EcosSimulationStructure

    structure = EcosSimulationStructure()
    for n in MODELS:
        structure.add_model(n, str(fmu(n)))
    for a, x, b, y in LINKS:
        structure.make_real_connection(f"{a}::{x}", f"{b}::{y}")
    n_steps = round(stop / H)
    with EcosSimulation(structure=structure, step_size=H) as sim:
        sim.init()
        t0 = perf_counter()
        sim.step(n_steps)
        wall = perf_counter() - t0
        sim.terminate()
    return wall / n_steps


def time_libcosim(stop: float) -> float:
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.ERROR)
    ex = CosimExecution.from_step_size(step_size=round(H * 1e9))
    index = {}
    for n in MODELS:
        index[n] = ex.add_local_slave(CosimLocalSlave(fmu_path=str(fmu(n)), instance_name=n))
    refs = {n: {v.name.decode(): v.reference for v in ex.slave_variables(i)} for n, i in index.items()}
    for a, x, b, y in LINKS:
        ex.connect_real_variables(index[a], refs[a][x], index[b], refs[b][y])
    n_steps = round(stop / H)
    t0 = perf_counter()
    if not ex.step(n_steps):
        raise RuntimeError("libcosim failed")
    return (perf_counter() - t0) / n_steps


TOOLS = {
    "traverse": time_traverse,
    "bare": time_bare,
    "calls": time_calls,
    "straight": time_straight,
    "ecos": time_ecos,
    "libcosim": time_libcosim,
}


def one(tool: str, stop: float, out: Path) -> float | None:
    """``tool`` timed in a process of its own; None if it is not installed or failed (its reason printed)."""
    done = subprocess.run(
        [sys.executable, __file__, "--one", tool, "--stop", str(stop), "--json", str(out)],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    if done.returncode or not out.exists():
        print(f"  {tool}: not measured ({(done.stderr or done.stdout).strip().splitlines()[-1:] or 'no output'})")
        return None
    return json.loads(out.read_text())["seconds_per_step"]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--stop", type=float, default=100.0)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--one", choices=tuple(TOOLS), help=argparse.SUPPRESS)
    p.add_argument("--json", type=Path, help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.one:
        a.json.write_text(json.dumps({"seconds_per_step": TOOLS[a.one](a.stop)}))
        return
    if not fmu("vdp").is_file():
        raise SystemExit(f"the Reference FMUs are not in {CORPUS} (TRAVERSE_REFERENCE_FMUS)")
    times: dict[str, list[float]] = {t: [] for t in TOOLS}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(a.repeats):
            order = list(TOOLS) if r % 2 == 0 else list(reversed(TOOLS))
            for tool in order:
                s = one(tool, a.stop, Path(tmp) / f"{tool}{r}.json")
                if s is not None:
                    times[tool].append(s)
    bare = statistics.median(times["bare"])
    # this VM runs in spells of two speeds (up to 1.7x apart): a tool's ratio to the bare loop of the same
    # round, measured next to it, is steadier than the ratio of the medians
    paired = {
        t: statistics.median(x / b for x, b in zip(ts, times["bare"], strict=False)) if ts else None
        for t, ts in times.items()
    }
    system = "Reference FMUs VanDerPol -> Feedthrough -> Feedthrough + Dahlquist"
    print(f"{system}, Jacobi at {H * 1e3:g} ms, {a.stop:g} s; medians of {a.repeats}")
    print(f"{'':10s} {'us/step':>8s} {'/ bare':>7s} {'paired':>7s}")
    for tool, ts in times.items():
        if ts:
            m = statistics.median(ts)
            print(f"{tool:10s} {m * 1e6:8.2f} {m / bare:7.2f} {paired[tool]:7.2f}")
    if times["calls"] and times["traverse"]:
        against = statistics.median(x / c for x, c in zip(times["traverse"], times["calls"], strict=False))
        print(f"traverse against the calls alone (no recording at all), paired: {against:.2f}")


if __name__ == "__main__":
    main()
