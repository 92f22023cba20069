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
import math
import operator
from collections.abc import Callable
from typing import Any

from .errors import InputRangeError, ParameterError
from .integrators import Integrators
from .model_variables import Var, _param_var, flatten, parameter_descriptions, unflatten, used_parameters
from .parameter_ranges import parameter_ranges
from .parameters import load_parameters


class ComponentModel(Integrators, abc.ABC):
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
        ranges = parameter_ranges()  # once, not per parameter: each lookup stats and resolves the file
        flat = flatten(self.base_params, keys)
        parameters = tuple(
            _param_var(
                n,
                v,
                descr.get(n.split("[")[0]) or f"{n.split('[')[0]} of the parameter file (components/parameters.toml)",
                ranges,
            )
            for n, v in flat.items()
        )
        parameters += tuple(self.EXTRA_PARAMETERS)
        if self.N_STATES:
            parameters += (
                Var(
                    "integrator.max_step",
                    "Real",
                    "parameter",
                    "s",
                    "Largest internal integrator sub-step; a communication step h is split into "
                    "ceil(h/max_step) equal sub-steps",
                    self.DEFAULT_MAX_STEP,
                    variability="tunable",
                    min=1e-9,
                ),
            )
        if self.STIFF_STATES:
            parameters += (
                Var(
                    "integrator.method",
                    "String",
                    "parameter",
                    None,
                    "Internal integrator: 'rk4' (classical Runge-Kutta 4, explicit: the sub-step "
                    "must resolve the stiff states) or 'ros2' (linearly implicit Rosenbrock "
                    "W-method of order 2, stable for the stiff states at any sub-step)",
                    self.DEFAULT_METHOD,
                    variability="tunable",
                ),
                Var(
                    "integrator.jacobian_interval",
                    "Real",
                    "parameter",
                    "s",
                    "ROS2: the Jacobian of the stiff states is evaluated again after this much "
                    "simulated time (order 2 holds with any; stability needs it near the current one)",
                    self.DEFAULT_JACOBIAN_INTERVAL,
                    variability="tunable",
                    min=0.0,
                ),
            )
        self.PARAMETERS = parameters
        self.parameter_values: dict[str, Any] = {v.name: v.start for v in self.PARAMETERS}
        self._parameter_snapshot: dict | None = None  # see get_state
        for v in self.INPUTS:
            setattr(self, v.name, v.start)
        self._input_names = names = tuple(v.name for v in self.INPUTS)
        # the inputs' values as one tuple (a saved state's "inputs"): a C call, a quarter of a dict's cost
        self._input_values: Callable[[Any], tuple] = (
            operator.attrgetter(*names) if len(names) > 1 else (lambda m: tuple(getattr(m, n) for n in names))
        )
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
            raise TypeError(
                f"{cls.__name__}: N_STATES = {cls.N_STATES} needs a method _derivatives(x, dx) "
                "writing dx/dt of the states x into dx"
            )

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
            raise ParameterError(
                f"{self.model_name}: integrator.jacobian_interval must be >= 0, got {self.jacobian_interval}"
            )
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

    # --- state ---------------------------------------------------------------------------------------
    def _discrete_state(self) -> dict:
        """The discrete state (subclass), in containers made for this call holding plain values: a saved
        state keeps what this returns as it is."""
        return {}

    def _set_discrete_state(self, state: dict) -> None:
        """Take the discrete state from what ``_discrete_state`` gave (or its JSON round trip), keeping none of
        its containers: a master restores the same saved state again and again."""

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
            "inputs": self._input_values(self),  # in INPUTS order
            "parameters": self._parameter_snapshot,
            "initialized": self.initialized,
            "discrete": self._discrete_state(),  # new containers (its contract): no copy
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
        inputs = state["inputs"]
        # a dict (name: value) is how states held the inputs before this tuple: zip would take its keys
        for name, value in inputs.items() if isinstance(inputs, dict) else zip(self._input_names, inputs, strict=True):
            setattr(self, name, value)
        self._set_discrete_state(state["discrete"])  # which keeps none of its containers (its contract)
        jac = state.get("jacobian")
        if jac is not None and not isinstance(jac, tuple):  # deserialised: lists again
            jac = (float(jac[0]), float(jac[1]), tuple(map(tuple, jac[2])), tuple(map(tuple, jac[3])), tuple(jac[4]))
        self._jacobian = jac
        self._out = None
