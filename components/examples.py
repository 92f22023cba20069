"""Small component models: the orchestrator's test FMUs, and worked examples of writing a model.

Each class below is a complete :class:`~components.models.ComponentModel`: it declares its variables
(inputs, outputs with the inputs they depend on directly, parameters with units), computes its outputs from
its states and inputs, and, if it has continuous states, their derivatives; the base class does the rest
(lazy outputs, Runge-Kutta 4 sub-stepping, FMU state). ``build_examples(dir)`` turns them into FMUs with
the project's skin, exactly as ``components/fmu/build.py`` does for the tractor components.

How to write one:

* ``INPUTS`` / ``OUTPUTS`` / ``EXTRA_PARAMETERS`` are :class:`~components.models.Var` declarations. An output
  lists in ``depends`` the inputs it reacts to at the same instant (direct feedthrough); a master orders its
  value exchange by these, and two outputs feeding each other's inputs through them are an algebraic loop.
* ``_build_physics(params)`` receives the project's parameter file (nested); these models read none of it.
  It is first called while the base class records which file parameters a model uses, before the model's
  own parameter values exist; after that it is called at every (re)initialisation and when a tunable
  parameter changes, so it is where a model reads its own parameters.
* ``_initial_state()`` sets ``self.states`` from the ``initial.*`` parameters, ``_derivatives(x, dx)``
  fills ``dx`` from ``x`` and the inputs (held over a step), ``_compute_outputs()`` returns every output.

The models: :class:`Gain` (y = k u), :class:`Integrator` (x' = k u, y = x), :class:`FirstOrderLag`,
:class:`Ramp` (a time signal), :class:`Switch` (a Boolean input), :class:`Relay` (a hybrid model with a switch
indicator), :class:`MassSpringDamper` and
:class:`SpringDamper` (two masses coupled by a spring-damper through force/position exchange: the classic
co-simulation test), :class:`RpmSource` and :class:`Shaft` (an output in rpm feeding an input in rad/s:
unit conversion on a connection) and :class:`Faulty` (fails in a chosen way at a chosen time).
"""

from __future__ import annotations

import math
from pathlib import Path

from .models import ComponentModel, Var
from .units import UNIT_DEFINITIONS

# The skin writes every unit a model uses into the FMU's UnitDefinitions from the project's table, which has
# no translational stiffness or damping; setdefault leaves the table's own definition in force once it has one.
UNIT_DEFINITIONS.setdefault("N/m", ({"kg": 1, "s": -2}, 1.0, 0.0))
UNIT_DEFINITIONS.setdefault("N.s/m", ({"kg": 1, "s": -1}, 1.0, 0.0))


def _param(name, unit, description, start, variability="tunable", kind="Real"):
    return Var(name, kind, "parameter", unit, description, start, variability=variability)


class _Example(ComponentModel):
    """Shared by the examples: their parameters are their own, none come from the parameter file."""

    def _build_physics(self, params):
        values = getattr(self, "parameter_values", None)
        if values is not None:  # None while the base class records the parameter-file keys a model reads
            self._configure(values)

    def _configure(self, values: dict) -> None:
        """Read the model's parameters (``values``: name -> value)."""


class Gain(_Example):
    """y = k u: direct feedthrough, no state."""

    name = "gain"
    model_name = "TraverseExampleGain"
    description = "Gain y = k u (direct feedthrough)"
    INPUTS = (Var("u", "Real", "input", "1", "Input signal", 0.0),)
    # the inputs' values, set by name (set_input); declared here for the type checker
    u: float
    OUTPUTS = (Var("y", "Real", "output", "1", "Output signal k u", depends=("u",)),)
    EXTRA_PARAMETERS = (_param("k", "1", "Gain", 1.0),)

    def _configure(self, values):
        self.k = float(values["k"])

    def _compute_outputs(self):
        return {"y": self.k * self.u}


