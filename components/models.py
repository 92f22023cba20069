"""Co-simulation component models: the physics classes behind a stepping interface, one per FMU.

Each model declares its variables (inputs, outputs, parameters, with type, unit, description and, for the
outputs, the inputs they depend on directly) next to the attributes that hold them, and steps its states
across a communication step. The FMU skins (``components/fmu``) only map FMI calls onto these models, so a
model driven directly and its FMU driven by any FMI master give the same numbers.

Contract of :class:`ComponentModel` (subclasses implement the methods marked "subclass"):

* ``parameter_values`` (flat ``"section.key" -> value``, lists as ``"section.key[i]"`` 1-based) are set
  before ``initialize()``; ``initialize()`` builds the physics objects from them (``_build``, subclass) and
  sets the initial state from the ``initial.*`` parameters (``_initial_state``, subclass). Setting a
  parameter after initialization rebuilds the physics objects and keeps the states.
* inputs are attributes named like the variable; ``set_input`` marks the outputs stale.
* ``outputs()`` returns the output values at the current time for the current inputs (computed lazily by
  ``_compute_outputs``, subclass): outputs with declared dependencies react to inputs set at the same
  instant (direct feedthrough), which lets a master exchange values in dependency order.
* ``do_step(t, h)`` advances from t to t + h with the inputs held (zero-order hold) by ``_advance``
  (subclass): continuous states in ``ceil(h / integrator.max_step)`` equal sub-steps (variable
  communication steps are fine) by classical Runge-Kutta 4, or, for a model that names the states its
  stiff modes live on (``STIFF_STATES``, subclass), by the linearly implicit two-stage Rosenbrock W-method
  ROS2 (``integrator.method``); discrete decisions (gear shifts, clutch stick/slip, controller samples) at
  the start of the step with the inputs of that instant.
* ``get_state()`` / ``set_state()`` capture everything (states, discrete modes, inputs, parameters, time)
  as JSON-serialisable plain values.
"""
from __future__ import annotations

import abc
import copy
import math
import operator
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

from .body import N_STATES as N_BODY
from .body import STATE_NAMES as BODY_STATE_NAMES
from .body import STATE_UNITS as BODY_STATE_UNITS
from .body import Body
from .clutch_transmission import ClutchTransmission
from .controllers import Follower, LeaderDriver
from .engine import RPM, Engine
from .errors import InputRangeError, ParameterError
from .parameters import load_parameters
from .steering import Steering
from .units import PARAMETER_UNITS

VERSION = "0.1.0"
_ROS2_GAMMA = 1.0 + 1.0 / math.sqrt(2.0)


