"""Our FMUs and systems in other FMI tools: the exported SSP in libcosim and ecos, each FMU in FMPy.

The scenario is the paper's section 4 shortened to 10 s: both gear shifts of the leader's schedule (3 s
and 8 s) and, by an override of its way-point switch time, a right turn towards (1000, 20) from 5 s on
instead of 20 s, so steering, yaw and the follower's formation control are all exercised. It is exported
once to SSP (``orchestrator.ssp.export_scenario``) and run

* by our orchestrator (Jacobi, 1 ms) from the scenario file,
* by libcosim (libcosimpy) from the .ssp archive, base step from its OSP annotation,
* by ecos (ecospy) from the same archive, step 1 ms, parameter set ``initialValues``.

libcosim and ecos run in subprocesses: a pythonfmu FMU that fails to instantiate segfaults them, and a
crash there fails one test instead of ending pytest. Both tools start together with our own run (two
cores), so the three runs take about as long as the slowest.

Why the results are close but not identical (input timing conventions). Our Jacobi master exchanges at
each communication point in the order of the direct feedthrough (an output that depends on an input at
the same instant is read after that input got its value: the engine speed follows the transmission input
speed while the clutch is locked). libcosim reads all outputs after the step and sets the inputs from
them; ecos transfers and then reads the outputs once more, but in one pass, not in feedthrough order. So
in both a value that passes a feedthrough output reaches the next component up to a step (1 ms) later,
which shifts the phase of the fast modes (the locked drivetrain after a shift, the 100 Hz hose mode after
the steering step). ecos also counts time by adding the step (after 1500 steps of 1 ms its clock reads
1.4999999999999456 s). The measured differences and the tolerances are stated at SMOOTH and FAST below;
each tolerance is far below what a wrong parameter set, a lost schedule or a missed shift would change
(metres, radians, whole gears).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytestmark = [pytest.mark.slow, pytest.mark.cross_tool]

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "leader_follower.toml"
STOP, STEP, EVERY = 10.0, 1e-3, 20  # s, s, base steps between samples
# The comparison is with Jacobi at 1 ms, the master libcosim and ecos run (the scenario's own default differs).
OVERRIDES = {
    "simulation.stop": STOP,
    "simulation.step": STEP,
    "simulation.algorithm": "jacobi",
    "vehicles.leader.driver.waypoint_switch_times": [5.0],
}
SIGNALS = [
    f"{v}.{s}"
    for v in ("leader", "follower")
    for s in (
        "body.x",
        "body.y",
        "body.heading",
        "body.speed",
        "body.drawbar_angle",
        "engine.speed",
        "steering.pressure",
    )
]
GEARS = ["leader.clutch_transmission.gear", "follower.clutch_transmission.gear"]


def _tool_available(module: str) -> str | None:
    """None if ``module`` imports in a fresh interpreter, else the reason (for the skip message)."""
    r = subprocess.run([sys.executable, "-c", f"import {module}"], capture_output=True, text=True, timeout=120)
    if r.returncode == 0:
        return None
    return (r.stderr.strip().splitlines() or [f"exit {r.returncode}"])[-1]


# ------------------------------------------------------------------------------------------------------
# the tool runs (entry points of the subprocesses)


def run_libcosim(ssp: str, probes: list[list[str]], n_steps: int, every: int, step: float) -> dict:
    """libcosim runs the SSP (base step from its OSP annotation); ``probes`` are [instance, variable, type]."""
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    from orchestrator.ssp import ssp_name

    log_output_level(CosimLogLevel.ERROR)
    ex = CosimExecution.from_ssp_file(ssp)
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    refs = []
    for inst, var, kind in probes:
        idx = ex.slave_index_from_instance_name(ssp_name(inst))
        by_name = {v.name.decode(): v.reference for v in ex.slave_variables(idx)}
        refs.append((idx, by_name[var], obs.last_real_values if kind == "Real" else obs.last_integer_values))
    rows, times = [], []
    # libcosim initialises on the first step; sampling after each block of steps gives t = h every, 2 h every, ...
    for n in range(0, n_steps, every):
        if not ex.step(every):
            raise RuntimeError(f"libcosim step failed near t = {n * step}")
        times.append((n + every) * step)
        rows.append([float(read(idx, [ref])[0]) for idx, ref, read in refs])
    return {"time": times, "rows": rows}


def run_ecos(ssp: str, probes: list[list[str]], n_steps: int, every: int, step: float) -> dict:
    """ecos runs the SSP at ``step`` with the parameter set ``initialValues``."""
    from ecospy import EcosSimulation

    from orchestrator.ssp import ssp_name

    ids = [(f"{ssp_name(inst)}::{var}", kind) for inst, var, kind in probes]
    rows, times = [], []
    with EcosSimulation(ssp_path=ssp, step_size=step) as sim:
        sim.init(parameter_set="initialValues")
        for n in range(0, n_steps, every):
            sim.step(every)
            times.append((n + every) * step)
            rows.append([float(sim.get_real(i) if kind == "Real" else sim.get_integer(i)) for i, kind in ids])
        sim.terminate()
    return {"time": times, "rows": rows}


def start_tool(
    tool: str, ssp: Path, out: Path, probes: list[tuple[str, str, str]], stop: float, step: float, every: int
) -> subprocess.Popen:
    """Start ``tool`` ("libcosim" or "ecos") on ``ssp`` in a subprocess writing ``out`` (JSON)."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    job = {"probes": [list(p) for p in probes], "steps": round(stop / step), "every": every, "step": step}
    return subprocess.Popen(
        [sys.executable, __file__, tool, str(ssp), str(out), json.dumps(job)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
    )


def finish_tool(tool: str, proc: subprocess.Popen, out: Path, timeout: float = 600):
    """(time, rows) of a finished tool run, or a "fail: ..." string with its output."""
    try:
        log, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        log, _ = proc.communicate()
        log = f"timed out after {timeout} s\n{log}"
    if proc.returncode != 0:
        return (
            f"fail: {tool} run exited with {proc.returncode} (a negative code is a signal: -11 is a segfault):"
            f"\n{log[-3000:]}"
        )
    data = json.loads(out.read_text())
    return np.array(data["time"]), np.array(data["rows"], dtype=float)


def _probes(structure, names):
    """[instance, variable, FMI type] of "<vehicle>.<slot>.<variable>" names."""
    out = []
    for name in names:
        vehicle, slot, var = name.split(".", 2)
        inst = f"{vehicle}.{slot}"
        out.append((inst, var, structure.variable(inst, var).type))
    return out


def _main(argv: list[str]) -> int:
    tool, ssp, out, job = argv[0], argv[1], argv[2], json.loads(argv[3])
    runner = {"libcosim": run_libcosim, "ecos": run_ecos}[tool]
    result = runner(ssp, job["probes"], job["steps"], job["every"], job["step"])
    Path(out).write_text(json.dumps(result))
    return 0


# ------------------------------------------------------------------------------------------------------
# the tests

# absolute tolerances per signal kind, units of the signal. Smooth signals: max |difference|. The engine
# speed and the steering pressure carry the fast modes (the clutch-locked drivetrain at a shift, the 100 Hz
# hose mode after the steering step at 5 s), which a 1 ms input delay samples out of phase: their peak
# differences are bounded by "max", the whole run by "rms". Measured with libcosimpy 0.0.6 and ecospy
# 0.7.2 (the body integrated by ROS2 with a Jacobian kept for 0.1 s, which damps the hose mode less than
# RK4 did at 1 ms): x, y 1.8 mm; heading 7.4e-5 rad; speed 1.9e-3 m/s; drawbar 1.4e-4 rad; engine speed
# max 0.45, rms 0.04 rad/s; pressure max 1.6e6 Pa (of a 4.2 MPa transient), rms 8.2e4 Pa; gears identical.
SMOOTH = {"body.x": 0.01, "body.y": 0.01, "body.heading": 5e-4, "body.speed": 0.01, "body.drawbar_angle": 5e-4}
FAST = {"engine.speed": (2.0, 0.2), "steering.pressure": (2.2e6, 1.5e5)}  # (max, rms)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Ours, libcosim's and ecos's run of the shortened scenario: name -> (time, {signal: values}) or a
    skip/failure reason string."""
    from orchestrator.api import run_scenario
    from orchestrator.ssp import export_scenario

    tmp = tmp_path_factory.mktemp("cross_tool")
    ssp = tmp / "leader_follower_10s.ssp"
    export_scenario(SCENARIO, ssp, overrides=OVERRIDES)
    variables = SIGNALS + GEARS
    from orchestrator.api import prepare_system

    _, structure = prepare_system(SCENARIO, overrides=OVERRIDES)
    probes = _probes(structure, variables)
    procs, out = {}, {}
    for tool, module in (("libcosim", "libcosimpy"), ("ecos", "ecospy")):
        missing = _tool_available(module)
        if missing:
            out[tool] = f"skip: {module} cannot be imported here ({missing})"
            continue
        procs[tool] = start_tool(tool, ssp, tmp / f"{tool}.json", probes, STOP, STEP, EVERY)
    # our run meanwhile (the machine has two cores)
    _, memory = run_scenario(SCENARIO, overrides=OVERRIDES, variables=variables)
    out["ours"] = (memory.time, {v: memory[v] for v in variables})
    for tool, proc in procs.items():
        got = finish_tool(tool, proc, tmp / f"{tool}.json")
        out[tool] = got if isinstance(got, str) else (got[0], {v: got[1][:, j] for j, v in enumerate(variables)})
    return out


def _result(runs, tool):
    got = runs[tool]
    if isinstance(got, str):
        kind, _, reason = got.partition(": ")
        (pytest.skip if kind == "skip" else pytest.fail)(reason)
    return got


def test_our_run_has_the_shifts_and_the_turn(runs):
    """The shortened scenario exercises what the comparison is about (else agreement would prove little)."""
    t, v = _result(runs, "ours")
    gear = v["leader.clutch_transmission.gear"]
    assert gear[0] == 9 and gear[-1] == 11
    assert t[np.argmax(gear >= 10)] == pytest.approx(3.0, abs=0.1)
    assert t[np.argmax(gear >= 11)] == pytest.approx(8.0, abs=0.1)
    heading = v["leader.body.heading"]
    assert abs(heading[t < 5.0]).max() < 1e-6  # straight towards (1000, 210) before the switch
    assert heading[-1] < -0.1  # turning right towards (1000, 20) after it
    assert abs(v["leader.steering.pressure"]).max() > 1e6


@pytest.mark.parametrize("tool", ["libcosim", "ecos"])
def test_exported_ssp_runs_in_other_tool_like_ours(runs, tool):
    t_tool, tool_v = _result(runs, tool)
    t_ours, ours = _result(runs, "ours")
    assert len(t_tool) == round(STOP / STEP) // EVERY and t_tool[-1] == pytest.approx(STOP)
    report = []
    for name in SIGNALS + GEARS:
        mine = np.interp(t_tool, t_ours, ours[name])
        diff = tool_v[name] - mine
        kind = name.split(".", 1)[1]
        if name in GEARS:
            ok = np.array_equal(tool_v[name], mine)
            report.append(f"{name}: {'identical' if ok else 'differs'}")
            continue
        peak, rms = float(abs(diff).max()), float(np.sqrt(np.mean(diff**2)))
        if kind in SMOOTH:
            ok = peak <= SMOOTH[kind]
            report.append(f"{name}: max {peak:.2e} (tolerance {SMOOTH[kind]:g})")
        else:
            ok = peak <= FAST[kind][0] and rms <= FAST[kind][1]
            report.append(f"{name}: max {peak:.2e}, rms {rms:.2e} (tolerance {FAST[kind][0]:g}, {FAST[kind][1]:g})")
        if not ok:
            report[-1] = "FAILED " + report[-1]
    assert not any(r.startswith("FAILED") or r.endswith("differs") for r in report), "\n".join(report)


# ------------------------------------------------------------------------------------------------------
# each FMU alone in FMPy's simulate_fmu


@pytest.fixture(scope="module")
def leader_at_start():
    """The leader's components (parameters: its trim) and every input's value at t = 0 in the coupled system."""
    from orchestrator.api import prepare_system
    from orchestrator.observers import MemoryRecorder
    from orchestrator.simulation import Simulation

    _, structure = prepare_system(SCENARIO)
    memory = MemoryRecorder()
    with Simulation(structure, STEP, "jacobi", [memory]) as sim:
        sim.run(STEP)
    inputs = {}
    for (comp, var), cn in structure.connections.items():
        gain, offset = structure.conversions[(comp, var)]
        value = memory[".".join(cn.source)][0]
        kind = structure.variable(comp, var).type
        inputs.setdefault(comp, {})[var] = (
            bool(value) if kind == "Boolean" else int(value) if kind == "Integer" else gain * float(value) + offset
        )
    return structure, inputs


@pytest.mark.parametrize("slot", ["engine", "clutch_transmission", "steering", "body", "controller"])
def test_each_fmu_alone_in_fmpy_matches_our_master(leader_at_start, slot):
    """FMPy's simulate_fmu runs each FMU with its trim parameters and the coupled system's inputs at t = 0,
    held; our master runs the same one-component system. Same FMU, same steps: the same numbers."""
    from fmpy import simulate_fmu

    from orchestrator.observers import MemoryRecorder
    from orchestrator.simulation import Simulation
    from orchestrator.structure import Component, build_structure

    structure, inputs = leader_at_start
    comp = structure.component(f"leader.{slot}")
    info = structure.fmus[comp.name]
    starts = {**comp.parameters, **inputs.get(comp.name, {})}
    outputs = [o.name for o in info.outputs]
    result = simulate_fmu(
        str(comp.fmu),
        start_time=0.0,
        stop_time=1.0,
        step_size=STEP,
        output_interval=STEP,
        start_values=starts,
        output=outputs,
    )
    alone = build_structure(
        [Component("alone", comp.fmu, parameters=comp.parameters, start_values=inputs.get(comp.name, {}))]
    )
    memory = MemoryRecorder([f"alone.{o}" for o in outputs])
    with Simulation(alone, STEP, "jacobi", [memory]) as sim:
        sim.run(1.0)
    assert len(result) == len(memory) == 1001
    np.testing.assert_allclose(result["time"], memory.time, rtol=0, atol=1e-12)
    for o in outputs:
        np.testing.assert_allclose(
            np.asarray(result[o], dtype=float),
            memory[f"alone.{o}"].astype(float),
            rtol=1e-12,
            atol=1e-9,
            err_msg=f"{info.path.name}: {o}",
        )
        assert np.all(np.isfinite(np.asarray(result[o], dtype=float)))
    if slot == "body":
        # trimmed straight-line steady state with its own steady sprocket torques: x advances at vx
        vx = comp.parameters["initial.vx"]
        assert result["x"][-1] - result["x"][0] == pytest.approx(vx * 1.0, abs=1e-3)
        assert abs(result["heading"]).max() < 1e-9
    if slot == "controller":
        # the schedule's first entry (0 s: throttle 0.9, gear 9), heading straight at (1000, 210)
        assert result["throttle"][-1] == pytest.approx(0.9) and result["gear_command"][-1] == 9
        assert abs(result["steering_angle"]).max() < 1e-6
    if slot == "engine":
        # clutch locked: the engine shaft turns with the transmission input
        np.testing.assert_allclose(result["speed"], inputs[comp.name]["transmission_input_speed"], rtol=1e-12)


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    sys.exit(_main(sys.argv[1:]))