class Integrator(_Example):
    """x' = k u, y = x. The input is held over a step, so one Runge-Kutta 4 step integrates it exactly."""

    name = "integrator"
    model_name = "TraverseExampleIntegrator"
    description = "Integrator x' = k u, y = x"
    N_STATES = 1
    DEFAULT_MAX_STEP = 1e3
    INPUTS = (Var("u", "Real", "input", "1", "Input signal", 0.0),)
    # the inputs' values, set by name (set_input); declared here for the type checker
    u: float
    OUTPUTS = (Var("y", "Real", "output", "1", "Integral x"),)
    EXTRA_PARAMETERS = (
        _param("k", "1/s", "Integration gain", 1.0),
        _param("initial.x", "1", "Integral at the start time", 0.0, "fixed"),
    )

    def _configure(self, values):
        self.k = float(values["k"])

    def _initial_state(self):
        self.states[0] = float(self.parameter_values["initial.x"])

    def _derivatives(self, x, dx):
        dx[0] = self.k * self.u

    def _compute_outputs(self):
        return {"y": self.states[0]}


class FirstOrderLag(_Example):
    """T y' = K u - y."""

    name = "lag"
    model_name = "TraverseExampleLag"
    description = "First-order lag T y' = K u - y"
    N_STATES = 1
    DEFAULT_MAX_STEP = 1e-2
    INPUTS = (Var("u", "Real", "input", "1", "Input signal", 0.0),)
    # the inputs' values, set by name (set_input); declared here for the type checker
    u: float
    OUTPUTS = (Var("y", "Real", "output", "1", "Lagged signal"),)
    EXTRA_PARAMETERS = (
        _param("K", "1", "Static gain", 1.0),
        _param("T", "s", "Time constant", 1.0),
        _param("initial.y", "1", "Output at the start time", 0.0, "fixed"),
    )

    def _configure(self, values):
        self.K, self.T = float(values["K"]), float(values["T"])

    def _initial_state(self):
        self.states[0] = float(self.parameter_values["initial.y"])

    def _derivatives(self, x, dx):
        dx[0] = (self.K * self.u - x[0]) / self.T

    def _compute_outputs(self):
        return {"y": self.states[0]}


class Ramp(_Example):
    """y = offset + slope t: a signal that is a function of time only."""

    name = "ramp"
    model_name = "TraverseExampleRamp"
    description = "Ramp y = offset + slope t"
    OUTPUTS = (Var("y", "Real", "output", "1", "offset + slope t"),)
    EXTRA_PARAMETERS = (_param("offset", "1", "Value at t = 0", 0.0), _param("slope", "1/s", "Rate", 1.0))

    def _configure(self, values):
        self.offset, self.slope = float(values["offset"]), float(values["slope"])

    def _compute_outputs(self):
        return {"y": self.offset + self.slope * self.time}


class Switch(_Example):
    """y = a while ``on``, else b: a Boolean input (set by an event, say) choosing between two signals."""

    name = "switch"
    model_name = "TraverseExampleSwitch"
    description = "Switch y = a if on else b"
    INPUTS = (
        Var("on", "Boolean", "input", None, "Selects a", False),
        Var("a", "Real", "input", "1", "Signal taken while on", 1.0),
        Var("b", "Real", "input", "1", "Signal taken while off", 0.0),
    )
    # the inputs' values, set by name (set_input); declared here for the type checker
    on: bool
    a: float
    b: float
    OUTPUTS = (
        Var("y", "Real", "output", "1", "The selected signal", depends=("on", "a", "b")),
        Var("count", "Integer", "output", None, "Number of steps taken while on", variability="discrete"),
    )

    def _initial_state(self):
        self.count = 0

    def _advance(self, t, h):
        if self.on:
            self.count += 1

    def _compute_outputs(self):
        return {"y": self.a if self.on else self.b, "count": self.count}

    def _discrete_state(self):
        return {"count": self.count}

    def _set_discrete_state(self, state):
        self.count = int(state["count"])


