"""What the convoy's controllers share: the Tustin PI (eqs. 70-74, 79), angle wrapping, parameter and
state helpers, and the controllers' output type (paper sections 3 and 4)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

from .errors import InputRangeError, ParameterError

_TWO_PI = 2.0 * math.pi

# Absolute tolerance (s) for comparing a sample time with a schedule or switch time. Sample times
# built by float accumulation (0.1 added 200 times) land a few ulp either side of 20 s; both must
# count as the switch. 1e-6 s is far below the 0.1 s sample period, so no real sample is misplaced.
SCHEDULE_TIME_TOL = 1e-6


class ControlOutput(NamedTuple):
    """Commands of one tractor for one sample period (held constant by the zero-order hold).

    throttle            -- Pi, engine throttle command, 1 (fraction of full throttle, 0..1)
    gear_command        -- g_GR selection, 1-based gear number of the 16-speed transmission
    steering_angle_deg  -- alpha, driver steering angle in deg, saturated at +-alpha_max (positive = left)
    clutch_command      -- Gamma, clutch engagement command, 1 (1 = fully engaged)
    """

    throttle: float
    gear_command: int
    steering_angle_deg: float
    clutch_command: float


class TustinCoefficients(NamedTuple):
    """Difference-equation coefficients a0 u[k] + a1 u[k-1] = b0 e[k] + b1 e[k-1]."""

    a0: float
    a1: float
    b0: float
    b1: float


# ----------------------------------------------------------------------------------------------
# helpers


def _finite_or_none(value: Any) -> float | None:
    try:
        v = float(value)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def _finite(value: Any, name: str) -> float:
    """``value`` as a float; InputRangeError naming the variable when it is not a finite number."""
    v = _finite_or_none(value)
    if v is None:
        raise InputRangeError(f"{name}: expected a finite number, got {value!r}")
    return v


def _param(params: Mapping[str, Any], section: str, key: str) -> Any:
    try:
        return params[section][key]
    except (KeyError, TypeError):
        raise ParameterError(f"parameters: missing [{section}] {key}") from None


def _param_float(params: Mapping[str, Any], section: str, key: str, *, positive: bool = False) -> float:
    value = _param(params, section, key)
    v = None if isinstance(value, bool) else _finite_or_none(value)
    if v is None:
        raise ParameterError(f"[{section}] {key}: expected a finite number, got {value!r}")
    if positive and v <= 0.0:
        raise ParameterError(f"[{section}] {key}: expected a positive number, got {value!r}")
    return v


def _throttle_limits(params: Mapping[str, Any]) -> tuple[float, float]:
    """[control] throttle_limits as (min, max), finite and in order."""
    limits = _param(params, "control", "throttle_limits")
    try:
        lo, hi = (float(v) for v in limits)
    except (TypeError, ValueError):
        raise ParameterError(f"[control] throttle_limits: expected [min, max], got {limits!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
        raise ParameterError(f"[control] throttle_limits: expected finite min <= max, got {limits!r}")
    return lo, hi


def _finite_values(owner: str, **values: Any) -> list[float]:
    """The ``values`` as floats, in their order; InputRangeError naming ``owner`` and the variable
    ("leader speed") when one is not a finite number."""
    return [_finite(v, f"{owner} {name}") for name, v in values.items()]


def _state_get(state: Mapping[str, Any], key: str, owner: str) -> Any:
    try:
        return state[key]
    except (KeyError, TypeError):
        raise InputRangeError(f"{owner}.set_state: state has no entry {key!r}") from None


def _gear(value: Any, n_gears: int, name: str) -> int:
    """A gear number given as int or integral float, checked against the gearbox."""
    g = _finite(value, name)
    if g != round(g) or not 1 <= g <= n_gears:
        raise InputRangeError(f"{name}: expected an integer gear in 1..{n_gears}, got {value!r}")
    return int(round(g))


def _n_gears(params: Mapping[str, Any]) -> int:
    ratios = _param(params, "transmission", "gear_ratios")
    if not isinstance(ratios, Sequence) or not ratios:
        raise ParameterError("[transmission] gear_ratios: expected a non-empty list")
    return len(ratios)


def wrap_angle(a: float) -> float:
    """Angle ``a`` (rad) wrapped to the half-open interval (-pi, pi]."""
    a = _finite(a, "angle")
    r = math.fmod(a + math.pi, _TWO_PI)
    if r <= 0.0:
        r += _TWO_PI
    w = r - math.pi
    # r a few ulp above 0 rounds r - pi onto -pi, which lies outside the interval; -pi == pi here.
    return math.pi if w <= -math.pi else w


# ----------------------------------------------------------------------------------------------
# PI controller


class TustinPI:
    """PI controller C(s) = Kp + Ki/s, Tustin-discretised at sample time Ts (eqs. 70-74, 77-79).

    Substituting s = (2/Ts)(1 - z^-1)/(1 + z^-1) (eq. 73) gives a0 = 1, a1 = -1,
    b0 = Kp + Ki Ts/2, b1 = -Kp + Ki Ts/2 and the difference equation

        u[k] = -a1/a0 u[k-1] + b0/a0 e[k] + b1/a0 e[k-1] = u[k-1] + b0 e[k] + b1 e[k-1].

    Eq. 74 prints the last coefficient as b1/b0; that is a typo for b1/a0 (eq. 79 has b1/a0, and it
    is what Matlab c2d(..., 'tustin') and scipy cont2discrete(..., 'bilinear') produce).

    Output limits (anti-windup): when ``u_min``/``u_max`` are given, u[k] is clamped and the CLAMPED
    value is what is stored as u[k-1]. The integrator therefore never winds up beyond the limit and
    the output leaves saturation as soon as the error changes sign. This is simple clamping, chosen
    over back-calculation because it needs no extra tuning gain and the paper specifies none. The
    limits are plain attributes; a caller may move them between steps (the follower does so to keep
    Pi_leader + u inside the throttle range).

    Inputs:  error e[k] (unit of the caller, e.g. deg for the heading loop, m/s for the speed loop).
    Outputs: u[k] (unit of the caller, e.g. deg steering angle, throttle fraction).
    Parameters: Kp (u/e), Ki (u/(e s)), Ts (s), u_min/u_max (u, None = unlimited).
    State: u_prev = u[k-1] (limited), e_prev = e[k-1]; both 0 after reset().
    """

    __slots__ = ("Kp", "Ki", "Ts", "u_min", "u_max", "_b0", "_b1", "u_prev", "e_prev", "u_unlimited")

    def __init__(self, Kp: float, Ki: float, Ts: float, *, u_min: float | None = None, u_max: float | None = None):
        self.Kp = _finite(Kp, "Kp")
        self.Ki = _finite(Ki, "Ki")
        self.Ts = _finite(Ts, "Ts")
        if self.Ts <= 0.0:
            raise InputRangeError(f"Ts: sample time must be positive, got {self.Ts!r}")
        self.u_min = None if u_min is None else _finite(u_min, "u_min")
        self.u_max = None if u_max is None else _finite(u_max, "u_max")
        if self.u_min is not None and self.u_max is not None and self.u_min > self.u_max:
            raise InputRangeError(f"u_min > u_max ({self.u_min!r} > {self.u_max!r})")
        self._b0 = self.Kp + 0.5 * self.Ki * self.Ts
        self._b1 = -self.Kp + 0.5 * self.Ki * self.Ts
        self.reset()

    @property
    def coefficients(self) -> TustinCoefficients:
        """(a0, a1, b0, b1) of a0 u[k] + a1 u[k-1] = b0 e[k] + b1 e[k-1]."""
        return TustinCoefficients(1.0, -1.0, self._b0, self._b1)

    def reset(self) -> None:
        """Zero the memories (controller output and error of the previous sample)."""
        self.u_prev = 0.0
        self.e_prev = 0.0
        # Output before clamping of the last step: tells a caller by how much the loop saturated.
        self.u_unlimited = 0.0

    def step(self, error: float) -> float:
        """Advance one sample with error e[k]; returns the (limited) output u[k]."""
        e = _finite(error, "error")
        u = self.u_prev + self._b0 * e + self._b1 * self.e_prev
        self.u_unlimited = u
        if self.u_max is not None and u > self.u_max:
            u = self.u_max
        if self.u_min is not None and u < self.u_min:
            u = self.u_min
        self.u_prev = u
        self.e_prev = e
        return u

    def get_state(self) -> dict[str, float]:
        return {"u_prev": self.u_prev, "e_prev": self.e_prev, "u_unlimited": self.u_unlimited}

    def set_state(self, state: Mapping[str, Any]) -> None:
        self.u_prev = _finite(_state_get(state, "u_prev", "TustinPI"), "state['u_prev']")
        self.e_prev = _finite(_state_get(state, "e_prev", "TustinPI"), "state['e_prev']")
        self.u_unlimited = _finite(state.get("u_unlimited", self.u_prev), "state['u_unlimited']")
