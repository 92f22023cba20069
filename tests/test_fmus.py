"""The six FMUs (components/fmu) driven by FMPy as a demanding FMI 2.0 master would: validation, model
descriptions, numerically measured direct feedthrough against the declared dependencies, FMU against its
model class, FMU state round trips, side-by-side instances, error reporting, reproducible build, staleness,
and the generated interface table.

The FMUs are built once per session into a temporary directory (``build_all``). Value references are
always resolved by name from each FMU's modelDescription.xml. Physics numbers that are checked against an
independent computation are written out here (values of components/parameters.toml, checked against the
file first, so that a changed parameter file shows up as a failing hand calculation).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import textwrap
import zipfile
from ctypes import byref
from dataclasses import dataclass
from pathlib import Path
from xml.etree import ElementTree

import numpy as np
import pytest
from fmpy import calloc, extract, free, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)
from fmpy.logging import addLoggerProxy
from fmpy.validation import validate_fmu
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from components import models
from components.body import Body
from components.clutch_transmission import ClutchTransmission
from components.controllers import Follower, LeaderDriver
from components.engine import Engine
from components.fmu import build, interface_table
from components.fmu.build import ALL_FMUS, BUILD_INFO, FMUS, build_all, source_hash, stale_fmus
from components.parameters import load_parameters
from components.steering import Steering

PROJECT = Path(__file__).resolve().parents[1]
KEYS = [s.key for s in FMUS]
SPEC = {s.key: s for s in ALL_FMUS}
FMI_DISCARD, FMI_ERROR = 2, 3

# --- values of components/parameters.toml used by the hand calculations (checked in the first test) -------
RPM = 2.0 * math.pi / 60.0
P_MAX, OMEGA_0, OMEGA_GOV = 424.4e3, 1865.0 * RPM, 2300.0 * RPM
A_POLY, B_POLY, C_POLY = 0.6526, 1.6948, 1.3474
CHI, J_E, ZETA_E = 10.0, 15.0, 1.0
G9, G10, G_FD, DELTA_T = 2.16166, 1.92000, 27.35316, 0.25
D_M, D_P_MAX, V_H, BETA, G_P, G_ST, ALPHA_MAX, STEER_F = 105e-6, 120e-6, 6.6e-3, 2.79e9, 1.0, 160.0, 170.0, 0.5


def test_parameter_file_has_the_values_of_the_hand_calculations():
    p = load_parameters()
    e, t, s = p["engine"], p["transmission"], p["steering"]
    assert (e["P_max"], e["Omega_0_rpm"], e["Omega_gov_rpm"], e["a"], e["b"], e["c"]) == (
        P_MAX,
        1865.0,
        2300.0,
        A_POLY,
        B_POLY,
        C_POLY,
    )
    assert (e["chi"], e["J_e"], e["zeta_e"]) == (CHI, J_E, ZETA_E)
    assert (t["gear_ratios"][8], t["gear_ratios"][9], t["g_FD"], t["delta_t"]) == (G9, G10, G_FD, DELTA_T)
    assert (
        s["D_M"],
        s["D_P_max"],
        s["V_h"],
        s["beta"],
        s["g_P"],
        s["g_ST"],
        s["alpha_max_deg"],
        s["steer_torque_factor"],
    ) == (D_M, D_P_MAX, V_H, BETA, G_P, G_ST, ALPHA_MAX, STEER_F)
    assert (p["clutch"]["model"], t["shift_model"]) == ("stick_slip", "deviation")


def hand_engine_torque(w: float, throttle: float) -> float:
    """Eq. 36 ((a n + b n^2 - c n^3)/n, P_max/Omega_0) with eq. 37's taper in its max(0, .) form, >= 0."""
    n = w / OMEGA_0
    poly = (A_POLY * n + B_POLY * n**2 - C_POLY * n**3) / n
    return max(0.0, throttle * math.tanh(max(0.0, OMEGA_GOV - w) / CHI) * P_MAX / OMEGA_0 * poly)


# ------------------------------------------------------------------------------------------------------
# FMPy harness

_MESSAGES: dict[str, list[tuple[int, str, str]]] = {}  # instance name -> (status, category, message)


def _log(_env, instance, status, category, message):
    _MESSAGES.setdefault(instance.decode(), []).append((status, (category or b"").decode(), (message or b"").decode()))


# One callback structure for every instance (FMPy's variadic-formatting proxy is installed on it once);
# messages are told apart by instance name, and every instance gets a unique one.
_CALLBACKS = fmi2CallbackFunctions()
_LOG_FUNCTION = fmi2CallbackLoggerTYPE(_log)
_CALLBACKS.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
_CALLBACKS.freeMemory = fmi2CallbackFreeMemoryTYPE(free)


def _install_logger():
    # FMPy's proxy keeps ONE Python logger for the whole process: whoever instantiated last (the
    # orchestrator, in other test modules) receives every message. Re-install ours before each instance.
    _CALLBACKS.logger = _LOG_FUNCTION
    addLoggerProxy(byref(_CALLBACKS))


_COUNT = [0]


@dataclass
class Built:
    key: str
    path: Path
    unzipped: str
    md: object

    @property
    def variables(self):
        return {v.name: v for v in self.md.modelVariables}


_CAST = {"Real": float, "Integer": int, "Boolean": bool, "String": str}


class Slave:
    """One FMU2Slave instance with its variables addressed by name (value references from the XML)."""

    def __init__(
        self,
        fmu: Built,
        parameters: dict | None = None,
        *,
        start: float = 0.0,
        init: bool = True,
        logging_on: bool = True,
        tag: str = "",
    ):
        _COUNT[0] += 1
        self.name = f"{fmu.key}{tag}#{_COUNT[0]}"
        self.vars = fmu.variables
        self.out_names = [v.variable.name for v in fmu.md.outputs]
        self._out_vr = {
            t: [(self.vars[n].valueReference, n) for n in self.out_names if self.vars[n].type == t]
            for t in ("Real", "Integer", "Boolean")
        }
        self.fmu = FMU2Slave(
            guid=fmu.md.guid,
            unzipDirectory=fmu.unzipped,
            modelIdentifier=fmu.md.coSimulation.modelIdentifier,
            instanceName=self.name,
        )
        _install_logger()
        self.fmu.instantiate(callbacks=_CALLBACKS, loggingOn=logging_on)
        self.fmu.setupExperiment(startTime=start)
        self.fmu.enterInitializationMode()
        for name, value in (parameters or {}).items():
            self.set(name, value)
        self.initializing = True
        if init:
            self.exit_init()

    @property
    def messages(self):
        return _MESSAGES.get(self.name, [])

    def exit_init(self):
        self.fmu.exitInitializationMode()
        self.initializing = False

    def set(self, name, value):
        v = self.vars[name]
        vr = [v.valueReference]
        if v.type == "Real":
            self.fmu.setReal(vr, [float(value)])
        elif v.type == "Integer":
            self.fmu.setInteger(vr, [int(value)])
        elif v.type == "Boolean":
            self.fmu.setBoolean(vr, [bool(value)])
        else:
            self.fmu.setString(vr, [str(value)])

    def get(self, name):
        v = self.vars[name]
        vr = [v.valueReference]
        getter = {
            "Real": self.fmu.getReal,
            "Integer": self.fmu.getInteger,
            "Boolean": self.fmu.getBoolean,
            "String": self.fmu.getString,
        }[v.type]
        value = getter(vr)[0]
        return value.decode() if isinstance(value, bytes) else _CAST[v.type](value)

    def outputs(self) -> dict:
        out = {}
        for t, getter in (
            ("Real", self.fmu.getReal),
            ("Integer", self.fmu.getInteger),
            ("Boolean", self.fmu.getBoolean),
        ):
            pairs = self._out_vr[t]
            if pairs:
                for (_, n), value in zip(pairs, getter([vr for vr, _ in pairs])):
                    out[n] = _CAST[t](value)
        return {n: out[n] for n in self.out_names}

    def step(self, t, h):
        self.fmu.doStep(t, h)

    def free(self):
        self.fmu.terminate()
        self.fmu.freeInstance()