def _plain_copy(value):
    """A copy of nested dicts and lists of plain values (what copy.deepcopy does here, at a fraction of its cost)."""
    if isinstance(value, dict):
        return {k: _plain_copy(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain_copy(v) for v in value]
    return value


@dataclass(frozen=True)
class Var:
    """One interface variable of a component model."""

    name: str
    type: str  # "Real" | "Integer" | "Boolean" | "String"
    causality: str  # "input" | "output" | "parameter"
    unit: str | None
    description: str
    start: Any = None
    depends: tuple[str, ...] = ()  # outputs: the inputs they depend on directly
    initial_depends: tuple[str, ...] | None = None  # at initialization, if different from ``depends``
    variability: str | None = None  # None: continuous for Real, discrete otherwise; parameters tunable/fixed
    min: float | None = None
    max: float | None = None


def _real_in(name, unit, description, start=0.0, **kw):
    return Var(name, "Real", "input", unit, description, start, **kw)


def _real_out(name, unit, description, depends=(), **kw):
    return Var(name, "Real", "output", unit, description, depends=tuple(depends), **kw)


class _Recorder(dict):
    """A parameter section that records which keys a physics constructor reads."""

    def __init__(self, section: str, data: dict, used: list):
        super().__init__(data)
        self._section, self._used = section, used

    def __getitem__(self, key):
        self._used.append((self._section, key))
        return super().__getitem__(key)

    def get(self, key, default=None):
        if key in self:
            self._used.append((self._section, key))
        return super().get(key, default)


def used_parameters(build: Callable[[dict], Any], params: dict) -> list[tuple[str, str]]:
    """(section, key) pairs that ``build(params)`` reads, in first-read order (no duplicates)."""
    used: list[tuple[str, str]] = []
    rec = {s: _Recorder(s, v, used) if isinstance(v, dict) else v for s, v in params.items()}
    build(rec)
    seen: dict[tuple[str, str], None] = {}
    for k in used:
        seen.setdefault(k, None)
    return list(seen)


def flatten(params: dict, keys: list[tuple[str, str]]) -> dict[str, Any]:
    """Flat parameter values for ``keys``; list values become 1-based ``key[i]`` entries."""
    flat: dict[str, Any] = {}
    for section, key in keys:
        value = params[section][key]
        if isinstance(value, list):
            for i, v in enumerate(value, 1):
                flat[f"{section}.{key}[{i}]"] = v
        else:
            flat[f"{section}.{key}"] = value
    return flat


def unflatten(flat: dict[str, Any], base: dict) -> dict:
    """Nested parameters: ``base`` (deep-copied) with every flat value written back."""
    params = copy.deepcopy(base)
    lists: dict[tuple[str, str], dict[int, Any]] = {}
    for name, value in flat.items():
        section, _, key = name.partition(".")
        if section not in params:
            continue  # model-specific parameters (initial.*, integrator.*, driver.*)
        if key.endswith("]"):
            key, _, idx = key[:-1].partition("[")
            lists.setdefault((section, key), {})[int(idx)] = value
        else:
            params[section][key] = value
    for (section, key), entries in lists.items():
        params[section][key] = [entries[i] for i in sorted(entries)]
    return params


def _param_var(name: str, value: Any, description: str) -> Var:
    base = name.split("[")[0]
    if isinstance(value, bool):
        return Var(name, "Boolean", "parameter", None, description, value, variability="fixed")
    if isinstance(value, int) and PARAMETER_UNITS.get(base) == "1":
        return Var(name, "Integer", "parameter", None, description, value, variability="fixed")
    if isinstance(value, (int, float)):
        unit = PARAMETER_UNITS.get(base)
        if unit is None:
            raise ParameterError(f"parameter {name!r} has no unit in components/units.py PARAMETER_UNITS")
        return Var(name, "Real", "parameter", unit, description, float(value), variability="tunable")
    return Var(name, "String", "parameter", None, description, str(value), variability="fixed")


def parameter_descriptions(path=None) -> dict[str, str]:
    """``"section.key" -> comment`` from the parameter file's trailing comments (its sources and meaning)."""
    from .parameters import DEFAULT_PARAMETER_FILE

    text = open(path or DEFAULT_PARAMETER_FILE, encoding="utf-8").read().splitlines()
    section, out = None, {}
    block: list[str] = []  # the last comment block of the section: explains the keys below it
    in_block = False
    for line in text:
        s = line.strip()
        if s.startswith("[") and not s.startswith("[["):
            section = s.strip("[]").strip()
            block, in_block = [], False
            continue
        if s.startswith("#"):
            if not in_block:
                block, in_block = [], True
            block.append(s.lstrip("#").strip())
            continue
        in_block = False
        if "=" in s and section:
            key = s.split("=", 1)[0].strip()
            comment = s.split("#", 1)[1].strip() if "#" in s else ""
            if len(comment.split()) < 2 and block:  # no comment, or only a unit: the block above explains it
                comment = "; ".join(c for c in (comment, " ".join(block)) if c)
            out[f"{section}.{key}"] = comment
    return out


class ComponentModel(abc.ABC):
    """Base class: owns the variables, parameter values, inputs, lazy outputs, time and sub-stepping."""

    name = ""  # slot name (engine, clutch_transmission, steering, body, controller)
    model_name = ""  # FMU model name
    description = ""
    INPUTS: tuple[Var, ...] = ()
    OUTPUTS: tuple[Var, ...] = ()
    EXTRA_PARAMETERS: tuple[Var, ...] = ()  # initial.*, integrator.*, driver.* (beyond the parameter file)
    DEFAULT_MAX_STEP = 1e-3  # s, sub-step bound (integrator.max_step)
    N_STATES = 0
    # ROS2 (integrator.method = "ros2"): the states whose columns of the Jacobian carry the stiffness
    STIFF_STATES: tuple[int, ...] = ()
    JACOBIAN_OF_INPUTS = True  # false where the inputs enter the derivatives additively (df/dx without them)
    DEFAULT_METHOD = "rk4"
    DEFAULT_JACOBIAN_INTERVAL = 0.0  # s: 0 evaluates it at the start of every communication step

    def __init__(self, params: dict | None = None):
        self.base_params = params if params is not None else load_parameters()
        keys = used_parameters(self._build_physics, self.base_params)
        descr = parameter_descriptions()
        flat = flatten(self.base_params, keys)
        parameters = tuple(_param_var(n, v, descr.get(n.split("[")[0])
                                      or f"{n.split('[')[0]} of the parameter file (components/parameters.toml)")
                           for n, v in flat.items())
        parameters += tuple(self.EXTRA_PARAMETERS)
        if self.N_STATES:
            parameters += (Var("integrator.max_step", "Real", "parameter", "s",
                               "Largest internal integrator sub-step; a communication step h is split into "
                               "ceil(h/max_step) equal sub-steps", self.DEFAULT_MAX_STEP, variability="tunable",
                               min=1e-9),)
        if self.STIFF_STATES:
            parameters += (Var("integrator.method", "String", "parameter", None,
                               "Internal integrator: 'rk4' (classical Runge-Kutta 4, explicit: the sub-step "
                               "must resolve the stiff states) or 'ros2' (linearly implicit Rosenbrock "
                               "W-method of order 2, stable for the stiff states at any sub-step)",
                               self.DEFAULT_METHOD, variability="tunable"),
                           Var("integrator.jacobian_interval", "Real", "parameter", "s",
                               "ROS2: the Jacobian of the stiff states is evaluated again after this much "
                               "simulated time (order 2 holds with any; stability needs it near the current one)",
                               self.DEFAULT_JACOBIAN_INTERVAL, variability="tunable", min=0.0),)
        self.PARAMETERS = parameters
        self.parameter_values: dict[str, Any] = {v.name: v.start for v in self.PARAMETERS}
        self._parameter_snapshot: dict | None = None  # see get_state
        for v in self.INPUTS:
            setattr(self, v.name, v.start)
        self.time = 0.0
        self.initialized = False
        self._out: dict[str, Any] | None = None
        self.states = [0.0] * self.N_STATES
        self._k1 = [0.0] * self.N_STATES
        self._k2 = [0.0] * self.N_STATES
        self._k3 = [0.0] * self.N_STATES
        self._k4 = [0.0] * self.N_STATES
        self._xt = [0.0] * self.N_STATES

    @property
    def variables(self) -> tuple[Var, ...]:
        return tuple(self.INPUTS) + tuple(self.OUTPUTS) + tuple(self.PARAMETERS)

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        # a model with continuous states integrates them through _derivatives(x, dx): say so at definition
        if cls.N_STATES and not callable(getattr(cls, "_derivatives", None)):
            raise TypeError(f"{cls.__name__}: N_STATES = {cls.N_STATES} needs a method _derivatives(x, dx) "
                            "writing dx/dt of the states x into dx")

    # --- subclass hooks -----------------------------------------------------------------------------
    @abc.abstractmethod
    def _build_physics(self, params: dict):
        """The physics objects from the nested parameters."""

    def _initial_state(self) -> None:  # subclass: states from initial.* parameters
        pass

    @abc.abstractmethod
    def _compute_outputs(self) -> dict[str, Any]:
        """Every output at the current time for the current inputs."""

    def _advance(self, t: float, h: float) -> None:
        """Default: RK4 over the continuous states; subclasses add discrete decisions around it."""
        self.integrate(h)

    # --- parameters, inputs, outputs -------------------------------------------------------------------
    def set_parameter(self, name: str, value: Any) -> None:
        if name not in self.parameter_values:
            raise ParameterError(f"{self.model_name}: no parameter {name!r}")
        self.parameter_values[name] = value
        self._parameter_snapshot = None
        if self.initialized:
            self._rebuild()
        self._out = None

    def _rebuild(self) -> None:
        params = unflatten(self.parameter_values, self.base_params)
        self._build_physics(params)
        self.max_step = float(self.parameter_values.get("integrator.max_step", self.DEFAULT_MAX_STEP))
        if self.max_step <= 0:
            raise ParameterError(f"{self.model_name}: integrator.max_step must be positive, got {self.max_step}")
        method = self.parameter_values.get("integrator.method", "rk4")
        if method not in ("rk4", "ros2"):
            raise ParameterError(f"{self.model_name}: integrator.method must be 'rk4' or 'ros2', got {method!r}")
        self._ros2 = method == "ros2"
        self.jacobian_interval = float(self.parameter_values.get("integrator.jacobian_interval", 0.0))
        if not self.jacobian_interval >= 0.0:
            raise ParameterError(f"{self.model_name}: integrator.jacobian_interval must be >= 0, "
                                 f"got {self.jacobian_interval}")
        self._jacobian = None  # ROS2: (time, gamma dt, columns, stiff block inverse, inputs) in force
        self._w_memo = None  # ROS2: the last matrices computed and the point they belong to
        self._rows_for = None  # ROS2: (columns, their entries in the rows of the non-stiff states)

    def initialize(self, start_time: float = 0.0) -> None:
        self.time = float(start_time)
        self._rebuild()
        self._initial_state()
        self.initialized = True
        self._out = None

    def set_input(self, name: str, value: Any) -> None:
        setattr(self, name, value)
        self._out = None

    def outputs(self) -> dict[str, Any]:
        if self._out is None:
            self._out = self._compute_outputs()
        return self._out

    # --- stepping ------------------------------------------------------------------------------------
    def do_step(self, t: float, h: float) -> None:
        if h < 0 or not math.isfinite(h):
            raise InputRangeError(f"{self.model_name}: communication step must be finite and >= 0, got {h!r}")
        self._advance(t, h)
        self.time = t + h
        self._out = None

    def integrate(self, h: float) -> None:
        """``self.states`` over h in ceil(h / max_step) equal sub-steps, inputs held (RK4 or ROS2)."""
        n = self.N_STATES
        if n == 0 or h == 0.0:
            return
        m = max(1, math.ceil(h / self.max_step - 1e-9))
        dt = h / m
        if self._ros2:
            self._integrate_ros2(m, dt)
            return
        x, xt, k1, k2, k3, k4 = self.states, self._xt, self._k1, self._k2, self._k3, self._k4
        f = self._derivatives
        r = range(n)
        for _ in range(m):
            f(x, k1)
            for i in r:
                xt[i] = x[i] + 0.5 * dt * k1[i]
            f(xt, k2)
            for i in r:
                xt[i] = x[i] + 0.5 * dt * k2[i]
            f(xt, k3)
            for i in r:
                xt[i] = x[i] + dt * k3[i]
            f(xt, k4)
            for i in r:
                x[i] += dt / 6.0 * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i])
        self._check_finite()

    def _check_finite(self) -> None:
        if math.isfinite(sum(self.states)):  # one sum: finite unless a state is not (or all overflow)
            return
        for i, v in enumerate(self.states):
            if not math.isfinite(v):
                raise InputRangeError(f"{self.model_name}: state {i} became {v} (diverged)")

    def _ros2_matrices(self, x, gdt: float, f0, work, inputs) -> tuple[list, list]:
        """gamma dt J in the stiff columns (forward differences of the derivatives about ``x``, whose
        derivatives are ``f0``) and the inverse of the stiff block of W; remembered for the last ``x``:
        a master iterating a step restores the state and steps again from the same point."""
        key = (gdt, tuple(x), inputs)
        if self._w_memo is not None and self._w_memo[0] == key:
            return self._w_memo[1], self._w_memo[2]
        f0 = list(f0)
        cols = []  # cols[c][i] = gamma dt df_i/dx_j, j = stiff[c]
        for j in self.STIFF_STATES:
            d = 1e-7 * (1.0 + abs(x[j]))
            xj = x[j]
            x[j] = xj + d
            self._derivatives(x, work)
            x[j] = xj
            s = gdt / d
            cols.append(tuple([(a - b) * s for a, b in zip(work, f0)]))
        import numpy as np  # one small inverse per Jacobian

        stiff = self.STIFF_STATES
        minv = tuple(map(tuple, np.linalg.inv(np.eye(len(stiff))
                                              - np.array([[col[i] for col in cols] for i in stiff])).tolist()))
        cols = tuple(cols)
        self._w_memo = (key, cols, minv)
        return cols, minv

    def _integrate_ros2(self, m: int, dt: float) -> None:
        """m sub-steps of ROS2 (Verwer, Spee, Blom, Hundsdorfer 1999, SIAM J. Sci. Comput. 20):

            W k1 = f(x_n),  W k2 = f(x_n + dt k1) - 2 k1,  x_n+1 = x_n + dt (3/2 k1 + 1/2 k2),
            W = I - gamma dt J,  gamma = 1 + 1/sqrt(2).

        It is of order 2 for any W (a W-method), and L-stable where J is the exact Jacobian. J here is
        df/dx in the columns of the stiff states only (``STIFF_STATES``: the states the stiff modes live
        on and those coupled to them strongly), by forward differences, kept for
        ``integrator.jacobian_interval`` of simulated time: a few derivative evaluations per Jacobian, a
        small dense solve for the stiff states and a substitution for the others. The columns must cover the stiff
        coupling both ways: with the drivers' own rows only, the stiff error term drops the order to 1.
        Without stiff states it is Heun's method.
        """
        x, xt, k1, k2 = self.states, self._xt, self._k1, self._k2
        f = self._derivatives
        stiff = self.STIFF_STATES
        gdt = _ROS2_GAMMA * dt
        f(x, k1)
        # W is kept for jacobian_interval of simulated time (a W-method stays of order 2 with any W; the
        # stiff modes change with the slips, slowly), so communication steps do not pay for a Jacobian
        # each. It is part of the model's state: a restored state steps again with the same W.
        inputs = tuple(getattr(self, v.name) for v in self.INPUTS) if self.JACOBIAN_OF_INPUTS else ()
        jac = self._jacobian
        if (jac is None or jac[1] != gdt or self.time - jac[0] >= self.jacobian_interval * (1.0 - 1e-9)
                or tuple(jac[4]) != inputs):
            cols, minv = self._ros2_matrices(x, gdt, k1, k2, inputs)
            self._jacobian = jac = (self.time, gdt, cols, minv, inputs)
        cols, minv = jac[2], jac[3]
        if self._rows_for is None or self._rows_for[0] is not cols:  # once per Jacobian, not per step
            self._rows_for = (cols, [(i, [col[i] for col in cols]) for i in range(self.N_STATES) if i not in stiff])
        other_rows = self._rows_for[1]
        mul = operator.mul

        def solve(k):  # k <- W^-1 k: the stiff block's inverse, then substitution into the other rows
            b = [k[i] for i in stiff]
            ks = [sum(map(mul, row, b)) for row in minv]
            for i, row in other_rows:
                k[i] += sum(map(mul, row, ks))
            for i, v in zip(stiff, ks):
                k[i] = v

        for step in range(m):
            if step:
                f(x, k1)
            solve(k1)
            xt[:] = [a + dt * b for a, b in zip(x, k1)]
            f(xt, k2)
            k2[:] = [b - 2.0 * a for a, b in zip(k1, k2)]
            solve(k2)
            x[:] = [a + dt * (1.5 * b + 0.5 * c) for a, b, c in zip(x, k1, k2)]
        self._check_finite()

    # --- state ---------------------------------------------------------------------------------------
    def _discrete_state(self) -> dict:
        return {}

    def _set_discrete_state(self, state: dict) -> None:
        pass

    def get_state(self) -> dict:
        """Everything, as plain values that share nothing mutable with the model.

        The parameters are one snapshot shared by every state taken while they stay unchanged (a master
        iterating a step saves and restores states thousands of times; the body alone has ~100 parameters).
        """
        if self._parameter_snapshot is None:
            self._parameter_snapshot = dict(self.parameter_values)
        return {
            "time": self.time,
            "x": list(self.states),
            "inputs": {v.name: getattr(self, v.name) for v in self.INPUTS},
            "parameters": self._parameter_snapshot,
            "initialized": self.initialized,
            "discrete": _plain_copy(self._discrete_state()),
            "jacobian": getattr(self, "_jacobian", None),  # nested tuples: shared, never changed in place
        }

    def set_state(self, state: dict) -> None:
        params = state["parameters"]
        # Restoring a state with the parameters in force needs no rebuild of the physics objects (they hold
        # nothing but their parameters; modes are discrete state).
        same = self.initialized and (params is self._parameter_snapshot or params == self.parameter_values)
        if not same:
            self.parameter_values = dict(params)
            self._parameter_snapshot = None
            if state["initialized"]:
                self._rebuild()
        self.initialized = state["initialized"]
        self.time = float(state["time"])
        self.states[:] = [float(v) for v in state["x"]]
        for name, value in state["inputs"].items():
            setattr(self, name, value)
        self._set_discrete_state(_plain_copy(state["discrete"]))
        jac = state.get("jacobian")
        if jac is not None and not isinstance(jac, tuple):  # deserialised: lists again
            jac = (float(jac[0]), float(jac[1]), tuple(map(tuple, jac[2])), tuple(map(tuple, jac[3])), tuple(jac[4]))
        self._jacobian = jac
        self._out = None


