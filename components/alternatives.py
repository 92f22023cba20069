"""Alternative component models: one per slot beside the paper's, each its own FMU (``traverse build``).

Physics first (plain Python, standard library only: the FMUs run on the host's standard library alone),
then the co-simulation model classes around them, exactly as ``engine.py`` + ``models.EngineModel`` do.

* :class:`MonotoneCubic` / :class:`TableEngine` / :class:`TableEngineModel` (slot ``engine``, FMU
  ``engine_table``): the MT865 full-load torque table of the parameter file (``engine.torque_table_rpm``,
  ``engine.torque_table_Nm``, from the SPT code) interpolated with a monotone piecewise cubic Hermite
  interpolant (PCHIP), scaled by the throttle and by the paper's governor taper (eq. 37)::

      tau_e = Pi * T_full(Omega) * tanh(max(0, Omega_gov - omega) / chi)

  with the shaft of eq. 40 and the stick rule of eq. 41, as the paper's engine. Its FMU declares the engine
  speeds in rpm (output ``speed``, input ``transmission_input_speed``, parameter ``initial.speed``): the
  connections to the clutch and steering convert them to rad/s from the FMUs' UnitDefinitions.
* :class:`TanhClutchTransmission` / :class:`TanhClutchTransmissionModel` (slot ``clutch_transmission``, FMU
  ``clutch_tanh``): a wet clutch that always slips by the tanh law of eq. 46 (no stick state, so no eq. 47
  and no events) before the paper's 16-speed power shift with the shift deviation of
  ``clutch_transmission.py``.
* :class:`RigidFormationFollower` / :class:`RigidFollowerModel` (slot ``controller``, role ``follower``, FMU
  ``follower_rigid``), in ``rigid_follower.py``: the rectangular formation of the
  paper's Fig. 9(a): the follower tracks the point D_long behind and D_lat beside the leader in the
  leader's frame, with the paper follower's inputs, outputs and PI loops. Its steering angle output is in
  rad (deg on the steering input).

Why the tanh clutch needs a smaller communication step than 1 ms: slipping, the clutch couples the engine
(J_e = 15 kg m^2) to the transmission input shaft, whose inertia is the two drivers reflected through
g_GR g_FD (2 J_S / (g_GR g_FD)^2 = 0.35 kg m^2 in gear 12), with the conductance
Gamma tau_f,max,d / lambda = 1800 N m s/rad. That pole is at about -5000 1/s (0.2 ms). Across FMUs the
clutch torque is held for a whole communication step, so an explicit coupling is stable only for steps
below about 0.35 ms: at 1 ms the clutch torque flips between two values every step (a period-2 limit
cycle bounded by the tanh). The paper's stick/slip clutch avoids this by locking. Run scenarios with
``clutch_tanh`` at ``simulation.step = 2.5e-4`` or less.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Mapping, Sequence
from typing import Any

from .clutch_transmission import ClutchTransmission
from .control_law import _param, _param_float
from .engine import RPM, EngineShaft
from .errors import InputRangeError, ParameterError
from .models import ComponentModel, Var, _real_in, _real_out

__all__ = [
    "MonotoneCubic",
    "TableEngine",
    "TableEngineModel",
    "TanhClutchTransmission",
    "TanhClutchTransmissionModel",
]


# ------------------------------------------------------------------------------------------------------
# monotone interpolation


def _sign(v: float) -> int:
    return (v > 0) - (v < 0)


class MonotoneCubic:
    """Monotone piecewise cubic Hermite interpolant (PCHIP) through (x_i, y_i), x strictly increasing.

    Node slopes as in Fritsch and Carlson (1980) / Fritsch and Butland (1984), the rule of Matlab's
    ``pchip`` and scipy's ``PchipInterpolator``: zero where the secant slopes delta_{k-1}, delta_k change
    sign or either is zero (a local extremum or a flat piece stays flat), otherwise the weighted harmonic mean

        1/d_k = (w1/delta_{k-1} + w2/delta_k) / (w1 + w2),  w1 = 2 h_k + h_{k-1},  w2 = h_k + 2 h_{k-1};

    end slopes by the one-sided three-point formula, set to 0 if its sign differs from delta's and limited
    to 3 delta where the data turn. These slopes keep the interpolant monotone on every interval where the
    data are, and inside [min(y_i, y_i+1), max(y_i, y_i+1)]. Two nodes give the straight line.
    Outside [x_0, x_n] the end values are held (a table says nothing beyond its range).
    """

    def __init__(self, x: Sequence[float], y: Sequence[float], name: str = "table"):
        xs = [float(v) for v in x]
        ys = [float(v) for v in y]
        if len(xs) != len(ys) or len(xs) < 2:
            raise ParameterError(
                f"{name}: needs at least two (x, y) nodes of equal count, got {len(xs)} x and {len(ys)} y values"
            )
        if not all(math.isfinite(v) for v in xs + ys):
            raise ParameterError(f"{name}: nodes must be finite numbers")
        if any(b <= a for a, b in zip(xs, xs[1:])):
            raise ParameterError(f"{name}: x must be strictly increasing, got {xs}")
        n = len(xs)
        h = [xs[i + 1] - xs[i] for i in range(n - 1)]
        m = [(ys[i + 1] - ys[i]) / h[i] for i in range(n - 1)]
        if n == 2:
            d = [m[0], m[0]]
        else:
            d = [0.0] * n
            for k in range(1, n - 1):
                if _sign(m[k - 1]) != _sign(m[k]) or m[k - 1] == 0.0 or m[k] == 0.0:
                    d[k] = 0.0
                else:
                    w1, w2 = 2.0 * h[k] + h[k - 1], h[k] + 2.0 * h[k - 1]
                    d[k] = (w1 + w2) / (w1 / m[k - 1] + w2 / m[k])
            d[0] = self._edge(h[0], h[1], m[0], m[1])
            d[-1] = self._edge(h[-1], h[-2], m[-1], m[-2])
        self.x, self.y, self.slopes, self._h = xs, ys, d, h

    @staticmethod
    def _edge(h0: float, h1: float, m0: float, m1: float) -> float:
        d = ((2.0 * h0 + h1) * m0 - h0 * m1) / (h0 + h1)
        if _sign(d) != _sign(m0):
            return 0.0
        if _sign(m0) != _sign(m1) and abs(d) > 3.0 * abs(m0):
            return 3.0 * m0
        return d

    def __call__(self, v: float) -> float:
        x = self.x
        if v <= x[0]:
            return self.y[0]
        if v >= x[-1]:
            return self.y[-1]
        i = bisect_right(x, v) - 1
        h = self._h[i]
        t = (v - x[i]) / h
        t2 = t * t
        t3 = t2 * t
        return (
            (2.0 * t3 - 3.0 * t2 + 1.0) * self.y[i]
            + (t3 - 2.0 * t2 + t) * h * self.slopes[i]
            + (3.0 * t2 - 2.0 * t3) * self.y[i + 1]
            + (t3 - t2) * h * self.slopes[i + 1]
        )


# ------------------------------------------------------------------------------------------------------
# table engine


class TableEngine(EngineShaft):  # the shaft of eq. 40 and the throttle clamp are the paper engine's
    """MT865 engine from its full-load torque table; one state, the shaft speed omega_e [rad/s].

    Parameters ([engine]): torque_table_rpm [rpm], torque_table_Nm [N.m] (full load at each speed; the table
    is interpolated in rpm, as tabulated), Omega_gov_rpm [rpm] and chi [rad/s] (governor taper, eq. 37 with
    max(0, .) as for the paper's engine), J_e [kg m^2], zeta_e [N m s/rad] (eq. 40).
    """

    def __init__(self, params: Mapping[str, Any]):
        speeds = _param(params, "engine", "torque_table_rpm")
        torques = _param(params, "engine", "torque_table_Nm")
        if not isinstance(speeds, Sequence) or not isinstance(torques, Sequence):
            raise ParameterError("engine.torque_table_rpm, engine.torque_table_Nm: expected lists of numbers")
        if any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in list(speeds) + list(torques)):
            raise ParameterError("engine.torque_table_rpm, engine.torque_table_Nm: expected lists of numbers")
        if any(v < 0 for v in torques):
            raise ParameterError(f"engine.torque_table_Nm: full-load torques must be >= 0, got {list(torques)}")
        self.full_load = MonotoneCubic(speeds, torques, "engine.torque_table_rpm/torque_table_Nm")
        self.Omega_gov = _param_float(params, "engine", "Omega_gov_rpm", positive=True) * RPM
        self.chi = _param_float(params, "engine", "chi", positive=True)
        self.J_e = _param_float(params, "engine", "J_e", positive=True)
        self.zeta_e = _param_float(params, "engine", "zeta_e")

    def full_load_torque(self, omega: float) -> float:
        """Table torque [N.m] at omega [rad/s] (interpolated in rpm)."""
        return self.full_load(omega / RPM)

    def torque(self, omega: float, throttle: float) -> float:
        """tau_e [N.m] = throttle * T_full(omega) * governor taper."""
        return throttle * self.full_load(omega / RPM) * math.tanh(max(0.0, self.Omega_gov - omega) / self.chi)


class TableEngineModel(ComponentModel):
    """Full-load torque-table engine (slot engine); speeds in rpm at the FMU interface, rad/s inside."""

    name = "engine"
    model_name = "TraverseTableEngine"
    description = (
        "MT865 diesel engine from its full-load torque table (monotone cubic interpolation), throttle "
        "scaling and governor taper (Cook et al. 2017 eqs. 37, 40-41); engine speeds in rpm"
    )
    N_STATES = 1
    _LOCK = ("clutch_locked", "transmission_input_speed")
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
        _real_in("transmission_input_speed", "rpm", "Transmission input shaft speed (followed while locked)"),
    )
    # the inputs' values, set by name (set_input); declared here for the type checker
    throttle: float
    clutch_torque: float
    pump_torque: float
    clutch_locked: bool
    transmission_input_speed: float
    OUTPUTS = (
        _real_out("speed", "rpm", "Engine shaft speed Omega", _LOCK, min=0.0, max=600.0 / RPM),
        _real_out("speed_rpm", "rpm", "Engine shaft speed Omega (the same value under the paper engine's name)", _LOCK),
        _real_out("torque", "N.m", "Engine torque tau_e = Pi T_full(Omega) taper (eq. 37)", ("throttle",) + _LOCK),
        _real_out("power", "W", "Engine power tau_e omega_e", ("throttle",) + _LOCK),
        _real_out("full_load_torque", "N.m", "Full-load table torque T_full(Omega) at the current speed", _LOCK),
    )
    EXTRA_PARAMETERS = (
        Var("initial.speed", "Real", "parameter", "rpm", "Engine speed at the start time", 2196.0, variability="fixed"),
    )

    def _build_physics(self, params):
        self.engine = TableEngine(params)

    def _initial_state(self):
        self.states[0] = float(self.parameter_values["initial.speed"]) * RPM

    def _speed(self) -> float:
        return self.transmission_input_speed * RPM if self.clutch_locked else self.states[0]

    def _compute_outputs(self):
        w = self._speed()
        e = self.engine
        full = e.full_load_torque(w)
        tau = e.torque(w, e.check_throttle(self.throttle))
        return {"speed": w / RPM, "speed_rpm": w / RPM, "torque": tau, "power": tau * w, "full_load_torque": full}

    def _derivatives(self, x, dx):
        e = self.engine
        dx[0] = e.acceleration(x[0], e.torque(x[0], self._throttle), self.clutch_torque, self.pump_torque)

    def _advance(self, t, h):
        if self.clutch_locked:
            self.states[0] = self.transmission_input_speed * RPM  # slaved to the shaft (eq. 41)
            return
        self._throttle = self.engine.check_throttle(self.throttle)
        self.integrate(h)


# ------------------------------------------------------------------------------------------------------
# tanh clutch


class TanhClutchTransmission:
    """Always-slipping wet clutch (eq. 46) and the 16-speed power shift with shift torque deviation.

    tau_c = Gamma tau_f,max,d tanh((omega_e - omega_t,in) / lambda) is the transmission input torque at all
    times; omega_t,in = g_GR 1/2 g_FD (omega_L + omega_R); tau_t,out = g_GR tau_c + d; a shift from g_old to
    g_new adds (g_old - g_new) tau_c to d, which decays as d' = -d / delta_t (see clutch_transmission.py).

    Parameters: [clutch] tau_f_max_d [N.m], lambda [rad/s]; [transmission] gear_ratios, g_FD, delta_t [s].
    """

    def __init__(self, params: Mapping[str, Any]):
        self.tau_fd_max = _param_float(params, "clutch", "tau_f_max_d", positive=True)
        self.lam = _param_float(params, "clutch", "lambda", positive=True)
        ratios = _param(params, "transmission", "gear_ratios")
        if not isinstance(ratios, Sequence) or not ratios:
            raise ParameterError("transmission.gear_ratios: expected a non-empty list")
        self.ratios = [float(g) for g in ratios]
        self.g_FD = _param_float(params, "transmission", "g_FD", positive=True)
        self.delta_t = _param_float(params, "transmission", "delta_t", positive=True)
        self.gear = 1

    def check_gear(self, gear_command) -> int:
        g = int(round(gear_command)) if math.isfinite(gear_command) else 0
        if not 1 <= g <= len(self.ratios) or g != gear_command:
            raise InputRangeError(
                f"clutch_transmission input 'gear_command' = {gear_command!r}; expected an integer "
                f"1..{len(self.ratios)}"
            )
        return g

    check_clutch_command = staticmethod(ClutchTransmission.check_clutch_command)

    def input_speed(self, omega_L: float, omega_R: float) -> float:
        return self.ratios[self.gear - 1] * 0.5 * self.g_FD * (omega_L + omega_R)

    def clutch_torque(self, omega_e: float, omega_in: float, gamma: float) -> float:
        return gamma * self.tau_fd_max * math.tanh((omega_e - omega_in) / self.lam)

    def output_torque(self, tau_in: float, d: float) -> float:
        return self.ratios[self.gear - 1] * tau_in + d

    def shift(self, gear_command, tau_in: float, d: float) -> float:
        new = self.check_gear(gear_command)
        if new != self.gear:
            d += (self.ratios[self.gear - 1] - self.ratios[new - 1]) * tau_in
            self.gear = new
        return d


class TanhClutchTransmissionModel(ComponentModel):
    """Tanh-only wet clutch and power shift (slot clutch_transmission): no stick state, no events."""

    name = "clutch_transmission"
    model_name = "TraverseTanhClutchTransmission"
    description = (
        "Wet clutch slipping by the tanh law throughout (no stick state) and 16-speed power-shift "
        "transmission (Cook et al. 2017 eqs. 42-46, 52-55)"
    )
    N_STATES = 0  # d decays exactly: d(t + h) = d(t) exp(-h / delta_t)
    _SPEEDS = ("sprocket_speed_left", "sprocket_speed_right")
    _TORQUE_IN = ("engine_speed", "clutch_command") + _SPEEDS
    INPUTS = (
        _real_in("engine_speed", "rad/s", "Engine shaft speed omega_e", 230.0),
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
    )
    # the inputs' values, set by name (set_input); declared here for the type checker
    engine_speed: float
    gear_command: int
    clutch_command: float
    sprocket_speed_left: float
    sprocket_speed_right: float
    OUTPUTS = (
        _real_out(
            "clutch_torque",
            "N.m",
            "Clutch torque into the transmission tau_c = Gamma tau_f,max,d "
            "tanh((omega_e - omega_t,in)/lambda) (eq. 46)",
            _TORQUE_IN,
        ),
        _real_out("output_torque", "N.m", "Transmission output torque tau_t,out = g tau_c + d", _TORQUE_IN),
        Var("gear", "Integer", "output", None, "Engaged gear 1..16", variability="discrete", min=1, max=16),
        Var(
            "locked", "Boolean", "output", None, "Always false: this clutch has no stick state", variability="discrete"
        ),
        _real_out(
            "input_speed", "rad/s", "Transmission input speed omega_t,in = g 1/2 g_FD (omega_L + omega_R)", _SPEEDS
        ),
        _real_out("slip_speed", "rad/s", "Clutch slip speed omega_e - omega_t,in", ("engine_speed",) + _SPEEDS),
    )
    EXTRA_PARAMETERS = (
        Var("initial.gear", "Integer", "parameter", None, "Engaged gear at the start time", 9, variability="fixed"),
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
        self.ct = TanhClutchTransmission(params)
        if old is not None:  # a parameter changed after initialization: keep the engaged gear
            self.ct.gear = old.gear

    def _initial_state(self):
        self.ct.gear = self.ct.check_gear(self.parameter_values["initial.gear"])
        self.d = float(self.parameter_values["initial.shift_deviation"])

    def _quantities(self):
        ct = self.ct
        w_in = ct.input_speed(self.sprocket_speed_left, self.sprocket_speed_right)
        tau = ct.clutch_torque(self.engine_speed, w_in, ct.check_clutch_command(self.clutch_command))
        return w_in, tau

    def _compute_outputs(self):
        w_in, tau = self._quantities()
        return {
            "clutch_torque": tau,
            "output_torque": self.ct.output_torque(tau, self.d),
            "gear": self.ct.gear,
            "locked": False,
            "input_speed": w_in,
            "slip_speed": self.engine_speed - w_in,
        }

    def _advance(self, t, h):
        _, tau = self._quantities()
        self.d = self.ct.shift(self.gear_command, tau, self.d)
        self.d *= math.exp(-h / self.ct.delta_t)

    def _discrete_state(self):
        return {"gear": self.ct.gear, "d": self.d}

    def _set_discrete_state(self, state):
        self.ct.gear = int(state["gear"])
        self.d = float(state["d"])