class Relay(_Example):
    """A hysteresis relay driving an integrator: the smallest hybrid model, with a switch indicator.

    ``drive`` = +rate while rising, -rate while falling; rising ends where the monitored signal x reaches
    ``high``, falling where it reaches ``low``. Like the clutch, it takes its decision at the start of each
    step from the input it holds, and says how far it is from the next one: ``switch_indicator`` = high - x
    while rising, x - low while falling (positive while no switch is due).
    """

    name = "relay"
    model_name = "TraverseExampleRelay"
    description = "Hysteresis relay with a switch indicator"
    INPUTS = (Var("x", "Real", "input", "1", "Monitored signal", 0.0),)
    # the inputs' values, set by name (set_input); declared here for the type checker
    x: float
    OUTPUTS = (
        Var("drive", "Real", "output", "1", "+rate while rising, -rate while falling (the integrator scales it)"),
        Var("rising", "Boolean", "output", None, "True while rising", variability="discrete"),
        Var("switch_indicator", "Real", "output", "1", "high - x rising, x - low falling", depends=("x",)),
    )
    EXTRA_PARAMETERS = (
        _param("high", "1", "Rising ends at this x", 1.0),
        _param("low", "1", "Falling ends at this x", 0.0),
        _param("rate", "1", "Drive magnitude", 1.0),
    )

    def _configure(self, values):
        self.high, self.low, self.rate = float(values["high"]), float(values["low"]), float(values["rate"])

    def _initial_state(self):
        self.rising = True

    def _advance(self, t, h):
        if self.rising and self.x >= self.high:
            self.rising = False
        elif not self.rising and self.x <= self.low:
            self.rising = True

    def _compute_outputs(self):
        indicator = self.high - self.x if self.rising else self.x - self.low
        return {"drive": self.rate if self.rising else -self.rate, "rising": self.rising, "switch_indicator": indicator}

    def _discrete_state(self):
        return {"rising": self.rising}

    def _set_discrete_state(self, state):
        self.rising = bool(state["rising"])


class MassSpringDamper(_Example):
    """A mass on a spring and damper to ground, pushed by an external force: m x'' = F - c x - d x'."""

    name = "mass"
    model_name = "TraverseExampleMassSpringDamper"
    description = "Mass with spring and damper to ground, force input, position and velocity outputs"
    N_STATES = 2
    DEFAULT_MAX_STEP = 1e-2
    INPUTS = (Var("F", "Real", "input", "N", "External force on the mass", 0.0),)
    # the inputs' values, set by name (set_input); declared here for the type checker
    F: float
    OUTPUTS = (
        Var("x", "Real", "output", "m", "Position"),
        Var("v", "Real", "output", "m/s", "Velocity"),
        Var("a", "Real", "output", "m/s2", "Acceleration (reacts to the force at once)", depends=("F",)),
    )
    EXTRA_PARAMETERS = (
        _param("m", "kg", "Mass", 1.0),
        _param("c", "N/m", "Stiffness of the spring to ground", 1.0),
        _param("d", "N.s/m", "Damping of the damper to ground", 0.0),
        _param("initial.x", "m", "Position at the start time", 0.0, "fixed"),
        _param("initial.v", "m/s", "Velocity at the start time", 0.0, "fixed"),
    )

    def _configure(self, values):
        self.m, self.c, self.d = float(values["m"]), float(values["c"]), float(values["d"])

    def _initial_state(self):
        self.states[:] = [float(self.parameter_values["initial.x"]), float(self.parameter_values["initial.v"])]

    def _acceleration(self, x, v):
        return (self.F - self.c * x - self.d * v) / self.m

    def _derivatives(self, x, dx):
        dx[0] = x[1]
        dx[1] = self._acceleration(x[0], x[1])

    def _compute_outputs(self):
        x, v = self.states
        return {"x": x, "v": v, "a": self._acceleration(x, v)}


class SpringDamper(_Example):
    """A massless spring-damper between two bodies: the force it exerts on each, from their motion."""

    name = "coupling"
    model_name = "TraverseExampleSpringDamper"
    description = "Spring-damper between two bodies: positions and velocities in, forces out"
    _MOTION = ("x1", "v1", "x2", "v2")
    INPUTS = (
        Var("x1", "Real", "input", "m", "Position of body 1", 0.0),
        Var("v1", "Real", "input", "m/s", "Velocity of body 1", 0.0),
        Var("x2", "Real", "input", "m", "Position of body 2", 0.0),
        Var("v2", "Real", "input", "m/s", "Velocity of body 2", 0.0),
    )
    # the inputs' values, set by name (set_input); declared here for the type checker
    x1: float
    v1: float
    x2: float
    v2: float
    OUTPUTS = (
        Var("F1", "Real", "output", "N", "Force on body 1: c (x2 - x1) + d (v2 - v1)", depends=_MOTION),
        Var("F2", "Real", "output", "N", "Force on body 2: -F1", depends=_MOTION),
    )
    EXTRA_PARAMETERS = (
        _param("c", "N/m", "Stiffness", 1.0),
        _param("d", "N.s/m", "Damping", 0.0),
    )

    def _configure(self, values):
        self.c, self.d = float(values["c"]), float(values["d"])

    def _compute_outputs(self):
        f = self.c * (self.x2 - self.x1) + self.d * (self.v2 - self.v1)
        return {"F1": f, "F2": -f}