@pytest.fixture(scope="session")
def fmu_dir(project_fmu_dir):
    return project_fmu_dir


@pytest.fixture(scope="session")
def fmus(fmu_dir, tmp_path_factory) -> dict[str, Built]:
    root = tmp_path_factory.mktemp("unzipped")
    out = {}
    for spec in FMUS:
        path = spec.path(fmu_dir)
        out[spec.key] = Built(
            spec.key, path, extract(str(path), str(root / spec.key)), read_model_description(str(path))
        )
    return out


def rewrite_zip(src: Path, dst: Path, replace: dict[str, bytes]) -> None:
    """Copy of an FMU archive with some entries replaced (same order, same timestamps)."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zout:
        for info in zin.infolist():
            zout.writestr(info, replace.get(info.filename, zin.read(info.filename)))


# ------------------------------------------------------------------------------------------------------
# input schedules: (t, h, inputs) per communication step, generated here (time-varying, some random)


def _steps(key: str, n: int) -> list[tuple[float, float]]:
    base = 0.02 if SPEC[key].slot == "controller" else 1e-3
    t, out = 0.0, []
    for k in range(n):
        h = base * (1.0, 0.5, 2.0)[k % 3]
        if SPEC[key].slot == "controller" and k == 150:
            h = 0.25  # several sample instants inside one communication step
        out.append((t, h))
        t += h
    return out


def schedule(key: str, n: int = 300, variant: int = 0) -> list[tuple[float, float, dict]]:
    rng = np.random.default_rng(1234 + 17 * variant + KEYS.index(key))
    a = 1.0 + 0.3 * variant  # amplitude factor of the variant
    out = []
    for k, (t, h) in enumerate(_steps(key, n)):
        r = float(rng.uniform(-1.0, 1.0))
        s = math.sin(2 * math.pi * 2.0 * t + variant)
        if key == "engine":
            u = {
                "throttle": 0.55 + 0.3 * a * math.sin(2 * math.pi * 3.0 * t),
                "clutch_torque": 1200 + 300 * s,
                "pump_torque": 50 + 20 * r,
                "clutch_locked": (k // 60) % 2 == 1,
                "transmission_input_speed": 200 + 10 * a * math.sin(2 * math.pi * 2.0 * t),
            }
        elif key == "clutch_transmission":
            gear = 9 if k < 120 else 10
            wl, wr = 1.0 + 0.01 * s, 1.0 - 0.01 * s
            w_in = (G9 if gear == 9 else G10) * 0.5 * G_FD * (wl + wr)
            # locked, then a torque the clutch cannot hold (slips), a large slip (arms), then small slip (relocks)
            slip, torque = (
                (0.0, 1500.0) if k < 50 else (0.5, 5000.0) if k < 100 else (5.0, 1500.0) if k < 150 else (0.3, 1500.0)
            )
            u = {
                "engine_speed": w_in + slip * a,
                "engine_torque": torque + 50 * r,
                "pump_torque": 80 + 10 * s,
                "gear_command": gear + (variant if k >= 200 else 0),
                "clutch_command": 0.95 + 0.05 * s,
                "sprocket_speed_left": wl,
                "sprocket_speed_right": wr,
                "traction_force_left": 15000 + 1000 * r,
                "traction_force_right": 15000 - 1000 * s,
            }
        elif key == "steering":
            # small enough that the hose pressure stays within its declared +-100 MPa: open loop (no body
            # turning in answer), the stiff hose integrates any net flow (beta / V_h = 4.2e11 Pa/m^3)
            u = {
                "steering_angle": 3 * a * math.sin(2 * math.pi * 1.0 * t),
                "engine_speed": 200 + 5 * s,
                "transmission_torque": 3000 + 500 * r,
                "sprocket_speed_left": 1.0 + 0.01 * s,
                "sprocket_speed_right": 1.0 - 0.01 * s,
            }
        elif key == "body":
            u = {"sprocket_torque_left": 25000 * a + 3000 * s, "sprocket_torque_right": 25000 * a + 3000 * r}
        elif key == "leader_driver":
            u = {
                "x": 120 + 3 * t,
                "y": 210 + 2 * a * math.sin(t),
                "heading": 0.05 * math.sin(t) + 0.01 * r,
                "speed": 3 + 0.1 * r,
            }
        else:
            u = {
                "x": 70 + 3 * t,
                "y": 209 + a * math.sin(0.5 * t),
                "heading": 0.02 * math.sin(t),
                "speed": 3 + 0.2 * math.sin(t),
                "leader_x": 120 + 3.1 * t,
                "leader_y": 210 + 0.5 * math.sin(0.3 * t),
                "leader_heading": 0.01 * math.cos(t) + 0.001 * r,
                "leader_speed": 3.1,
                "leader_throttle": 0.9 - 0.05 * variant,
                "leader_gear": 9 if t < 4 else 10,
            }
        out.append((t, h, u))
    return out


# non-default parameters (so that parameter passing is exercised), per variant
PARAMETERS = {
    "engine": [
        {"engine.J_e": 12.0, "integrator.max_step": 4e-4, "initial.speed": 190.0},
        {"engine.J_e": 18.0, "initial.speed": 210.0},
    ],
    "clutch_transmission": [{"clutch.tau_f_max_s": 2100.0}, {"clutch.lock_slip": 0.8, "initial.shift_deviation": 50.0}],
    "steering": [{"initial.pressure": 5e5}, {"initial.pressure": -2e5, "steering.V_h": 7e-3}],
    "body": [
        {"initial.vx": 1.0, "initial.sprocket_speed_left": 1.3, "initial.sprocket_speed_right": 1.3},
        {
            "initial.vx": 2.0,
            "initial.x": 5.0,
            "initial.sprocket_speed_left": 2.6,
            "initial.sprocket_speed_right": 2.6,
            "integrator.max_step": 5e-4,
        },
    ],
    "leader_driver": [{"control.Kp_theta": 2.5}, {"control.Ki_theta": 0.1}],
    "follower": [{"control.k_x": 0.12}, {"control.Kp_v": 4.0}],
}


def run_fmu(slave: Slave, sched) -> list[dict]:
    rec = []
    for t, h, u in sched:
        for n, v in u.items():
            slave.set(n, v)
        rec.append(slave.outputs())
        slave.step(t, h)
    rec.append(slave.outputs())
    return rec


def run_model(key: str, parameters: dict, sched) -> list[dict]:
    m = SPEC[key].model_class()
    for n, v in parameters.items():
        m.set_parameter(n, v)
    m.initialize(0.0)
    names = [v.name for v in m.OUTPUTS]
    rec = []
    for t, h, u in sched:
        for n, v in u.items():
            m.set_input(n, v)
        out = m.outputs()
        rec.append({n: out[n] for n in names})
        m.do_step(t, h)
    out = m.outputs()
    rec.append({n: out[n] for n in names})
    return rec


# ------------------------------------------------------------------------------------------------------
# 1. validation


@pytest.mark.parametrize("key", KEYS)
def test_fmpy_validation_finds_no_problem(fmus, key):
    assert validate_fmu(str(fmus[key].path)) == []


@pytest.mark.slow
def test_fmpy_validate_cli_exit_code(fmus, tmp_path):
    ok = subprocess.run(
        [sys.executable, "-m", "fmpy", "validate", str(fmus["clutch_transmission"].path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert ok.returncode == 0, ok.stdout + ok.stderr
    # The check can fail: the same FMU with pythonfmu's bare ModelStructure (no InitialUnknowns).
    src = fmus["clutch_transmission"].path
    xml = zipfile.ZipFile(src).read("modelDescription.xml").decode()
    start, end = xml.index("<InitialUnknowns>"), xml.index("</InitialUnknowns>") + len("</InitialUnknowns>")
    broken = tmp_path / "broken.fmu"
    rewrite_zip(src, broken, {"modelDescription.xml": (xml[:start] + xml[end:]).encode()})
    bad = subprocess.run(
        [sys.executable, "-m", "fmpy", "validate", str(broken)], capture_output=True, text=True, timeout=60
    )
    assert bad.returncode == 1 and "InitialUnknowns" in bad.stdout + bad.stderr


_INSTANTIATE_AGAIN = textwrap.dedent("""
    import gc, sys
    from fmpy import read_model_description, extract
    from fmpy.fmi2 import FMU2Slave
    for path in sys.argv[1:]:
        md = read_model_description(path)
        unzipped = extract(path)
        keep = []
        for i in range(4):
            f = FMU2Slave(guid=md.guid, unzipDirectory=unzipped, modelIdentifier=md.coSimulation.modelIdentifier,
                          instanceName=f"i{i}")
            f.instantiate()
            f.setupExperiment(startTime=0.0)
            f.enterInitializationMode()
            f.exitInitializationMode()
            f.doStep(0.0, 1e-3)
            if i % 2:
                f.terminate()
                f.freeInstance()
            else:
                keep.append(f)
            gc.collect()
        print("ok", md.modelName, flush=True)