# ------------------------------------------------------------------------------------------------------
# engine

class EngineModel(ComponentModel):
    """Paper's polynomial diesel engine (eqs. 34-37, 40); see components/engine.py."""

    name = "engine"
    model_name = "TraverseEngine"
    description = "MT865 diesel engine: polynomial torque demand with governor taper (Cook et al. 2017, eqs. 34-37, 40)"
    N_STATES = 1
    INPUTS = (
        _real_in("throttle", "1", "Throttle command Pi, clamped to [0, 1]", 0.0, min=0.0, max=1.0),
        _real_in("clutch_torque", "N.m", "Torque the clutch takes from the engine shaft (slip state)"),
        _real_in("pump_torque", "N.m", "Steering pump load reflected to the engine shaft, g_P tau_P"),
        Var("clutch_locked", "Boolean", "input", None,
            "True while the clutch sticks: the engine speed is then the transmission input speed (eq. 41)", True),
        _real_in("transmission_input_speed", "rad/s",
                 "Transmission input shaft speed omega_t,in (followed while locked)"),
    )
    _LOCK = ("clutch_locked", "transmission_input_speed")
    OUTPUTS = (
        _real_out("speed", "rad/s", "Engine shaft speed omega_e", _LOCK),
        _real_out("speed_rpm", "rpm", "Engine shaft speed Omega", _LOCK),
        _real_out("torque", "N.m", "Engine torque tau_e after the governor taper (eqs. 36-37)", ("throttle",) + _LOCK),
        _real_out("power", "W", "Engine power tau_e omega_e", ("throttle",) + _LOCK),
    )
    EXTRA_PARAMETERS = (
        Var("initial.speed", "Real", "parameter", "rad/s", "Engine speed at the start time", 230.0,
            variability="fixed"),
    )

    def _build_physics(self, params):
        self.engine = Engine(params)

    def _initial_state(self):
        self.states[0] = float(self.parameter_values["initial.speed"])

    def _speed(self) -> float:
        return self.transmission_input_speed if self.clutch_locked else self.states[0]

    def _compute_outputs(self):
        w = self._speed()
        tau = self.engine.torque(w, self.engine.check_throttle(self.throttle))
        return {"speed": w, "speed_rpm": w / RPM, "torque": tau, "power": tau * w}

    def _derivatives(self, x, dx):
        e = self.engine
        tau = e.torque(x[0], self._throttle)
        dx[0] = e.acceleration(x[0], tau, self.clutch_torque, self.pump_torque)

    def _advance(self, t, h):
        if self.clutch_locked:
            self.states[0] = self.transmission_input_speed  # slaved to the shaft (eq. 41), no inertia of its own
            return
        self._throttle = self.engine.check_throttle(self.throttle)
        self.integrate(h)