class RpmSource(_Example):
    """A constant shaft speed in rpm (tunable)."""

    name = "rpm_source"
    model_name = "TraverseExampleRpmSource"
    description = "Shaft speed in rpm"
    OUTPUTS = (Var("speed", "Real", "output", "rpm", "Shaft speed"),)
    EXTRA_PARAMETERS = (_param("value", "rpm", "Shaft speed", 60.0),)

    def _configure(self, values):
        self.value = float(values["value"])

    def _compute_outputs(self):
        return {"speed": self.value}


class Shaft(_Example):
    """A shaft driven at a speed in rad/s: its angle is the integral; it reports the speed it was given."""

    name = "shaft"
    model_name = "TraverseExampleShaft"
    description = "Shaft angle from an angular speed input in rad/s"
    N_STATES = 1
    DEFAULT_MAX_STEP = 1e3
    INPUTS = (Var("speed", "Real", "input", "rad/s", "Angular speed", 0.0),)
    # the inputs' values, set by name (set_input); declared here for the type checker
    speed: float
    OUTPUTS = (
        Var("angle", "Real", "output", "rad", "Shaft angle"),
        Var("speed_seen", "Real", "output", "rad/s", "The speed input as received", depends=("speed",)),
    )

    def _derivatives(self, x, dx):
        dx[0] = self.speed

    def _compute_outputs(self):
        return {"angle": self.states[0], "speed_seen": self.speed}


class Faulty(_Example):
    """y = t until ``fail_time``; then, by ``mode``: 1 the step fails (the FMU reports an error), 2 y is NaN."""

    name = "faulty"
    model_name = "TraverseExampleFaulty"
    description = "y = t, failing from fail_time on (mode 1: the step raises, mode 2: the output is NaN)"
    MODES = {1: "raise", 2: "nan"}
    OUTPUTS = (Var("y", "Real", "output", "1", "Time, or NaN once failed in mode 2"),)
    EXTRA_PARAMETERS = (
        _param("fail_time", "s", "Time from which the model fails", 0.5),
        _param("mode", None, "Failure: 1 the step raises, 2 the output is NaN", 1, "fixed", "Integer"),
    )

    def _configure(self, values):
        self.fail_time = float(values["fail_time"])
        self.mode = int(values["mode"])
        if self.mode not in self.MODES:
            raise ValueError(f"{self.model_name}: mode must be one of {sorted(self.MODES)}, got {self.mode}")

    def _advance(self, t, h):
        if self.mode == 1 and t + h > self.fail_time:
            raise RuntimeError(
                f"deliberate failure: the step to t = {t + h:g} s passes fail_time = {self.fail_time:g} s"
            )

    def _compute_outputs(self):
        if self.mode == 2 and self.time >= self.fail_time:
            return {"y": math.nan}
        return {"y": self.time}


EXAMPLE_MODELS: dict[str, type[ComponentModel]] = {
    "example_gain": Gain,
    "example_integrator": Integrator,
    "example_lag": FirstOrderLag,
    "example_ramp": Ramp,
    "example_switch": Switch,
    "example_relay": Relay,
    "example_mass": MassSpringDamper,
    "example_coupling": SpringDamper,
    "example_rpm_source": RpmSource,
    "example_shaft": Shaft,
    "example_faulty": Faulty,
}


def build_examples(fmu_dir: str | Path, keys=None) -> dict[str, Path]:
    """Build the example FMUs (all, or those of ``keys``) into ``fmu_dir``: key -> FMU path."""
    from .fmu.build import FmuSpec, build_fmu  # the build needs pythonfmu; the models themselves do not

    chosen = EXAMPLE_MODELS if keys is None else {k: EXAMPLE_MODELS[k] for k in keys}
    return {key: build_fmu(FmuSpec(key, cls, cls.name), fmu_dir) for key, cls in chosen.items()}