""")


@pytest.mark.slow
def test_instantiating_an_fmu_again_does_not_kill_the_host(fmus, tmp_path):
    """pythonfmu 0.7.0 releases a reference to the model script's namespace it does not own at every
    fmi2Instantiate; without the build's compensation the second instance segfaults the host. In a
    subprocess, so that a regression fails this test instead of killing the test session."""
    script = tmp_path / "again.py"
    script.write_text(_INSTANTIATE_AGAIN)
    r = subprocess.run(
        [sys.executable, "-I", str(script)] + [str(fmus[k].path) for k in KEYS],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, f"the host died (return code {r.returncode}) after: {r.stdout!r} {r.stderr[-500:]}"
    assert r.stdout.count("ok ") == len(KEYS)


# ------------------------------------------------------------------------------------------------------
# 2. model descriptions

# Unit definitions every FMU must agree with (SI base-unit exponents, factor), written out independently.
KNOWN_UNITS = {
    "rad/s": ({"rad": 1, "s": -1}, 1.0),
    "rpm": ({"rad": 1, "s": -1}, 2 * math.pi / 60),
    "deg": ({"rad": 1}, math.pi / 180),
    "N.m": ({"kg": 1, "m": 2, "s": -2}, 1.0),
    "W": ({"kg": 1, "m": 2, "s": -3}, 1.0),
    "Pa": ({"kg": 1, "m": -1, "s": -2}, 1.0),
    "N": ({"kg": 1, "m": 1, "s": -2}, 1.0),
    "m": ({"m": 1}, 1.0),
    "m/s": ({"m": 1, "s": -1}, 1.0),
    "s": ({"s": 1}, 1.0),
    "kg.m2": ({"kg": 1, "m": 2}, 1.0),
    "m3/rad": ({"m": 3, "rad": -1}, 1.0),
    "1": ({}, 1.0),
    "rad": ({"rad": 1}, 1.0),
}


def _xml(fmu: Built) -> ElementTree.Element:
    return ElementTree.fromstring(zipfile.ZipFile(fmu.path).read("modelDescription.xml"))


@pytest.mark.parametrize("key", KEYS)
def test_model_description_is_complete(fmus, key):
    fmu = fmus[key]
    root = _xml(fmu)
    cs = root.find("CoSimulation").attrib
    assert cs["canGetAndSetFMUstate"] == "true" and cs["canSerializeFMUstate"] == "true"
    assert cs["canHandleVariableCommunicationStepSize"] == "true"
    assert cs["modelIdentifier"] == SPEC[key].class_name == root.get("modelName")
    units = {u.get("name"): u for u in root.find("UnitDefinitions")}
    svs = list(root.find("ModelVariables"))
    assert svs, "no variables"
    outputs = []
    for sv in svs:
        name, typed = sv.get("name"), sv[0]
        assert (sv.get("description") or "").strip(), f"{name}: no description"
        assert sv.get("description").strip() != name, f"{name}: the description is only the name"
        if typed.tag == "Real":
            unit = typed.get("unit")
            assert unit, f"{name}: Real variable without a unit"
            assert unit in units, f"{name}: unit {unit!r} is not in UnitDefinitions"
        else:
            assert sv.get("variability") in ("constant", "fixed", "tunable", "discrete"), (
                f"{name}: {typed.tag} variable needs an explicit non-continuous variability"
            )
        if sv.get("causality") == "parameter":
            assert sv.get("variability") in ("fixed", "tunable"), name
            assert sv.get("initial") in (None, "exact") and typed.get("start") is not None, name
        if sv.get("causality") == "input":
            assert typed.get("start") is not None, name
        if sv.get("causality") == "output":
            outputs.append(str(svs.index(sv) + 1))
    for name, (exps, factor) in KNOWN_UNITS.items():
        if name in units:
            base = units[name].find("BaseUnit")
            got = {k: int(v) for k, v in base.attrib.items() if k not in ("factor", "offset")}
            assert got == exps, name
            assert float(base.get("factor", "1")) == pytest.approx(factor, rel=1e-15), name
    structure = root.find("ModelStructure")
    for part in ("Outputs", "InitialUnknowns"):
        assert [u.get("index") for u in structure.find(part)] == outputs, part
    # every output also has a description and a type-appropriate unit (checked above); none is a parameter
    assert len(outputs) == len(SPEC[key].model_class.OUTPUTS)


class _Reads(dict):
    """A parameter section recording every key a physics constructor reads (independent of models.py)."""

    def __init__(self, section, data, log):
        super().__init__(data)
        self.section, self.log = section, log

    def __getitem__(self, key):
        self.log.add((self.section, key))
        return super().__getitem__(key)

    def get(self, key, default=None):
        if key in self:
            self.log.add((self.section, key))
        return super().get(key, default)


PHYSICS = {
    "engine": Engine,
    "clutch_transmission": ClutchTransmission,
    "steering": Steering,
    "body": Body,
    "leader_driver": LeaderDriver,
    "follower": Follower,
}
# Leader keys that the FMU carries as its two table parameters (driver.schedule, driver.waypoints).
LEADER_TABLE_KEYS = {
    ("scenario", k) for k in ("schedule_t", "schedule_throttle", "schedule_gear", "leader_wp", "leader_wp_switch")
}


def physics_reads(key) -> set[tuple[str, str]]:
    log: set = set()
    p = load_parameters()
    PHYSICS[key]({s: _Reads(s, v, log) if isinstance(v, dict) else v for s, v in p.items()})
    return log


def _start(var):
    s = var.start
    if var.type == "Real":
        return float(s)
    if var.type == "Integer":
        return int(s)
    if var.type == "Boolean":
        return s in ("true", "1", True)
    return s


def test_engine_physics_reads_the_documented_keys():
    # spot check of the recorder against engine.py's docstring and constructor, by hand
    assert physics_reads("engine") == {
        ("engine", k) for k in ("P_max", "Omega_0_rpm", "Omega_gov_rpm", "a", "b", "c", "chi", "J_e", "zeta_e")
    }


@pytest.mark.parametrize("key", KEYS)
def test_every_parameter_the_physics_reads_is_an_fmu_parameter_with_the_file_default(fmus, key):
    fmu = fmus[key]
    variables = fmu.variables
    p = load_parameters()
    reads = physics_reads(key)
    assert reads, "the recorder saw nothing"
    expected: dict[str, object] = {}
    for section, k in sorted(reads - (LEADER_TABLE_KEYS if key == "leader_driver" else set())):
        value = p[section][k]
        if isinstance(value, list):
            expected.update({f"{section}.{k}[{i}]": v for i, v in enumerate(value, 1)})
        else:
            expected[f"{section}.{k}"] = value
    for name, value in expected.items():
        assert name in variables, f"{name} (read by the physics) is not a variable of {key}.fmu"
        var = variables[name]
        assert var.causality == "parameter" and var.variability in ("fixed", "tunable"), name
        got = _start(var)
        assert got == value and type(got) is (float if type(value) is int and var.type == "Real" else type(value)), (
            name,
            got,
            value,
        )
    # the parameters beyond the file are the documented extras only
    extra = {n for n, v in variables.items() if v.causality == "parameter"} - set(expected)
    assert all(n.split(".")[0] in ("initial", "integrator", "driver") for n in extra), sorted(extra)
    if key == "leader_driver":
        sched = models.parse_table(variables["driver.schedule"].start, 3, "schedule")
        sc = p["scenario"]
        assert [r[0] for r in sched] == sc["schedule_t"] and [r[1] for r in sched] == sc["schedule_throttle"]
        assert [r[2] for r in sched] == sc["schedule_gear"]
        wps = models.parse_table(variables["driver.waypoints"].start, 3, "waypoints")
        assert [r[1:] for r in wps] == sc["leader_wp"] and [r[0] for r in wps] == [0.0, sc["leader_wp_switch"]]


# ------------------------------------------------------------------------------------------------------
# 3. direct dependencies, measured


def _perturbed(var, value):
    if var.type == "Boolean":
        return not value
    if var.type == "Integer":
        return value + 1
    return value + 1e-4 * max(1.0, abs(value))


def measure_feedthrough(slave: Slave) -> set[tuple[str, str]]:
    """(output, input) pairs where perturbing the input alone, at a fixed time and without a step, changes
    the output; restoring the input must restore every output exactly."""
    base = slave.outputs()
    found = set()
    for name, var in slave.vars.items():
        if var.causality != "input":
            continue
        v0 = slave.get(name)
        slave.set(name, _perturbed(var, v0))
        now = slave.outputs()
        found |= {(o, name) for o in base if now[o] != base[o]}
        slave.set(name, v0)
        assert slave.outputs() == base, f"setting {name} back did not restore the outputs"
    return found


def declared(fmu: Built, part: str) -> set[tuple[str, str]]:
    unknowns = fmu.md.outputs if part == "Outputs" else fmu.md.initialUnknowns
    return {(u.variable.name, d.name) for u in unknowns for d in (u.dependencies or [])}


# Operating points (parameters, inputs) chosen so that every dependency is active in at least one of them.
_W_IN = G9 * 0.5 * G_FD * 2.0  # transmission input speed in gear 9 with both drivers at 1 rad/s
_CLUTCH_LOCKED = {  # inputs of a locked clutch-transmission (engine at its shaft's speed)
    "engine_speed": _W_IN,
    "engine_torque": 1500.0,
    "pump_torque": 100.0,
    "gear_command": 9,
    "clutch_command": 0.8,
    "sprocket_speed_left": 1.0,
    "sprocket_speed_right": 1.0,
    "traction_force_left": 20000.0,
    "traction_force_right": 21000.0,
}

POINTS = {
    "engine": [  # unlocked: speed is the state; locked: speed is the transmission input speed
        (
            {"initial.speed": 200.0},
            {
                "throttle": 0.6,
                "clutch_torque": 900.0,
                "pump_torque": 40.0,
                "clutch_locked": False,
                "transmission_input_speed": 150.0,
            },
        ),
        (
            {"initial.speed": 200.0},
            {
                "throttle": 0.6,
                "clutch_torque": 900.0,
                "pump_torque": 40.0,
                "clutch_locked": True,
                "transmission_input_speed": 210.0,
            },
        ),
    ],
    "clutch_transmission": [  # locked (eq. 49), and slipping with eq. 47's pump term switched on and
        # J_t zeta_e != J_e zeta_t (with the file's values eq. 47's engine-speed coefficient is exactly 0)
        (
            {},
            _CLUTCH_LOCKED,
        ),
        (  # locked with eq. 47's pump term: the switch indicator (locked: capacity - |tau_c47|) reads it
            {"clutch.tau_c47_includes_pump": True},
            _CLUTCH_LOCKED,
        ),
        (
            {"initial.locked": False, "clutch.tau_c47_includes_pump": True, "clutch.zeta_t": 5.0},
            {**_CLUTCH_LOCKED, "engine_speed": _W_IN + 0.5},
        ),
    ],
    "steering": [
        (
            {"initial.pressure": 2e6},
            {  # the motor takes most of the pump's flow: the pressure stays within its declared range
                "steering_angle": 40.0,
                "engine_speed": 200.0,
                "transmission_torque": 3000.0,
                "sprocket_speed_left": 1.0,
                "sprocket_speed_right": 1.3,
            },
        )
    ],
    "body": [
        (
            {"initial.vx": 2.0, "initial.sprocket_speed_left": 2.6, "initial.sprocket_speed_right": 2.6},
            {"sprocket_torque_left": 30000.0, "sprocket_torque_right": 32000.0},
        )
    ],
    "leader_driver": [({}, {"x": 120.0, "y": 200.0, "heading": 0.1, "speed": 3.0})],
    "follower": [  # leader moving; leader at Algorithm 1's speed threshold (1e-3 m/s), not yet laying points
        (
            {},
            {
                "x": 70.0,
                "y": 205.0,
                "heading": 0.02,
                "speed": 3.0,
                "leader_x": 120.0,
                "leader_y": 210.0,
                "leader_heading": 0.01,
                "leader_speed": 3.0,
                "leader_throttle": 0.5,
                "leader_gear": 9,
            },
        ),
        (
            {},
            {
                "x": 70.0,
                "y": 205.0,
                "heading": 0.02,
                "speed": 3.0,
                "leader_x": 120.0,
                "leader_y": 210.0,
                "leader_heading": 0.01,
                "leader_speed": 1e-3,
                "leader_throttle": 0.5,
                "leader_gear": 9,
            },
        ),
    ],
}


@pytest.mark.parametrize("key", KEYS)
def test_declared_dependencies_are_the_measured_direct_feedthrough(fmus, key):
    fmu = fmus[key]
    h = 0.05 if SPEC[key].slot == "controller" else 1e-3
    at_points, at_init = set(), set()
    for parameters, inputs in POINTS[key]:
        # Initialization Mode: InitialUnknowns
        s = Slave(fmu, parameters, init=False)
        for n, v in inputs.items():
            s.set(n, v)
        at_init |= measure_feedthrough(s)
        s.exit_init()
        # Communication points after some steps (controllers: their outputs now hold the last sample)
        for k in range(5):
            s.step(k * h, h)
        point = measure_feedthrough(s)
        assert point <= declared(fmu, "Outputs"), f"undeclared feedthrough {point - declared(fmu, 'Outputs')}"
        at_points |= point
        s.free()
    assert at_points == declared(fmu, "Outputs")
    assert at_init == declared(fmu, "InitialUnknowns")
    if SPEC[key].slot == "controller":
        assert at_points == set() and at_init, "a sampled controller: no feedthrough, but initial dependencies"
        # started off the sample grid, after steps that hold no sample instant yet: still no feedthrough
        parameters, inputs = POINTS[key][0]
        s = Slave(fmu, parameters, start=0.05)
        for n, v in inputs.items():
            s.set(n, v)
        initial = s.outputs()
        for k in range(4):
            s.step(0.05 + k * 0.01, 0.01)
        assert s.outputs() == initial and measure_feedthrough(s) == set()
        s.free()


# ------------------------------------------------------------------------------------------------------
# 4. FMU against its model class, and against independent computations


@pytest.mark.parametrize("key", KEYS)
def test_fmu_reproduces_its_model_class(fmus, key):
    sched = schedule(key)
    parameters = PARAMETERS[key][0]
    s = Slave(fmus[key], parameters)
    got = run_fmu(s, sched)
    s.free()
    want = run_model(key, parameters, sched)
    assert len(got) == len(want) == len(sched) + 1
    for k, (g, w) in enumerate(zip(got, want)):
        assert g == w, f"step {k}: {g} != {w}"
    values = {n: {r[n] for r in got} for n in got[0]}
    constant = {"clutch_command", "sinkage"} | ({"throttle"} if key == "leader_driver" else set())  # by design
    assert all(len(v) > 1 for n, v in values.items() if n not in constant), "every output should move"
    if key == "clutch_transmission":  # the run went through slip, re-lock and a shift
        assert values["locked"] == {True, False} and values["gear"] == {9, 10}


_BUNDLED_DRIVER = textwrap.dedent("""
    import json, sys
    assert "components" not in sys.modules
    from fmpy import read_model_description, extract
    from fmpy.fmi2 import FMU2Slave
    job = json.load(open(sys.argv[1]))
    prepared = [(key, read_model_description(path), extract(path), parameters, sched)
                for key, path, parameters, sched in job]

    # numpy blocked from here on: fmpy has imported it, so it is dropped from sys.modules and every later
    # import of it (the FMUs' payload is imported inside instantiate and doStep) fails and is recorded
    blocked = []
    class NoNumpy:
        def find_spec(self, name, path=None, target=None):
            if name == "numpy" or name.startswith("numpy."):
                blocked.append(name)
                raise ImportError(f"numpy is blocked in this test ({name})")
    for name in [m for m in sys.modules if m == "numpy" or m.startswith("numpy.")]:
        del sys.modules[name]
    sys.meta_path.insert(0, NoNumpy())

    result = {"runs": {}}
    for key, md, unzipped, parameters, sched in prepared:
        var = {v.name: v for v in md.modelVariables}
        f = FMU2Slave(guid=md.guid, unzipDirectory=unzipped, modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName=key)
        f.instantiate()
        f.setupExperiment(startTime=0.0)
        f.enterInitializationMode()
        def put(n, v):
            t = var[n].type
            {"Real": f.setReal, "Integer": f.setInteger, "Boolean": f.setBoolean}[t]([var[n].valueReference], [v])
        for n, v in parameters.items():
            put(n, v)
        f.exitInitializationMode()
        outs = [u.variable.name for u in md.outputs]
        get = {"Real": f.getReal, "Integer": f.getInteger, "Boolean": f.getBoolean}
        rec = []
        def read():
            rec.append({n: get[var[n].type]([var[n].valueReference])[0] for n in outs})
        for t, h, u in sched:
            for n, v in u.items():
                put(n, v)
            read()
            f.doStep(t, h)
        read()
        result["runs"][key] = rec
    import components
    result["components"] = components.__file__
    result["blocked"] = blocked
    result["numpy_loaded"] = "numpy" in sys.modules
    print(json.dumps(result))