# ------------------------------------------------------------------------------------------------------
# clutch + transmission

class ClutchTransmissionModel(ComponentModel):
    """Stick/slip wet clutch and 16-speed power shift (Table 1, eqs. 38-55); see clutch_transmission.py."""

    name = "clutch_transmission"
    model_name = "TraverseClutchTransmission"
    description = ("Wet clutch with stick/slip states and 16-speed power-shift transmission "
                   "(Cook et al. 2017, Table 1, eqs. 38-55)")
    N_STATES = 0  # the shift deviation decays exactly: d(t + h) = d(t) exp(-h / delta_t)
    _SPEEDS = ("sprocket_speed_left", "sprocket_speed_right")
    _TORQUE_IN = ("engine_speed", "engine_torque", "pump_torque", "clutch_command") + _SPEEDS
    INPUTS = (
        _real_in("engine_speed", "rad/s", "Engine shaft speed omega_e", 230.0),
        _real_in("engine_torque", "N.m", "Engine torque tau_e"),
        _real_in("pump_torque", "N.m", "Steering pump load at the engine shaft (eq. 49 when locked)"),
        Var("gear_command", "Integer", "input", None, "Commanded gear 1..16 (shifts at the next step)", 9,
            min=1, max=16),
        _real_in("clutch_command", "1", "Clutch engagement Gamma, clamped to [0, 1]", 1.0, min=0.0, max=1.0),
        _real_in("sprocket_speed_left", "rad/s", "Left driver speed omega_L"),
        _real_in("sprocket_speed_right", "rad/s", "Right driver speed omega_R"),
        _real_in("traction_force_left", "N", "Left track traction F_L (load torque of eq. 45)"),
        _real_in("traction_force_right", "N", "Right track traction F_R (load torque of eq. 45)"),
    )
    OUTPUTS = (
        _real_out("clutch_torque", "N.m",
                  "Torque into the transmission tau_t,in (eq. 46/48 slipping, eq. 49 locked)", _TORQUE_IN),
        _real_out("output_torque", "N.m", "Transmission output torque tau_t,out = g tau_t,in + d", _TORQUE_IN),
        Var("gear", "Integer", "output", None, "Engaged gear 1..16", variability="discrete"),
        Var("locked", "Boolean", "output", None, "True while the clutch sticks", variability="discrete"),
        _real_out("input_speed", "rad/s",
                  "Transmission input speed omega_t,in = g 1/2 g_FD (omega_L + omega_R)", _SPEEDS),
        _real_out("lock_torque", "N.m",
                  "Torque a locked clutch must carry, eq. 47 (stick -> slip above Gamma tau_f,max,s)",
                  ("engine_speed", "engine_torque", "pump_torque", "traction_force_left", "traction_force_right")),
    )
    EXTRA_PARAMETERS = (
        Var("initial.gear", "Integer", "parameter", None, "Engaged gear at the start time", 9, variability="fixed"),
        Var("initial.locked", "Boolean", "parameter", None, "Clutch sticking at the start time", True,
            variability="fixed"),
        Var("initial.shift_deviation", "Real", "parameter", "N.m", "Shift torque deviation d at the start time", 0.0,
            variability="fixed"),
    )

    def _build_physics(self, params):
        old = getattr(self, "ct", None)
        self.ct = ClutchTransmission(params)
        if old is not None:  # a parameter changed after initialization: keep gear and clutch state
            self.ct.set_state(old.get_state())

    def _initial_state(self):
        pv = self.parameter_values
        self.ct.set_state({"gear": self.ct.check_gear(pv["initial.gear"]), "locked": bool(pv["initial.locked"]) and
                           self.ct.model == "stick_slip", "armed": False})
        self.d = float(pv["initial.shift_deviation"])

    def _quantities(self):
        ct = self.ct
        gamma = ct.check_clutch_command(self.clutch_command)
        w_in = ct.input_speed(self.sprocket_speed_left, self.sprocket_speed_right)
        tau_in = ct.input_torque(self.engine_torque, self.pump_torque, self.engine_speed, w_in, gamma)
        return gamma, w_in, tau_in

    def _compute_outputs(self):
        ct = self.ct
        gamma, w_in, tau_in = self._quantities()
        return {
            "clutch_torque": tau_in, "output_torque": ct.output_torque(tau_in, self.d), "gear": ct.gear,
            "locked": ct.locked, "input_speed": w_in,
            "lock_torque": ct.lock_torque(self.engine_torque, self.pump_torque, self.engine_speed,
                                          self.traction_force_left, self.traction_force_right),
        }

    def _advance(self, t, h):
        ct = self.ct
        gamma, w_in, tau_in = self._quantities()
        self.d = ct.shift(self.gear_command, tau_in, self.d)
        tau47 = ct.lock_torque(self.engine_torque, self.pump_torque, self.engine_speed,
                               self.traction_force_left, self.traction_force_right)
        ct.update_mode(self.engine_speed, w_in, tau47, gamma)
        self.d *= math.exp(-h / ct.delta_t)

    def _discrete_state(self):
        return {"ct": self.ct.get_state(), "d": self.d}

    def _set_discrete_state(self, state):
        self.ct.set_state(state["ct"])
        self.d = float(state["d"])


