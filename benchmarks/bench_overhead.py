"""Orchestration overhead per macro step: the Jacobi master against a bare loop of the same FMI calls.

The system is a chain of six example FMUs (ramp -> gain -> integrator -> gain -> lag -> gain). Per macro
step both loops make the same calls on the same instances: one batched fmi2GetReal of every FMU's outputs,
one fmi2SetReal of its connected inputs, one fmi2DoStep each. The bare loop is what a hand-written master
with preallocated ctypes arrays and no checks costs; the difference is what the orchestrator adds
(dependency-ordered plans, status and NaN checks, unit conversion, integer time, profiling). Reported:
medians over repeated runs, microseconds per macro step.

    python benchmarks/bench_overhead.py [--steps 2000] [--repeats 7]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
from pathlib import Path
from time import perf_counter

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from components.examples import build_examples  # noqa: E402
from orchestrator.algorithms import NS_PER_S, Jacobi  # noqa: E402
from orchestrator.fmi import Extractions, Instance  # noqa: E402
from orchestrator.simulation import Simulation  # noqa: E402
from orchestrator.structure import Component, Connection, build_structure  # noqa: E402

H = 1e-3
CHAIN = (
    ("ramp", "example_ramp", {}),
    ("g1", "example_gain", {"k": 2.0}),
    ("int", "example_integrator", {}),
    ("g2", "example_gain", {"k": 0.5}),
    ("lag", "example_lag", {"T": 0.1}),
    ("g3", "example_gain", {"k": 3.0}),
)


def chain_structure(fmus):
    comps = [Component(name, fmus[key], parameters=params) for name, key, params in CHAIN]
    conns = [Connection((a, "y"), (b, "u")) for (a, _, _), (b, _, _) in zip(CHAIN, CHAIN[1:])]
    return build_structure(comps, conns)


def instances(structure, extractions):
    out = {}
    for c in structure.components:
        info = structure.fmus[c.name]
        inst = Instance(info, c.name, extractions.directory(info))
        inst.instantiate()
        out[c.name] = inst
    return out


def time_master(structure, extractions, steps):
    insts = instances(structure, extractions)
    try:
        alg = Jacobi()
        h_ns = round(H * NS_PER_S)
        alg.setup(structure, insts, h_ns, 0, steps * h_ns)
        alg.initialize()
        do_step = alg.do_step
        t0 = perf_counter()
        for n in range(steps):
            do_step(n)
        return (perf_counter() - t0) / steps
    finally:
        for inst in insts.values():
            inst.free()


def time_simulation(structure, steps):
    with Simulation(structure, H) as sim:
        result = sim.run(steps * H)
    return result.wall_time / steps


def time_bare(structure, extractions, steps):
    """The same FMI calls in a plain loop: arrays prepared once, statuses ignored, float time."""
    insts = instances(structure, extractions)
    try:
        for inst in insts.values():
            inst.setup_experiment(0.0)
            inst.enter_initialization_mode()
            inst.exit_initialization_mode()
        gets, sets, step_calls = {}, [], []
        for c in structure.components:
            inst, info = insts[c.name], structure.fmus[c.name]
            gets[c.name] = inst.batch("get", "Real", [info.variables["y"].value_reference])
        for c in structure.components:
            inst, info = insts[c.name], structure.fmus[c.name]
            if (c.name, "u") in structure.connections:
                src = structure.connections[(c.name, "u")].source[0]
                b = inst.batch("set", "Real", [info.variables["u"].value_reference])
                sets.append((b.fn, b.component, b.vrs, b.values, gets[src].values))
            step_calls.append((inst.function("fmi2DoStep"), inst.component))
        get_calls = [(b.fn, b.component, b.vrs, b.values) for b in gets.values()]
        t0 = perf_counter()
        for n in range(steps):
            t = n * H
            for fn, comp, vrs, values in get_calls:
                fn(comp, vrs, 1, values)
            for fn, comp, vrs, values, src in sets:
                values[0] = src[0]
                fn(comp, vrs, 1, values)
            for fn, comp in step_calls:
                fn(comp, t, H, 1)
        return (perf_counter() - t0) / steps
    finally:
        for inst in insts.values():
            inst.free()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--repeats", type=int, default=7)
    a = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="traverse_bench_") as tmp:
        fmus = build_examples(tmp, sorted({key for _, key, _ in CHAIN}))
        structure = chain_structure(fmus)
        ex = Extractions()
        try:
            bare, master, sim = [], [], []
            for _ in range(a.repeats):  # interleaved, so drifts of the machine hit all three alike
                bare.append(time_bare(structure, ex, a.steps))
                master.append(time_master(structure, ex, a.steps))
                sim.append(time_simulation(structure, a.steps))
        finally:
            ex.close()
    b, m, s = (statistics.median(x) * 1e6 for x in (bare, master, sim))
    print(f"chain of {len(CHAIN)} example FMUs, {a.steps} macro steps of {H} s, median of {a.repeats} runs")
    print(f"{'loop':<44}{'us/step':>10}{'overhead us':>14}{'ratio':>8}")
    print(f"{'bare FMI calls (same gets, sets, doSteps)':<44}{b:>10.2f}{'':>14}{1.0:>8.2f}")
    print(f"{'Jacobi.do_step':<44}{m:>10.2f}{m - b:>14.2f}{m / b:>8.2f}")
    print(f"{'Simulation.run (no observers, with init)':<44}{s:>10.2f}{s - b:>14.2f}{s / b:>8.2f}")
    print(f"per FMU and step: bare {b / len(CHAIN):.2f} us, orchestrator adds {(m - b) / len(CHAIN):.2f} us")
    return 0


if __name__ == "__main__":
    sys.exit(main())