""")


@pytest.mark.slow
def test_fmus_run_on_their_bundled_sources_alone_without_numpy(fmu_dir, tmp_path):
    """In a fresh interpreter (nothing of the project imported, no PYTHONPATH) and with ``import numpy``
    blocked, every FMU (the paper's six and the alternatives) imports the `components` package it carries
    and gives the model class's numbers, computed here with numpy available: the payload needs only the
    standard library, as the README says. The body runs its default ROS2 integrator (a small inverse per
    Jacobian, tests/test_models.py)."""
    job = []
    for spec in ALL_FMUS:
        slot = {"engine_table": "engine", "clutch_tanh": "clutch_transmission", "follower_rigid": "follower"}.get(
            spec.key, spec.key
        )  # whose inputs it takes
        parameters = PARAMETERS[spec.key][0] if spec.key in PARAMETERS else {}
        inputs = {v.name for v in spec.model_class.INPUTS}
        job.append(
            [
                spec.key,
                str(spec.path(fmu_dir)),
                parameters,
                [(t, h, {n: v for n, v in u.items() if n in inputs}) for t, h, u in schedule(slot, 150)],
            ]
        )
    (tmp_path / "job.json").write_text(json.dumps(job))
    (tmp_path / "driver.py").write_text(_BUNDLED_DRIVER)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    r = subprocess.run(
        [sys.executable, "-I", str(tmp_path / "driver.py"), str(tmp_path / "job.json")],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    result = json.loads(r.stdout.strip().splitlines()[-1])
    assert "resources" in Path(result["components"]).parts and not result["components"].startswith(str(PROJECT))
    assert result["blocked"] == [] and not result["numpy_loaded"]
    assert sorted(result["runs"]) == sorted(s.key for s in ALL_FMUS)
    for key, _, parameters, sched in job:
        want = run_model(key, parameters, [(t, h, u) for t, h, u in sched])
        got = [
            {n: (bool(v) if isinstance(want[0][n], bool) else v) for n, v in r_.items()} for r_ in result["runs"][key]
        ]
        assert got == want, key


def test_engine_speed_against_solve_ivp_of_eq_40(fmus):
    """Slipping clutch, constant inputs: J_e w' = tau_e(w) - zeta_e w - tau_c - tau_p, tau_e of eqs. 36-37."""
    throttle, tau_c, tau_p, w0, h, n = 0.8, 1400.0, 60.0, 190.0, 1e-3, 2000
    s = Slave(fmus["engine"], {"initial.speed": w0})
    for name, v in (("throttle", throttle), ("clutch_torque", tau_c), ("pump_torque", tau_p), ("clutch_locked", False)):
        s.set(name, v)
    speed, torque = [s.get("speed")], [s.get("torque")]
    for k in range(n):
        s.step(k * h, h)
        speed.append(s.get("speed"))
        torque.append(s.get("torque"))
    s.free()

    def rhs(t, w):
        return [(hand_engine_torque(w[0], throttle) - ZETA_E * w[0] - tau_c - tau_p) / J_E]

    t_eval = np.arange(n + 1) * h
    ref = solve_ivp(rhs, (0.0, t_eval[-1]), [w0], method="DOP853", t_eval=t_eval, rtol=1e-12, atol=1e-10)
    assert ref.success
    assert np.max(np.abs(np.array(speed) - ref.y[0])) < 1e-7
    assert abs(speed[-1] - w0) > 5.0  # it did move
    for w, tau in zip(speed[::100], torque[::100]):
        assert tau == pytest.approx(hand_engine_torque(w, throttle), rel=1e-12)


def test_steering_pressure_and_torques_against_eqs_56_64(fmus):
    """Constant inputs: P_h(t) = P0 + beta/V_h (D_P g_P w_e - D_M g_ST (w_R - w_L)) t exactly (eqs. 58-60)."""
    alpha, w_e, w_l, w_r, tau_out, p0, h = 50.0, 200.0, 1.0, 1.4, 3000.0, 1e5, 1e-3  # 29 MPa after 0.2 s
    s = Slave(fmus["steering"], {"initial.pressure": p0})
    for name, v in (
        ("steering_angle", alpha),
        ("engine_speed", w_e),
        ("sprocket_speed_left", w_l),
        ("sprocket_speed_right", w_r),
        ("transmission_torque", tau_out),
    ):
        s.set(name, v)
    d_p = alpha / ALPHA_MAX * D_P_MAX
    rate = BETA / V_H * (d_p * G_P * w_e - D_M * G_ST * (w_r - w_l))
    for k in range(201):
        out = s.outputs()
        p = p0 + rate * k * h
        assert out["pressure"] == pytest.approx(p, rel=1e-12)
        assert out["pump_torque"] == pytest.approx(G_P * d_p * out["pressure"], rel=1e-12)
        assert out["sprocket_torque_left"] == pytest.approx(0.5 * G_FD * tau_out - STEER_F * G_ST * D_M * p, rel=1e-12)
        assert out["sprocket_torque_right"] == pytest.approx(0.5 * G_FD * tau_out + STEER_F * G_ST * D_M * p, rel=1e-12)
        s.step(k * h, h)
    s.free()


def test_shift_deviation_decays_exponentially_while_locked(fmus):
    """Locked clutch, shift 9 -> 10 at step 10: tau_out = g10 tau_in + (g9 - g10) tau_in exp(-(t - t_s)/delta_t),
    tau_in = tau_e - g_P tau_P (eq. 49)."""
    tau_e, tau_p, h = 1500.0, 100.0, 1e-3
    s = Slave(fmus["clutch_transmission"])
    w_in = G9 * 0.5 * G_FD * 2.0
    for name, v in (
        ("engine_speed", w_in),
        ("engine_torque", tau_e),
        ("pump_torque", tau_p),
        ("gear_command", 9),
        ("clutch_command", 1.0),
        ("sprocket_speed_left", 1.0),
        ("sprocket_speed_right", 1.0),
        ("traction_force_left", 0.0),
        ("traction_force_right", 0.0),
    ):
        s.set(name, v)
    tau_in = tau_e - tau_p
    for k in range(400):
        out = s.outputs()
        assert out["locked"] is True and out["clutch_torque"] == tau_in
        if k <= 10:
            assert out["gear"] == 9 and out["output_torque"] == pytest.approx(G9 * tau_in, rel=1e-14)
        else:
            expected = G10 * tau_in + (G9 - G10) * tau_in * math.exp(-(k - 10) * h / DELTA_T)
            assert out["gear"] == 10 and out["output_torque"] == pytest.approx(expected, rel=1e-12)
        if k == 10:
            s.set("gear_command", 10)
        s.step(k * h, h)
    s.free()


# ------------------------------------------------------------------------------------------------------
# 5. FMU state


def _rec(slave: Slave, sched) -> list[dict]:
    return run_fmu(slave, sched)[:-1] + [slave.outputs()]


@pytest.mark.parametrize("key", KEYS)
def test_fmu_state_round_trips_bit_for_bit(fmus, key):
    sched = schedule(key, 250)
    before, window = sched[:100], sched[100:250]
    parameters = PARAMETERS[key][0]
    s = Slave(fmus[key], parameters)
    run_fmu(s, before)
    state = s.fmu.getFMUstate()
    blob = s.fmu.serializeFMUstate(state)
    first = _rec(s, window)
    end_blob = s.fmu.serializeFMUstate(s.fmu.getFMUstate())
    assert end_blob != blob

    s.fmu.setFMUstate(state)
    assert _rec(s, window) == first
    assert s.fmu.serializeFMUstate(s.fmu.getFMUstate()) == end_blob

    s.fmu.setFMUstate(s.fmu.deSerializeFMUstate(blob))
    assert _rec(s, window) == first
    s.fmu.freeFMUstate(state)

    # a new instance, initialized with other parameters, takes the whole state (parameters included)
    other = Slave(fmus[key], PARAMETERS[key][1])
    other.fmu.setFMUstate(other.fmu.deSerializeFMUstate(blob))
    assert _rec(other, window) == first
    assert other.fmu.serializeFMUstate(other.fmu.getFMUstate()) == end_blob

    # the discrete state changes inside the window, so the round trip carries it
    start, end = json.loads(blob), json.loads(end_blob)
    if key == "clutch_transmission":
        assert start["discrete"]["ct"] != end["discrete"]["ct"]
        assert {r["gear"] for r in first} == {9, 10} and {r["locked"] for r in first} == {True, False}
    if key == "follower":
        wp0, wp1 = start["discrete"]["ctl"]["waypoints"], end["discrete"]["ctl"]["waypoints"]
        assert wp0["xs"] and wp1["xs"] != wp0["xs"]
        assert start["discrete"]["ctl"]["speed_pi"] != end["discrete"]["ctl"]["speed_pi"]
        assert start["discrete"]["ctl"]["heading_pi"]["u_prev"] != 0.0
    if key == "leader_driver":
        assert start["discrete"]["ctl"]["heading_pi"] != end["discrete"]["ctl"]["heading_pi"]
    s.free()
    other.free()


# ------------------------------------------------------------------------------------------------------
# 6. side by side


def test_twelve_instances_side_by_side_are_independent(fmus):
    n = 120
    configs = [(key, variant) for key in KEYS for variant in (0, 1)]
    scheds = {c: schedule(c[0], n, variant=c[1]) for c in configs}
    single = {}
    for key, variant in configs:
        s = Slave(fmus[key], PARAMETERS[key][variant], tag=f"-single{variant}")
        single[key, variant] = run_fmu(s, scheds[key, variant])
        s.free()
    slaves = {c: Slave(fmus[c[0]], PARAMETERS[c[0]][c[1]], tag=f"-side{c[1]}") for c in configs}
    rec = {c: [] for c in configs}
    for k in range(n):
        for c, s in slaves.items():
            t, h, u = scheds[c][k]
            for name, v in u.items():
                s.set(name, v)
            rec[c].append(s.outputs())
            s.step(t, h)
    for c, s in slaves.items():
        rec[c].append(s.outputs())
    for c in configs:
        assert rec[c] == single[c], c
    for key in KEYS:
        assert rec[key, 0] != rec[key, 1], f"{key}: the two variants should differ"
    # each FMU's script is its own module (pythonfmu caches modules by file stem, so an earlier test of the
    # session may have loaded the same FMU version from another folder: the name is what must not collide)
    modules = {key: sys.modules[SPEC[key].script_name] for key in KEYS}
    assert len({id(m) for m in modules.values()}) == len(KEYS)
    for key, module in modules.items():
        assert Path(module.__file__).name == f"{SPEC[key].script_name}.py"
        assert getattr(module, SPEC[key].class_name).model_class.__name__ == SPEC[key].model_class.__name__
    for s in slaves.values():
        s.free()


# ------------------------------------------------------------------------------------------------------
# 7. errors


def _failed_step(slave: Slave, t=0.5, h=1e-3) -> int:
    with pytest.raises(FMICallException) as info:
        slave.step(t, h)
    return info.value.status


def _error_messages(slave: Slave) -> list[str]:
    return [m for status, _, m in slave.messages if status >= FMI_ERROR]


def test_exception_in_do_step_is_logged_with_component_time_and_inputs(fmus):
    s = Slave(fmus["engine"], {"initial.speed": 200.0})
    s.set("clutch_locked", False)
    s.set("throttle", 0.7)
    s.step(0.0, 0.5)
    s.set("throttle", float("nan"))
    assert _failed_step(s, 0.5) in (FMI_DISCARD, FMI_ERROR)
    (msg,) = _error_messages(s)
    assert "TraverseEngine" in msg and s.name in msg and "t = 0.5 s" in msg and "fmi2DoStep" in msg
    assert "'throttle' is NaN" in msg and "throttle=nan" in msg and "clutch_torque=0.0" in msg
    assert "clutch_locked=False" in msg
    s.free()


def test_diverging_body_is_a_failed_step_not_a_nan(fmus):
    s = Slave(fmus["body"])
    s.set("sprocket_torque_left", float("inf"))
    assert _failed_step(s, 0.0) in (FMI_DISCARD, FMI_ERROR)
    (msg,) = _error_messages(s)
    assert "TraverseBody" in msg and "diverged" in msg and "sprocket_torque_left=inf" in msg
    s.free()


@pytest.mark.parametrize("gear", [0, 17])
def test_gear_command_out_of_range_fails_the_step(fmus, gear):
    s = Slave(fmus["clutch_transmission"])
    s.step(0.0, 1e-3)
    s.set("gear_command", gear)
    assert s.outputs()["gear"] == 9  # the command acts at the next step
    assert _failed_step(s, 1e-3) in (FMI_DISCARD, FMI_ERROR)
    (msg,) = _error_messages(s)
    bound = "below its declared min 1" if gear < 1 else "above its declared max 16"
    assert f"input 'gear_command' = {gear} is {bound}" in msg and "t = 0.001 s" in msg
    s.free()


def test_nan_steering_angle_fails_the_step(fmus):
    s = Slave(fmus["steering"])
    s.set("steering_angle", float("nan"))
    assert _failed_step(s, 0.0) in (FMI_DISCARD, FMI_ERROR)
    (msg,) = _error_messages(s)
    assert "'steering_angle' is NaN" in msg
    s.free()


def test_a_throttle_outside_its_declared_range_fails_the_step_naming_it(fmus):
    """The FMU declares throttle in [0, 1] (FMI min/max) and refuses a step with a value outside it: fmi2Discard
    and an error naming the input, the value, the bound and the time, instead of integrating garbage (the
    model class clamps; an FMU tells). Within the range the step runs as the model class."""
    throttle = fmus["engine"].variables["throttle"]
    assert (float(throttle.min), float(throttle.max)) == (0.0, 1.0)
    a, b = (Slave(fmus["engine"], {"initial.speed": 200.0}) for _ in range(2))
    for s, throttle in ((a, 1.2), (b, 1.0)):
        s.set("clutch_locked", False)
        s.set("clutch_torque", 1500.0)
        s.set("throttle", throttle)
    for k in range(5):
        b.step(k * 1e-3, 1e-3)
    assert b.get("speed") != 200.0 and not _error_messages(b)
    assert _failed_step(a, 0.0) == FMI_DISCARD
    assert any(
        "input 'throttle' = 1.2 is above its declared max 1.0" in m and "t = 0.0 s" in m for m in _error_messages(a)
    )
    a.free()
    b.free()


def test_a_state_outside_its_declared_range_is_refused_at_the_next_step_unless_a_master_restores(fmus):
    """The engine driven past its declared 600 rad/s (a load torque of -20 kN m, i.e. driven by the
    clutch: d omega/dt = (T_e + 20000) / J_e, so 590 rad/s is left within 10 ms): the step that gets there
    is computed (a master iterating a step may pass through such trial states), the next one, which would
    integrate from it, is refused naming output, value, bound and time; restoring the state saved before
    clears it, and restoring the state after brings the refusal back with it."""
    speed = fmus["engine"].variables["speed"]
    assert (float(speed.min), float(speed.max)) == (0.0, 600.0)
    s = Slave(fmus["engine"], {"initial.speed": 590.0})
    s.set("clutch_locked", False)
    s.set("clutch_torque", -20000.0)
    s.set("throttle", 0.0)
    before = s.fmu.getFMUstate()
    s.step(0.0, 0.01)
    reached = s.get("speed")
    assert reached > 600.0 and not _error_messages(s)
    after = s.fmu.getFMUstate()
    assert _failed_step(s, 0.01, 0.01) == FMI_DISCARD
    (msg,) = _error_messages(s)
    assert f"output 'speed' = {reached!r} left its declared range [0.0, 600.0] at t = 0.01 s" in msg
    assert "fmi2DoStep at t = 0.01 s refused" in msg
    s.fmu.setFMUstate(before)
    s.set("clutch_torque", 0.0)
    s.step(0.0, 0.01)  # from the state before, within range: steps again
    assert 0.0 < s.get("speed") < 600.0
    s.fmu.setFMUstate(after)
    assert _failed_step(s, 0.01, 0.01) == FMI_DISCARD
    s.free()


def test_errors_reach_the_python_logger_even_with_fmi_logging_off(fmus, caplog):
    s = Slave(fmus["engine"], logging_on=False)
    s.set("clutch_locked", False)
    s.set("throttle", float("nan"))
    with caplog.at_level("ERROR", logger="traverse.fmu"):
        assert _failed_step(s, 0.0) in (FMI_DISCARD, FMI_ERROR)
    records = [r for r in caplog.records if r.name == f"traverse.fmu.TraverseEngine.{s.name}"]
    assert len(records) == 1 and "throttle" in records[0].getMessage()
    s.free()


# ------------------------------------------------------------------------------------------------------
# 8. reproducible build, staleness


@pytest.mark.slow
def test_build_is_byte_identical_and_fresh(fmu_dir, tmp_path):
    again = tmp_path / "again"
    build_all(again)
    for spec in FMUS:
        assert spec.path(again).read_bytes() == spec.path(fmu_dir).read_bytes(), spec.key
    assert stale_fmus(again) == []
    for spec in FMUS:
        info = json.loads(zipfile.ZipFile(spec.path(again)).read(BUILD_INFO))
        assert info["source_hash"] == source_hash(spec) and info["model"] == spec.class_name


@pytest.mark.slow
def test_stale_fmus_reports_a_changed_hash_and_a_missing_fmu(fmu_dir, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(fmu_dir, copy)
    assert stale_fmus(copy) == []
    engine = SPEC["engine"].path(copy)
    info = json.loads(zipfile.ZipFile(engine).read(BUILD_INFO))
    info["source_hash"] = "0" * 64
    tampered = tmp_path / "engine.fmu"
    rewrite_zip(engine, tampered, {BUILD_INFO: json.dumps(info).encode()})
    shutil.move(tampered, engine)
    SPEC["body"].path(copy).unlink()
    stale = {spec.key: reason for spec, reason in stale_fmus(copy)}
    assert set(stale) == {"engine", "body"}
    assert "stale" in stale["engine"] and "missing" in stale["body"]
    check = subprocess.run(
        [sys.executable, "-m", "components.fmu.build", "--out", str(copy), "--check"],
        cwd=PROJECT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert check.returncode == 1 and "engine.fmu is stale" in check.stdout
    fresh = subprocess.run(
        [sys.executable, "-m", "components.fmu.build", "--out", str(fmu_dir), "--check"],
        cwd=PROJECT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert fresh.returncode == 0, fresh.stdout


def test_a_changed_source_makes_every_fmu_stale(fmu_dir, tmp_path, monkeypatch):
    sources = tmp_path / "components"
    shutil.copytree(build.COMPONENTS_DIR, sources, ignore=shutil.ignore_patterns("__pycache__"))
    monkeypatch.setattr(build, "COMPONENTS_DIR", sources)
    assert stale_fmus(fmu_dir) == []  # same content, same hash
    engine_py = sources / "engine.py"
    engine_py.write_text(engine_py.read_text() + "\n# touched\n")
    assert {spec.key for spec, _ in stale_fmus(fmu_dir)} == set(KEYS)


def test_an_fmu_carries_and_hashes_only_what_its_model_imports(fmu_dir, tmp_path, monkeypatch):
    sources = tmp_path / "components"
    shutil.copytree(build.COMPONENTS_DIR, sources, ignore=shutil.ignore_patterns("__pycache__"))
    monkeypatch.setattr(build, "COMPONENTS_DIR", sources)
    # the monolithic reference, the one-tractor plant and the derivation are no FMU's import
    for rel in ("monolithic.py", "tractor.py", "examples.py", "derivation/derive_body.py", "fmu/build.py"):
        path = sources / rel
        path.write_text(path.read_text() + "\n# touched\n")
    assert stale_fmus(fmu_dir) == []
    with zipfile.ZipFile(fmu_dir / "engine.fmu") as z:
        carried = {
            n.removeprefix("resources/components/") for n in z.namelist() if n.startswith("resources/components/")
        }
    assert {"engine.py", "models.py", "fmu/skin.py", "parameters.toml"} <= carried
    assert not carried & {
        "monolithic.py",
        "tractor.py",
        "examples.py",
        "alternatives.py",
        "fmu/build.py",
        "derivation/derive_body.py",
    }
    # an alternative's own module counts for its FMU only
    rigid = sources / "rigid_follower.py"
    rigid.write_text(rigid.read_text() + "\n# touched\n")
    assert {spec.key for spec, _ in stale_fmus(fmu_dir, build.ALL_FMUS)} == {"follower_rigid"}
    alt = sources / "alternatives.py"  # the table engine and the tanh clutch
    alt.write_text(alt.read_text() + "\n# touched\n")
    assert {spec.key for spec, _ in stale_fmus(fmu_dir, build.ALL_FMUS)} == {s.key for s in build.ALTERNATIVE_FMUS}


# ------------------------------------------------------------------------------------------------------
# 9. interface table


def test_interface_table_in_docs_is_current():
    doc = PROJECT / "docs" / "fmu-interfaces.md"
    assert doc.read_text(encoding="utf-8") == interface_table.render(), (
        "docs/fmu-interfaces.md is stale: run `python -m components.fmu.interface_table`"
    )
    r = subprocess.run(
        [sys.executable, "-m", "components.fmu.interface_table", "--check"],
        cwd=PROJECT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stdout + r.stderr


def test_interface_table_check_fails_on_a_stale_file(tmp_path):
    out = tmp_path / "t.md"
    assert interface_table.main(["--out", str(out), "--check"]) == 1  # missing
    assert interface_table.main(["--out", str(out)]) == 0
    assert interface_table.main(["--out", str(out), "--check"]) == 0
    out.write_text(out.read_text().replace("TraverseEngine", "TraverseEngin"))
    assert interface_table.main(["--out", str(out), "--check"]) == 1


@pytest.mark.parametrize("key", KEYS)
def test_interface_table_agrees_with_the_model_description(fmus, key):
    fmu = fmus[key]
    root = _xml(fmu)
    svs = list(root.find("ModelVariables"))
    rows = interface_table.rows(SPEC[key])
    assert [r["name"] for r in rows] == [sv.get("name") for sv in svs]
    for r, sv in zip(rows, svs):
        typed = sv[0]
        assert (r["causality"], r["variability"], r["type"], r["description"]) == (
            sv.get("causality"),
            sv.get("variability"),
            typed.tag,
            sv.get("description"),
        ), r["name"]
        assert r["unit"] == (typed.get("unit") or ""), r["name"]
        start = typed.get("start")
        if start is None:
            assert r["start"] == ""
        elif typed.tag == "Real":
            assert float(r["start"]) == float(start), r["name"]
        else:
            assert r["start"] == start, r["name"]
    text = interface_table.section(SPEC[key])
    for u in fmu.md.outputs:
        deps = ", ".join(f"`{d.name}`" for d in u.dependencies) or "none"
        assert f"| `{u.variable.name}` | {deps} |" in text


_VALUES = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0.0, -0.0, 1.0, -1.0]))
_BOUND = st.one_of(st.none(), st.floats(allow_nan=False, allow_infinity=True), st.sampled_from([0.0, -0.0, 1.0]))


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(_BOUND, _BOUND, _VALUES), max_size=6), st.sampled_from(["speed", "lambda", "a.b"]))
def test_the_generated_range_checks_pass_exactly_where_the_loops_find_nothing(rows, odd_name):
    """The skin checks its inputs and outputs at every step with one generated expression
    (skin._all_within) and runs its loops only to name what failed: both must agree on every value,
    NaN, infinities and signed zeros included, with a bound missing on either side, and for names that are
    keywords or no identifiers at all."""
    from types import SimpleNamespace

    from components.fmu.skin import _all_within

    names = [f"v{i}" for i in range(len(rows))]
    if rows:
        names[0] = odd_name
    values = {n: v for n, (_, _, v) in zip(names, rows)}
    inputs = [(n, lo, hi) for n, (lo, hi, _) in zip(names, rows) if lo is not None or hi is not None]
    outputs = [
        (n, -math.inf if lo is None else lo, math.inf if hi is None else hi) for n, (lo, hi, _) in zip(names, rows)
    ]
    inputs_ok = not any(
        (lo is not None and values[n] < lo) or (hi is not None and values[n] > hi) for n, lo, hi in inputs
    )
    outputs_ok = all(lo <= values[n] <= hi for n, lo, hi in outputs)
    model = SimpleNamespace(**values)
    assert _all_within(inputs, "inputs")(model) is inputs_ok
    assert _all_within(outputs, "outputs")(values) is outputs_ok