# ------------------------------------------------------------------------------------------------------
# steering

class SteeringModel(ComponentModel):
    """Hydraulic differential steering (eqs. 56-64); see components/steering.py."""

    name = "steering"
    model_name = "TraverseSteering"
    description = "Hydraulic differential steering: variable pump, hose, steer motor (Cook et al. 2017, eqs. 56-64)"
    N_STATES = 1
    # With the inputs held over a step, dP_h/dt (eq. 60) does not depend on P_h: one RK4 step of any length
    # is exact, and sub-steps would only cost.
    DEFAULT_MAX_STEP = 1e3
    INPUTS = (
        _real_in("steering_angle", "deg", "Steering angle alpha, saturated at +-alpha_max (positive turns left)"),
        _real_in("engine_speed", "rad/s", "Engine shaft speed omega_e (drives the pump through g_P)", 230.0),
        _real_in("transmission_torque", "N.m", "Transmission output torque tau_t,out"),
        _real_in("sprocket_speed_left", "rad/s", "Left driver speed omega_L"),
        _real_in("sprocket_speed_right", "rad/s", "Right driver speed omega_R"),
    )
    OUTPUTS = (
        _real_out("pump_torque", "N.m", "Pump load on the engine shaft g_P tau_P = g_P D_P P_h", ("steering_angle",)),
        _real_out("sprocket_torque_left", "N.m", "Left driver torque tau_L = 1/2 g_FD tau_t,out - f g_ST tau_M",
                  ("transmission_torque",)),
        _real_out("sprocket_torque_right", "N.m", "Right driver torque tau_R = 1/2 g_FD tau_t,out + f g_ST tau_M",
                  ("transmission_torque",)),
        _real_out("pressure", "Pa", "Hose pressure P_h"),
    )
    EXTRA_PARAMETERS = (
        Var("initial.pressure", "Real", "parameter", "Pa", "Hose pressure at the start time", 0.0, variability="fixed"),
    )

    def _build_physics(self, params):
        self.steering = Steering(params)

    def _initial_state(self):
        self.states[0] = float(self.parameter_values["initial.pressure"])

    def _compute_outputs(self):
        s = self.steering
        D_P = s.pump_displacement(self.steering_angle)
        tau_L, tau_R = s.sprocket_torques(self.transmission_torque, self.states[0])
        return {"pump_torque": s.pump_torque(D_P, self.states[0]), "sprocket_torque_left": tau_L,
                "sprocket_torque_right": tau_R, "pressure": self.states[0]}

    def _derivatives(self, x, dx):
        dx[0] = self.steering.pressure_rate(self._D_P, self.engine_speed, self.sprocket_speed_left,
                                            self.sprocket_speed_right)

    def _advance(self, t, h):
        self._D_P = self.steering.pump_displacement(self.steering_angle)
        self.integrate(h)


