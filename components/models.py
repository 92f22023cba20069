"""Co-simulation component models: the physics classes behind a stepping interface, one per FMU.

The contract every model follows is :class:`~components.model_base.ComponentModel` (its module docstring);
its variables and parameter discovery are in :mod:`components.model_variables`, its integrators in
:mod:`components.integrators`. Here: the plant models (engine, clutch-transmission, steering, body);
the controller models are in :mod:`components.controller_models`. Every name stays importable from here.
"""

from __future__ import annotations

import math

from .body import N_STATES as N_BODY
from .body import STATE_NAMES as BODY_STATE_NAMES
from .body import STATE_UNITS as BODY_STATE_UNITS
from .body import Body
from .clutch_transmission import ClutchTransmission
from .controller_models import FollowerModel, LeaderDriverModel, _SampledController, format_table, parse_table
from .engine import RPM, Engine
from .model_base import ComponentModel
from .model_variables import (
    VERSION,
    Var,
    _param_var,
    _real_in,
    _real_out,
    flatten,
    parameter_descriptions,
    unflatten,
    used_parameters,
)
from .steering import Steering

__all__ = [
    "VERSION",
    "BodyModel",
    "ClutchTransmissionModel",
    "ComponentModel",
    "EngineModel",
    "FollowerModel",
    "LeaderDriverModel",
    "SteeringModel",
    "Var",
    "flatten",
    "format_table",
    "parameter_descriptions",
    "parse_table",
    "unflatten",
    "used_parameters",
    "_SampledController",
    "_param_var",
    "_real_in",
    "_real_out",
]


# ------------------------------------------------------------------------------------------------------
# engine