# ------------------------------------------------------------------------------------------------------
# body

_BODY_OUTPUTS = (
    ("x", "m", "Tractor CG position X in the inertial frame"),
    ("y", "m", "Tractor CG position Y in the inertial frame"),
    ("heading", "rad", "Tractor heading theta (counter-clockwise from X)"),
    ("vx", "m/s", "Tractor CG velocity along its own axis i1"),
    ("vy", "m/s", "Tractor CG velocity along j1 (to the left)"),
    ("speed", "m/s", "Tractor CG speed |v_T|"),
    ("yaw_rate", "rad/s", "Yaw rate theta_dot"),
    ("drawbar_angle", "rad", "Drawbar angle phi relative to the tractor"),
    ("sled_angle", "rad", "Sled angle psi relative to the tractor"),
    ("sprocket_speed_left", "rad/s", "Left driver speed omega_L"),
    ("sprocket_speed_right", "rad/s", "Right driver speed omega_R"),
    ("slip_left", "1", "Left track slip ratio i_L"),
    ("slip_right", "1", "Right track slip ratio i_R"),
    ("sinkage", "m", "Track sinkage z (eq. 24)"),
    ("traction_force_left", "N", "Left track traction F_L (eq. 22)"),
    ("traction_force_right", "N", "Right track traction F_R (eq. 22)"),
)


class BodyModel(ComponentModel):
    """Tractor-drawbar-sled body on snow, 12 states (eq. 20, Appendix A); see components/body.py."""

    name = "body"
    model_name = "TraverseBody"
    description = ("Tractor, drawbar and sled on snow: 7-DOF Lagrange model with Bekker-Wong track forces "
                   "and sled resistance (Cook et al. 2017, sections 2.2-2.3, Appendix A)")
    N_STATES = N_BODY
    # The stiff modes of the body are its drivers' (-1370 1/s at the trim, -2700 and -1030 1/s in the
    # leader's turn: the traction's slope through the slip against the sprocket inertia), coupled through
    # the slip to v_x and theta_dot, which in the turn carry a third mode of -63 1/s with v_y; the rest are
    # slower than 3 1/s. RK4 needs a sub-step below 1 ms for them; ROS2 with the Jacobian's columns of these
    # five states is stable at any sub-step, at two derivative evaluations each. Its error at 20 ms (2 mm
    # after 3 s of a hard turn, tests/test_models.py) is 3 % of the co-simulation's own at the shipped
    # 20 ms communication step, and 10 ms sub-steps change the errors at that step by less than 5 %: so
    # one sub-step per communication step (README, "Co-simulation accuracy and speed").
    STIFF_STATES = (5, 6, 7, 10, 11)
    JACOBIAN_OF_INPUTS = False  # the sprocket torques enter A.22-A.23 additively
    DEFAULT_METHOD = "ros2"
    DEFAULT_MAX_STEP = 2e-2
    DEFAULT_JACOBIAN_INTERVAL = 0.1  # s: a controller sample; tests/test_models.py checks order and stability with it
    INPUTS = (
        _real_in("sprocket_torque_left", "N.m", "Left driver torque tau_L"),
        _real_in("sprocket_torque_right", "N.m", "Right driver torque tau_R"),
    )
    OUTPUTS = tuple(_real_out(n, u, d) for n, u, d in _BODY_OUTPUTS)
    EXTRA_PARAMETERS = tuple(
        Var(f"initial.{n}", "Real", "parameter", u, f"Initial state: {n.replace('_', ' ')}", 0.0, variability="fixed")
        for n, u in zip(BODY_STATE_NAMES, BODY_STATE_UNITS)
    )

    def _build_physics(self, params):
        self.body = Body(params)

    def _initial_state(self):
        pv = self.parameter_values
        self.states[:] = [float(pv[f"initial.{n}"]) for n in BODY_STATE_NAMES]

    def _compute_outputs(self):
        x, b = self.states, self.body
        b.forces(x)
        return {
            "x": x[0], "y": x[1], "heading": x[2], "vx": x[5], "vy": x[6], "speed": math.hypot(x[5], x[6]),
            "yaw_rate": x[7], "drawbar_angle": x[3], "sled_angle": x[4], "sprocket_speed_left": x[10],
            "sprocket_speed_right": x[11], "slip_left": b.slip_left, "slip_right": b.slip_right,
            "sinkage": b.terrain.sinkage, "traction_force_left": b.F_L, "traction_force_right": b.F_R,
        }

    def _derivatives(self, x, dx):
        b = self.body
        b.forces(x)
        b.derivatives(x, self.sprocket_torque_left, self.sprocket_torque_right, dx)


# ------------------------------------------------------------------------------------------------------
# controllers

def parse_table(text: str, columns: int, name: str) -> list[list[float]]:
    """A compact numeric table: rows separated by ';', values by spaces or commas."""
    rows = []
    for i, row in enumerate(r for r in str(text).split(";") if r.strip()):
        values = row.replace(",", " ").split()
        if len(values) != columns:
            raise ParameterError(f"{name}: row {i + 1} {row.strip()!r} has {len(values)} values, expected {columns}")
        try:
            rows.append([float(v) for v in values])
        except ValueError:
            raise ParameterError(f"{name}: row {i + 1} {row.strip()!r} is not numeric") from None
    if not rows:
        raise ParameterError(f"{name}: empty table")
    return rows


def format_table(rows) -> str:
    return "; ".join(" ".join(f"{v:.17g}" for v in row) for row in rows)


class _SampledController(ComponentModel):
    """A discrete-time controller sampled at t_k = k Ts (integer k) with a zero-order hold.

    A sample is taken at the start of every ``do_step`` that contains a sample instant, from the inputs
    set for that instant; its commands are the outputs after that step and are held until the next
    sample (so the outputs do not depend directly on the inputs: no direct feedthrough). Several sample
    instants inside one communication step all use the inputs of the step's start. Before the first
    step the outputs are the commands the first sample would give with the current inputs (initial
    values; they do depend on the inputs).
    """

    N_STATES = 0
    _OUT = (
        Var("throttle", "Real", "output", "1", "Throttle command Pi", variability="discrete"),
        Var("gear_command", "Integer", "output", None, "Gear command 1..16", variability="discrete"),
        Var("steering_angle", "Real", "output", "deg", "Steering angle alpha (positive turns left)",
            variability="discrete"),
        Var("clutch_command", "Real", "output", "1", "Clutch engagement command Gamma", variability="discrete"),
    )

    def _rebuild(self):
        old = getattr(self, "ctl", None) if self.initialized else None
        super()._rebuild()
        if old is not None:  # a parameter changed after initialization: keep PI memories, way points, k
            self.ctl.set_state(old.get_state())

    def _initial_state(self):
        self.ctl.reset()
        self.k_next = math.ceil(self.time / self.Ts - 1e-9)
        self.held: dict | None = None

    @abc.abstractmethod
    def _commands(self):
        """The controller's update() with the current inputs."""

    def _sample_outputs(self) -> dict:
        out = self._commands()
        return {"throttle": out.throttle, "gear_command": out.gear_command, "steering_angle": out.steering_angle_deg,
                "clutch_command": out.clutch_command}

    def _compute_outputs(self):
        if self.held is None:
            snapshot = self.ctl.get_state()
            out = self._sample_outputs()
            self.ctl.set_state(snapshot)
            return out
        return self.held

    def _advance(self, t, h):
        # A sample instant within a thousandth of the step before its end belongs to the next step: a master's
        # accumulated float time drifts (by 1e-9 s after 60 s of 0.1 ms steps), the sample count must not.
        end = t + h - max(1e-9 * self.Ts, 1e-3 * h)
        while self.k_next * self.Ts < end:
            self.held = self._sample_outputs()
            self.k_next += 1
        if self.held is None:  # started off the sample grid: hold the initial values until the first sample
            self.held = self._compute_outputs()

    def _discrete_state(self):
        return {"ctl": self.ctl.get_state(), "k_next": self.k_next, "held": self.held}

    def _set_discrete_state(self, state):
        self.ctl.set_state(state["ctl"])
        self.k_next = int(state["k_next"])
        self.held = state["held"]


def _driver_tables(params) -> tuple[str, str]:
    sc = params["scenario"]
    sched = format_table(zip(sc["schedule_t"], sc["schedule_throttle"], sc["schedule_gear"]))
    sw = sc["leader_wp_switch"]
    sw = [sw] if not isinstance(sw, list) else sw
    starts = [0.0] + list(sw) if len(sw) == len(sc["leader_wp"]) - 1 else list(sw)
    wps = format_table([t] + list(p) for t, p in zip(starts, sc["leader_wp"]))
    return sched, wps