class EngineModel(ComponentModel):
    """Paper's polynomial diesel engine (eqs. 34-37, 40); see components/engine.py."""

    name = "engine"
    model_name = "TraverseEngine"
    description = "MT865 diesel engine: polynomial torque demand with governor taper (Cook et al. 2017, eqs. 34-37, 40)"
    N_STATES = 1
    INPUTS = (
        _real_in(
            "throttle",
            "1",
            "Throttle command Pi in [0, 1] (an FMU step with a value outside is refused)",
            0.0,
            min=0.0,
            max=1.0,
        ),
        _real_in("clutch_torque", "N.m", "Torque the clutch takes from the engine shaft (slip state)"),
        _real_in("pump_torque", "N.m", "Steering pump load reflected to the engine shaft, g_P tau_P"),
        Var(
            "clutch_locked",
            "Boolean",
            "input",
            None,
            "True while the clutch sticks: the engine speed is then the transmission input speed (eq. 41)",
            True,
        ),
        _real_in(
            "transmission_input_speed", "rad/s", "Transmission input shaft speed omega_t,in (followed while locked)"
        ),
    )
    # the inputs' values, set by name (set_input); declared here for the type checker
    throttle: float
    clutch_torque: float
    pump_torque: float
    clutch_locked: bool
    transmission_input_speed: float
    _LOCK = ("clutch_locked", "transmission_input_speed")
    OUTPUTS = (
        # a shaft does not turn backwards, and 600 rad/s (5730 rpm) is 2.5 times the governor cut-off
        _real_out("speed", "rad/s", "Engine shaft speed omega_e", _LOCK, min=0.0, max=600.0),
        _real_out("speed_rpm", "rpm", "Engine shaft speed Omega", _LOCK, min=0.0, max=600.0 / RPM),
        _real_out("torque", "N.m", "Engine torque tau_e after the governor taper (eqs. 36-37)", ("throttle",) + _LOCK),
        _real_out("power", "W", "Engine power tau_e omega_e", ("throttle",) + _LOCK),
    )
    EXTRA_PARAMETERS = (
        Var(
            "initial.speed", "Real", "parameter", "rad/s", "Engine speed at the start time", 230.0, variability="fixed"
        ),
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
    description = (
        "Wet clutch with stick/slip states and 16-speed power-shift transmission "
        "(Cook et al. 2017, Table 1, eqs. 38-55)"
    )
    N_STATES = 0  # the shift deviation decays exactly: d(t + h) = d(t) exp(-h / delta_t)
    _SPEEDS = ("sprocket_speed_left", "sprocket_speed_right")
    _TORQUE_IN = ("engine_speed", "engine_torque", "pump_torque", "clutch_command") + _SPEEDS
    INPUTS = (
        _real_in("engine_speed", "rad/s", "Engine shaft speed omega_e", 230.0),
        _real_in("engine_torque", "N.m", "Engine torque tau_e"),
        _real_in("pump_torque", "N.m", "Steering pump load at the engine shaft (eq. 49 when locked)"),
        Var(
            "gear_command", "Integer", "input", None, "Commanded gear 1..16 (shifts at the next step)", 9, min=1, max=16
        ),
        _real_in(
            "clutch_command",
            "1",
            "Clutch engagement Gamma in [0, 1] (an FMU step with a value outside is refused)",
            1.0,
            min=0.0,
            max=1.0,
        ),
        _real_in("sprocket_speed_left", "rad/s", "Left driver speed omega_L"),
        _real_in("sprocket_speed_right", "rad/s", "Right driver speed omega_R"),
        _real_in("traction_force_left", "N", "Left track traction F_L (load torque of eq. 45)"),
        _real_in("traction_force_right", "N", "Right track traction F_R (load torque of eq. 45)"),
    )
    # the inputs' values, set by name (set_input); declared here for the type checker
    engine_speed: float
    engine_torque: float
    pump_torque: float
    gear_command: int
    clutch_command: float
    sprocket_speed_left: float
    sprocket_speed_right: float
    traction_force_left: float
    traction_force_right: float
    OUTPUTS = (
        _real_out(
            "clutch_torque",
            "N.m",
            "Torque into the transmission tau_t,in (eq. 46/48 slipping, eq. 49 locked)",
            _TORQUE_IN,
        ),
        _real_out("output_torque", "N.m", "Transmission output torque tau_t,out = g tau_t,in + d", _TORQUE_IN),
        Var("gear", "Integer", "output", None, "Engaged gear 1..16", variability="discrete", min=1, max=16),
        Var("locked", "Boolean", "output", None, "True while the clutch sticks", variability="discrete"),
        _real_out(
            "input_speed", "rad/s", "Transmission input speed omega_t,in = g 1/2 g_FD (omega_L + omega_R)", _SPEEDS
        ),
        _real_out(
            "lock_torque",
            "N.m",
            "Torque a locked clutch must carry, eq. 47 (stick -> slip above Gamma tau_f,max,s)",
            ("engine_speed", "engine_torque", "pump_torque", "traction_force_left", "traction_force_right"),
        ),
        _real_out(
            "switch_indicator",
            "1",
            "Distance to the next stick/slip transition, scaled by its threshold: positive while none is due, "
            "negative once it is (taken at the next step); a master resolves its fall through zero",
            _TORQUE_IN + ("traction_force_left", "traction_force_right"),
        ),
    )
    EXTRA_PARAMETERS = (
        Var("initial.gear", "Integer", "parameter", None, "Engaged gear at the start time", 9, variability="fixed"),
        Var(
            "initial.locked",
            "Boolean",
            "parameter",
            None,
            "Clutch sticking at the start time",
            True,
            variability="fixed",
        ),
        Var(
            "initial.shift_deviation",
            "Real",
            "parameter",
            "N.m",
            "Shift torque deviation d at the start time",
            0.0,
            variability="fixed",
        ),
    )

    def _build_physics(self, params):
        old = getattr(self, "ct", None)
        self.ct = ClutchTransmission(params)
        if old is not None:  # a parameter changed after initialization: keep gear and clutch state
            self.ct.set_state(old.get_state())

    def _initial_state(self):
        pv = self.parameter_values
        self.ct.set_state(
            {
                "gear": self.ct.check_gear(pv["initial.gear"]),
                "locked": bool(pv["initial.locked"]) and self.ct.model == "stick_slip",
                "armed": False,
            }
        )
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
        tau47 = ct.lock_torque(
            self.engine_torque, self.pump_torque, self.engine_speed, self.traction_force_left, self.traction_force_right
        )
        return {
            "clutch_torque": tau_in,
            "output_torque": ct.output_torque(tau_in, self.d),
            "gear": ct.gear,
            "locked": ct.locked,
            "input_speed": w_in,
            "lock_torque": tau47,
            "switch_indicator": ct.switch_indicator(self.engine_speed - w_in, tau47, gamma),
        }

    def _advance(self, t, h):
        ct = self.ct
        gamma, w_in, tau_in = self._quantities()
        self.d = ct.shift(self.gear_command, tau_in, self.d)
        tau47 = ct.lock_torque(
            self.engine_torque, self.pump_torque, self.engine_speed, self.traction_force_left, self.traction_force_right
        )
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
    # the inputs' values, set by name (set_input); declared here for the type checker
    steering_angle: float
    engine_speed: float
    transmission_torque: float
    sprocket_speed_left: float
    sprocket_speed_right: float
    OUTPUTS = (
        _real_out("pump_torque", "N.m", "Pump load on the engine shaft g_P tau_P = g_P D_P P_h", ("steering_angle",)),
        _real_out(
            "sprocket_torque_left",
            "N.m",
            "Left driver torque tau_L = 1/2 g_FD tau_t,out - f g_ST tau_M",
            ("transmission_torque",),
        ),
        _real_out(
            "sprocket_torque_right",
            "N.m",
            "Right driver torque tau_R = 1/2 g_FD tau_t,out + f g_ST tau_M",
            ("transmission_torque",),
        ),
        # 100 MPa: twice what any hydraulic hose is rated for; beyond it the integration has diverged
        _real_out("pressure", "Pa", "Hose pressure P_h", min=-1e8, max=1e8),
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
        return {
            "pump_torque": s.pump_torque(D_P, self.states[0]),
            "sprocket_torque_left": tau_L,
            "sprocket_torque_right": tau_R,
            "pressure": self.states[0],
        }

    def _derivatives(self, x, dx):
        dx[0] = self.steering.pressure_rate(
            self._D_P, self.engine_speed, self.sprocket_speed_left, self.sprocket_speed_right
        )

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

# Declared ranges (FMI min/max) a physical run never reaches, so that a master or tool sees a diverged one:
# a slip ratio lies in [-2, 2] by its definition (terramechanics.slip); a tractor faster than 30 m/s
# (108 km/h; an MT865 tops out near 11 m/s), drivers faster than 100 rad/s or a yaw rate above 10 rad/s
# are an integration gone wrong, not a vehicle.
_BODY_BOUNDS = {
    "vx": (-30.0, 30.0),
    "vy": (-30.0, 30.0),
    "speed": (0.0, 30.0),
    "yaw_rate": (-10.0, 10.0),
    "sprocket_speed_left": (-100.0, 100.0),
    "sprocket_speed_right": (-100.0, 100.0),
    "slip_left": (-2.0, 2.0),
    "slip_right": (-2.0, 2.0),
}


class BodyModel(ComponentModel):
    """Tractor-drawbar-sled body on snow, 12 states (eq. 20, Appendix A); see components/body.py."""

    name = "body"
    model_name = "TraverseBody"
    description = (
        "Tractor, drawbar and sled on snow: 7-DOF Lagrange model with Bekker-Wong track forces "
        "and sled resistance (Cook et al. 2017, sections 2.2-2.3, Appendix A)"
    )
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
    # the inputs' values, set by name (set_input); declared here for the type checker
    sprocket_torque_left: float
    sprocket_torque_right: float
    OUTPUTS = tuple(
        _real_out(n, u, d, **dict(zip(("min", "max"), _BODY_BOUNDS.get(n, ()), strict=False)))
        for n, u, d in _BODY_OUTPUTS
    )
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
            "x": x[0],
            "y": x[1],
            "heading": x[2],
            "vx": x[5],
            "vy": x[6],
            "speed": math.hypot(x[5], x[6]),
            "yaw_rate": x[7],
            "drawbar_angle": x[3],
            "sled_angle": x[4],
            "sprocket_speed_left": x[10],
            "sprocket_speed_right": x[11],
            "slip_left": b.slip_left,
            "slip_right": b.slip_right,
            "sinkage": b.terrain.sinkage,
            "traction_force_left": b.F_L,
            "traction_force_right": b.F_R,
        }

    def _derivatives(self, x, dx):
        b = self.body
        b.forces(x)
        b.derivatives(x, self.sprocket_torque_left, self.sprocket_torque_right, dx)

    def _first_stage(self, x, dx):
        self.body.rates(x, self.sprocket_torque_left, self.sprocket_torque_right, dx)

    def _stiff_columns(self, x, gdt, f0, work):
        if not self.body.VELOCITY_STATES.issuperset(self.STIFF_STATES):  # a subclass's other choice
            return super()._stiff_columns(x, gdt, f0, work)
        return self.body.stiff_columns(
            x, self.sprocket_torque_left, self.sprocket_torque_right, f0, self.STIFF_STATES, gdt
        )