class LeaderDriverModel(_SampledController):
    """Manned leader: open-loop throttle/gear schedule, PI heading to way points (section 4)."""

    name = "controller"
    model_name = "TraverseLeaderDriver"
    description = ("Manned leader driver: open-loop throttle and gear schedule, Tustin PI heading control to a way "
                   "point sequence at 10 Hz (Cook et al. 2017, sections 3.2, 4)")
    _POSE = ("x", "y", "heading", "speed")
    INPUTS = (
        _real_in("x", "m", "Own tractor position X"),
        _real_in("y", "m", "Own tractor position Y"),
        _real_in("heading", "rad", "Own tractor heading theta"),
        _real_in("speed", "m/s", "Own tractor speed |v_T|"),
    )
    OUTPUTS = tuple(replace(v, initial_depends=("x", "y", "heading") if v.name == "steering_angle" else ())
                    for v in _SampledController._OUT)

    def __init__(self, params=None):
        params = params if params is not None else load_parameters()
        self._default_tables = sched, wps = _driver_tables(params)
        self.EXTRA_PARAMETERS = (
            Var("driver.schedule", "String", "parameter", None,
                "Open-loop schedule 'time[s] throttle[1] gear; ...': each row holds from its time on", sched,
                variability="fixed"),
            Var("driver.waypoints", "String", "parameter", None,
                "Way points 'start_time[s] X[m] Y[m]; ...': each is steered to from its start time on", wps,
                variability="fixed"),
        )
        super().__init__(params)

    def _build_physics(self, params):
        pv = getattr(self, "parameter_values", None)
        if pv is None:  # recording which parameter-file keys the driver reads (tables come separately)
            sched, wps = self._default_tables
        else:
            sched, wps = pv["driver.schedule"], pv["driver.waypoints"]
        s = parse_table(sched, 3, "driver.schedule")
        w = parse_table(wps, 3, "driver.waypoints")
        self.ctl = LeaderDriver(params, schedule_t=[r[0] for r in s], schedule_throttle=[r[1] for r in s],
                                schedule_gear=[int(r[2]) if r[2] == int(r[2]) else r[2] for r in s],
                                waypoints=[r[1:] for r in w], switch_times=[r[0] for r in w])
        self.Ts = self.ctl.Ts

    def _commands(self):
        return self.ctl.update(self.k_next * self.Ts, self.x, self.y, self.heading, self.speed)


_FOLLOWER_INPUTS = ("x", "y", "heading", "speed", "leader_x", "leader_y", "leader_heading", "leader_speed",
                    "leader_throttle", "leader_gear")
# What the first sample reads (the outputs' values before the first step): the distance to the leader along
# the own axis (x, y, heading, leader_x, leader_y), Algorithm 1's new way point (leader pose, laid only while
# leader_speed exceeds its threshold), the lateral error in the leader frame (leader_heading).
_FOLLOWER_INITIAL_DEPENDS = {
    "throttle": ("x", "y", "heading", "speed", "leader_x", "leader_y", "leader_speed", "leader_throttle"),
    "gear_command": ("leader_gear",),
    "steering_angle": ("x", "y", "heading", "leader_x", "leader_y", "leader_heading", "leader_speed"),
    "clutch_command": (),
    "longitudinal_error": ("x", "y", "heading", "leader_x", "leader_y"),
    "lateral_error": ("x", "y", "leader_x", "leader_y", "leader_heading"),
    "speed_reference": ("x", "y", "heading", "leader_x", "leader_y", "leader_speed"),
    # the first way point is the leader's offset position (eqs. 65-66), laid while the leader moves; before
    # it the output is the own position
    "waypoint_x": ("x", "leader_x", "leader_heading", "leader_speed"),
    "waypoint_y": ("y", "leader_y", "leader_heading", "leader_speed"),
}


class FollowerModel(_SampledController):
    """Autonomous follower: Algorithm 1 way points, PI heading and formation speed control (section 3)."""

    name = "controller"
    model_name = "TraverseFollower"
    description = ("Autonomous follower: look-ahead way point following (Algorithm 1, 1 Hz), Tustin PI heading and "
                   "speed control with the leader's throttle and gear fed forward (Cook et al. 2017, section 3)")
    INPUTS = (
        _real_in("x", "m", "Own tractor position X"),
        _real_in("y", "m", "Own tractor position Y"),
        _real_in("heading", "rad", "Own tractor heading theta"),
        _real_in("speed", "m/s", "Own tractor speed |v_T|"),
        _real_in("leader_x", "m", "Leader position X"),
        _real_in("leader_y", "m", "Leader position Y"),
        _real_in("leader_heading", "rad", "Leader heading"),
        _real_in("leader_speed", "m/s", "Leader speed |v_T|"),
        _real_in("leader_throttle", "1", "Leader throttle command (fed forward)"),
        Var("leader_gear", "Integer", "input", None, "Leader gear command (fed forward)", 9, min=1, max=16),
    )
    OUTPUTS = tuple(replace(v, initial_depends=_FOLLOWER_INITIAL_DEPENDS[v.name])
                    for v in _SampledController._OUT) + tuple(
        Var(n, "Real", "output", "m" if n != "speed_reference" else "m/s", d, variability="discrete",
            initial_depends=_FOLLOWER_INITIAL_DEPENDS[n]) for n, d in (
            ("longitudinal_error", "Formation error x_e = D_long - d at the last sample (positive: too close)"),
            ("lateral_error",
             "Lateral position in the leader frame minus D_lat at the last sample (positive: too far left)"),
            ("speed_reference", "Speed reference v_ref = -k x_e + v_leader at the last sample (eq. 76)"),
            ("waypoint_x", "X of the way point steered to (Algorithm 1's selection; own X before the first)"),
            ("waypoint_y", "Y of the way point steered to (Algorithm 1's selection; own Y before the first)"))
    )

    def _build_physics(self, params):
        self.ctl = Follower(params)
        self.Ts = self.ctl.Ts

    def _commands(self):
        return self.ctl.update(self.k_next * self.Ts, self.x, self.y, self.heading, self.speed, self.leader_x,
                               self.leader_y, self.leader_heading, self.leader_speed, self.leader_throttle,
                               self.leader_gear)

    def _sample_outputs(self):
        d = super()._sample_outputs()
        c = self.ctl
        sel = c.waypoints.selected or (self.x, self.y)
        d.update(longitudinal_error=c.x_e, lateral_error=c.lateral_error, speed_reference=c.v_ref,
                 waypoint_x=float(sel[0]), waypoint_y=float(sel[1]))
        return d
