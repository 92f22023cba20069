"""Discrete-time controllers of the leader-follower convoy (paper sections 3 and 4), as plain Python.

* :class:`TustinPI` - PI controller discretised with the bilinear (Tustin) transform (eqs. 70-74, 79).
* :func:`wrap_angle` - angle wrapped to (-pi, pi].
* :class:`LeaderDriver` - the manned leader of section 4: open-loop throttle/gear schedule and a
  heading PI towards a sequence of way points.
* :class:`WaypointManager` - Algorithm 1 (eqs. 65-68): way points laid at a lateral offset of the
  leader's track, deletion of the points behind the follower, look-ahead selection.
* :class:`Follower` - the autonomous follower: Algorithm 1 and theta_ref (eq. 69) at 1 Hz, heading PI
  and speed PI with leader throttle/gear feed-forward at 10 Hz (eqs. 69-79).

These objects are stepped inside co-simulation steps, so every ``update`` is scalar ``math`` only and
all parameters are read once into float attributes. Every object has ``get_state()`` /
``set_state()`` returning / accepting a JSON-serialisable dict of plain floats, ints and lists, so a
co-simulation master can roll the controllers back together with the plant.

Conventions: SI units and radians, except the heading controllers, whose gains are printed in deg/deg
(paper-notes item 31): their input is the heading error in degrees and their output the steering
angle in degrees. Heading theta is measured counter-clockwise from the X axis; a positive steering
angle turns left (positive yaw rate).
"""
from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

from .errors import InputRangeError, ParameterError

__all__ = [
    "ControlOutput",
    "TustinCoefficients",
    "TustinPI",
    "wrap_angle",
    "LeaderDriver",
    "WaypointManager",
    "Follower",
]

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


def _finite(value: Any, name: str) -> float:
    """``value`` as a float; InputRangeError naming the variable when it is not a finite number."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputRangeError(f"{name}: expected a finite number, got {value!r}") from None
    if not math.isfinite(v):
        raise InputRangeError(f"{name}: expected a finite number, got {v!r}")
    return v


def _param(params: Mapping[str, Any], section: str, key: str) -> Any:
    try:
        return params[section][key]
    except (KeyError, TypeError):
        raise ParameterError(f"parameters: missing [{section}] {key}") from None


def _param_float(params: Mapping[str, Any], section: str, key: str) -> float:
    value = _param(params, section, key)
    if isinstance(value, bool):
        raise ParameterError(f"[{section}] {key}: expected a finite number, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"[{section}] {key}: expected a finite number, got {value!r}") from None
    if not math.isfinite(v):
        raise ParameterError(f"[{section}] {key}: expected a finite number, got {v!r}")
    return v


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


# ----------------------------------------------------------------------------------------------
# manned leader


class LeaderDriver:
    """The manned leader of section 4: open-loop throttle and gear, closed-loop heading to way points.

    Throttle and gear are piecewise constant: the entry of the last schedule time <= t (times are
    compared with an absolute tolerance of 1e-6 s; before the first schedule time the first entry is
    used). The active way point is the last one whose start time <= t (same tolerance). Heading:

        theta_err = wrap(atan2(Y_wp - y, X_wp - x) - heading)   [converted to deg]
        alpha     = PI(theta_err)  saturated at +-alpha_max     [deg, Tustin at Ts]

    A way point to the left of the tractor gives a positive error and a positive (left) steering angle.

    Inputs of ``update(t, x, y, heading, speed)``: t (s), x, y (m, inertial X/Y), heading (rad), speed
    (m/s, only checked: the leader's commands do not depend on it).
    Outputs: :class:`ControlOutput` (throttle 1, gear 1-based, steering angle deg, clutch 1).

    Parameters (from ``params``, each overridable by a keyword of the same meaning):
      [scenario] Ts (s), schedule_t (s), schedule_throttle (1), schedule_gear (1),
                 leader_wp (list of [X, Y] in m), leader_wp_switch (s, scalar or list)
      [control]  Kp_theta (deg/deg), Ki_theta (deg/(deg s))
      [steering] alpha_max_deg (deg)
      [clutch]   Gamma (1)
      [transmission] gear_ratios (only their number, to check the gears)

    ``switch_times`` (or [scenario] leader_wp_switch) is either one time per switch, i.e.
    len(waypoints) - 1 entries with way point i + 1 active from switch_times[i] (the file's scalar 20 s
    means way point 0 for t < 20 s, way point 1 for t >= 20 s), or one start time per way point,
    len(waypoints) entries with way point i active from switch_times[i]; the first way point is then
    also used before its start time.
    """

    def __init__(
        self,
        params: Mapping[str, Any],
        *,
        schedule_t: Sequence[float] | None = None,
        schedule_throttle: Sequence[float] | None = None,
        schedule_gear: Sequence[int] | None = None,
        waypoints: Sequence[Sequence[float]] | None = None,
        switch_times: float | Sequence[float] | None = None,
    ):
        self.Ts = _param_float(params, "scenario", "Ts")
        if self.Ts <= 0.0:
            raise ParameterError(f"[scenario] Ts: must be positive, got {self.Ts!r}")
        n_gears = _n_gears(params)

        times = list(_param(params, "scenario", "schedule_t") if schedule_t is None else schedule_t)
        thr = list(_param(params, "scenario", "schedule_throttle") if schedule_throttle is None else schedule_throttle)
        gears = list(_param(params, "scenario", "schedule_gear") if schedule_gear is None else schedule_gear)
        if not times or not len(times) == len(thr) == len(gears):
            raise ParameterError(
                "leader schedule: schedule_t, schedule_throttle and schedule_gear must be non-empty and of "
                f"equal length (got {len(times)}, {len(thr)}, {len(gears)})"
            )
        try:
            self._sched_t = [_finite(v, f"schedule_t[{i}]") for i, v in enumerate(times)]
            self._sched_throttle = [_finite(v, f"schedule_throttle[{i}]") for i, v in enumerate(thr)]
            self._sched_gear = [_gear(v, n_gears, f"schedule_gear[{i}]") for i, v in enumerate(gears)]
        except InputRangeError as exc:
            raise ParameterError(f"leader schedule: {exc}") from None
        if any(b <= a for a, b in zip(self._sched_t, self._sched_t[1:])):
            raise ParameterError(f"leader schedule: schedule_t must be strictly increasing, got {self._sched_t}")

        wps = _param(params, "scenario", "leader_wp") if waypoints is None else waypoints
        try:
            self._wp = [(_finite(p[0], f"leader_wp[{i}][0]"), _finite(p[1], f"leader_wp[{i}][1]"))
                        for i, p in enumerate(wps)]
        except (TypeError, IndexError):
            raise ParameterError(f"leader way points: expected a list of [X, Y] pairs, got {wps!r}") from None
        except InputRangeError as exc:
            raise ParameterError(f"leader way points: {exc}") from None
        if not self._wp:
            raise ParameterError("leader way points: at least one way point is needed")
        if any(len(p) != 2 for p in wps):
            raise ParameterError(f"leader way points: expected [X, Y] pairs, got {wps!r}")

        sw = _param(params, "scenario", "leader_wp_switch") if switch_times is None else switch_times
        sw_list = [sw] if isinstance(sw, (int, float)) and not isinstance(sw, bool) else list(sw)
        try:
            sw_list = [_finite(v, f"switch_times[{i}]") for i, v in enumerate(sw_list)]
        except InputRangeError as exc:
            raise ParameterError(f"leader way-point switch times: {exc}") from None
        n_wp = len(self._wp)
        if len(sw_list) == n_wp - 1:
            starts = [-math.inf] + sw_list
        elif len(sw_list) == n_wp:
            starts = [-math.inf] + sw_list[1:]
        else:
            raise ParameterError(
                f"leader way-point switch times: {n_wp} way points need {n_wp - 1} switch times "
                f"(or {n_wp} start times), got {len(sw_list)}"
            )
        if any(b < a for a, b in zip(starts, starts[1:])):
            raise ParameterError(f"leader way-point switch times must be non-decreasing, got {sw_list}")
        self._wp_start = starts

        Kp = _param_float(params, "control", "Kp_theta")
        Ki = _param_float(params, "control", "Ki_theta")
        self.alpha_max_deg = _param_float(params, "steering", "alpha_max_deg")
        if self.alpha_max_deg <= 0.0:
            raise ParameterError(f"[steering] alpha_max_deg: must be positive, got {self.alpha_max_deg!r}")
        self.clutch_command = _param_float(params, "clutch", "Gamma")
        self.heading_pi = TustinPI(Kp, Ki, self.Ts, u_min=-self.alpha_max_deg, u_max=self.alpha_max_deg)

        # Diagnostics of the last sample (outputs for logging/plots).
        self.heading_error_deg = 0.0
        self.waypoint_index = 0

    @property
    def waypoints(self) -> list[tuple[float, float]]:
        """The leader's way points [(X, Y), ...] in m."""
        return list(self._wp)

    def schedule_index(self, t: float) -> int:
        """Index of the schedule entry active at time t (s)."""
        return max(0, bisect_right(self._sched_t, t + SCHEDULE_TIME_TOL) - 1)

    def active_waypoint_index(self, t: float) -> int:
        """Index of the way point the leader steers to at time t (s)."""
        return max(0, bisect_right(self._wp_start, t + SCHEDULE_TIME_TOL) - 1)

    def reset(self) -> None:
        self.heading_pi.reset()
        self.heading_error_deg = 0.0
        self.waypoint_index = 0

    def update(self, t: float, x: float, y: float, heading: float, speed: float) -> ControlOutput:
        """Commands for the sample at time t; call once per sample period Ts."""
        t = _finite(t, "t")
        x = _finite(x, "leader x")
        y = _finite(y, "leader y")
        heading = _finite(heading, "leader heading")
        _finite(speed, "leader speed")

        i = self.schedule_index(t)
        j = self.active_waypoint_index(t)
        xw, yw = self._wp[j]
        err = math.degrees(wrap_angle(math.atan2(yw - y, xw - x) - heading))
        alpha = self.heading_pi.step(err)
        self.heading_error_deg = err
        self.waypoint_index = j
        return ControlOutput(self._sched_throttle[i], self._sched_gear[i], alpha, self.clutch_command)

    def get_state(self) -> dict[str, Any]:
        return {
            "heading_pi": self.heading_pi.get_state(),
            "heading_error_deg": self.heading_error_deg,
            "waypoint_index": self.waypoint_index,
        }

    def set_state(self, state: Mapping[str, Any]) -> None:
        self.heading_pi.set_state(_state_get(state, "heading_pi", "LeaderDriver"))
        self.heading_error_deg = _finite(_state_get(state, "heading_error_deg", "LeaderDriver"),
                                         "state['heading_error_deg']")
        self.waypoint_index = int(_state_get(state, "waypoint_index", "LeaderDriver"))


# ----------------------------------------------------------------------------------------------
# Algorithm 1


class WaypointManager:
    """Way-point management and selection of Algorithm 1 (eqs. 65-68), one call per way-point period.

    At each call, and only while the leader speed exceeds ``speed_threshold`` (Algorithm 1, line 1:
    "while leader velocity is positive"; the whole body is skipped otherwise, so a stopped leader
    leaves list and selection untouched):

    1. append the way point at the lateral offset D_lat of the leader (eqs. 65-66)
           X_WP = X_L + D_lat sin(-theta_L),  Y_WP = Y_L + D_lat cos(-theta_L)
       (D_lat < 0 lies to the right of the leader, D_lat = -1 m is 1 m to its right);
    2. delete every way point behind the follower, |wrap(atan2(Y_WP - y_F, X_WP - x_F) - theta_F)| > pi/2
       (eq. 67, lines 7-9). Deletion comes BEFORE selection (paper-notes item 27), so a point behind
       the follower is never selected;
    3. select the way point minimising |d^2 - D_LA^2| with d its distance to the follower (eq. 68 with
       the absolute value the text describes, item 26); on a tie the oldest point wins.

    If the list is empty after the deletion, the previously selected point is kept (it may then lie
    behind the follower; the heading loop simply keeps its last reference direction until the leader
    lays new points). Before the first selection ``selected`` is None.

    Inputs of ``update``: leader x, y (m), heading (rad), speed (m/s); follower x, y (m), heading (rad).
    Outputs: ``selected`` (X_WPC, Y_WPC) in m or None; ``xs``/``ys``/``waypoints`` the current list (m).
    Parameters: D_lat (m), D_LA (m), speed_threshold (m/s, default 1e-3).
    """

    def __init__(self, D_lat: float, D_LA: float, *, speed_threshold: float = 1e-3):
        self.D_lat = _finite(D_lat, "D_lat")
        self.D_LA = _finite(D_LA, "D_LA")
        if self.D_LA < 0.0:
            raise InputRangeError(f"D_LA: look-ahead distance must be >= 0, got {self.D_LA!r}")
        self.speed_threshold = _finite(speed_threshold, "speed_threshold")
        self._D_LA2 = self.D_LA * self.D_LA
        self.reset()

    @classmethod
    def from_params(cls, params: Mapping[str, Any], *, speed_threshold: float = 1e-3) -> WaypointManager:
        """Manager with D_lat, D_LA of params["control"]."""
        return cls(
            _param_float(params, "control", "D_lat"),
            _param_float(params, "control", "D_LA"),
            speed_threshold=speed_threshold,
        )

    def reset(self) -> None:
        self.xs: list[float] = []
        self.ys: list[float] = []
        self.selected: tuple[float, float] | None = None

    @property
    def waypoints(self) -> list[tuple[float, float]]:
        """Current way points [(X, Y), ...] in m, oldest first."""
        return list(zip(self.xs, self.ys))

    def __len__(self) -> int:
        return len(self.xs)

    def update(
        self,
        leader_x: float,
        leader_y: float,
        leader_heading: float,
        leader_speed: float,
        x: float,
        y: float,
        heading: float,
    ) -> tuple[float, float] | None:
        """One pass of Algorithm 1; returns the selected way point (X_WPC, Y_WPC) or None."""
        leader_x = _finite(leader_x, "leader x")
        leader_y = _finite(leader_y, "leader y")
        leader_heading = _finite(leader_heading, "leader heading")
        leader_speed = _finite(leader_speed, "leader speed")
        x = _finite(x, "follower x")
        y = _finite(y, "follower y")
        heading = _finite(heading, "follower heading")
        if not leader_speed > self.speed_threshold:
            return self.selected

        xs = self.xs
        ys = self.ys
        xs.append(leader_x + self.D_lat * math.sin(-leader_heading))
        ys.append(leader_y + self.D_lat * math.cos(-leader_heading))

        half_pi = 0.5 * math.pi
        keep = [
            i for i in range(len(xs))
            if abs(wrap_angle(math.atan2(ys[i] - y, xs[i] - x) - heading)) <= half_pi
        ]
        if len(keep) != len(xs):
            self.xs = xs = [xs[i] for i in keep]
            self.ys = ys = [ys[i] for i in keep]

        best = -1
        best_cost = math.inf
        for i in range(len(xs)):
            dx = xs[i] - x
            dy = ys[i] - y
            cost = abs(dx * dx + dy * dy - self._D_LA2)
            if cost < best_cost:
                best_cost = cost
                best = i
        if best >= 0:
            self.selected = (xs[best], ys[best])
        return self.selected

    def get_state(self) -> dict[str, Any]:
        return {
            "xs": list(self.xs),
            "ys": list(self.ys),
            "selected": None if self.selected is None else [self.selected[0], self.selected[1]],
        }

    def set_state(self, state: Mapping[str, Any]) -> None:
        xs = [_finite(v, "state['xs']") for v in _state_get(state, "xs", "WaypointManager")]
        ys = [_finite(v, "state['ys']") for v in _state_get(state, "ys", "WaypointManager")]
        if len(xs) != len(ys):
            raise InputRangeError(f"WaypointManager.set_state: xs and ys differ in length ({len(xs)} != {len(ys)})")
        sel = _state_get(state, "selected", "WaypointManager")
        self.xs = xs
        self.ys = ys
        self.selected = None if sel is None else (_finite(sel[0], "state['selected']"),
                                                  _finite(sel[1], "state['selected']"))


# ----------------------------------------------------------------------------------------------
# autonomous follower


class Follower:
    """The autonomous follower (sections 3.1-3.2): way-point heading control and formation speed control.

    Sample k (every Ts = 0.1 s), k = 0 at the first call after construction/reset:

    * if k % N == 0, N = round(waypoint_period/Ts) = 10 (1 Hz): one pass of Algorithm 1
      (:class:`WaypointManager`) and, for theta_ref_rate = "1Hz", theta_ref = atan2(Y_WPC - y, X_WPC - x)
      (eq. 69) - held between the updates as in Fig. 11. For "10Hz" eq. 69 is re-evaluated every sample
      with the current position (SPT code). The schedule counts samples, never accumulated float time.
      Without any selected way point yet (leader not moving at the first update) theta_ref is the
      follower's own heading at that update, i.e. it holds its course.
    * heading PI (deg in, deg out, saturated at +-alpha_max):
          alpha = PI_theta(deg(wrap(theta_ref - heading)))
    * speed (eqs. 76-79):
          d     = (X_L - X_F) cos(theta_F) + (Y_L - Y_F) sin(theta_F)   (distance to the leader along i1)
          x_e   = D_long - d
          v_ref = -k_x x_e + v_leader,  v_e = v_ref - v_F
          Pi    = clip(Pi_leader + PI_v(v_e), throttle_limits)
      Anti-windup (``anti_windup=True``, default): before every step the speed PI's limits are set to
      [Pi_min - Pi_leader, Pi_max - Pi_leader], so its stored output is the correction that was actually
      applied and the integrator does not wind up while the throttle is saturated (the TustinPI clamping
      rule applied to the sum of eq. 78). ``anti_windup=False`` runs eq. 79 unlimited and clips only the
      sum, exactly as printed.
    * gear = leader gear (feed-forward), clutch = Gamma.

    Inputs of ``update``: t (s, only checked: the schedule counts samples), follower x, y (m), heading
    (rad), speed (m/s, ||v_T||); leader x, y (m), heading (rad), speed (m/s), throttle (1), gear (1-based).
    Outputs: :class:`ControlOutput`; diagnostics of the last sample as attributes: ``x_e`` (m, > 0 = too
    close), ``lateral_error`` (m, follower lateral position in the leader frame minus D_lat, > 0 = too far
    left), ``d`` (m), ``v_ref`` (m/s), ``v_error`` (m/s), ``theta_ref`` (rad), ``heading_error_deg`` (deg),
    ``waypoint_updated`` (bool, Algorithm 1 ran at this sample); the way points in ``waypoints``
    (:class:`WaypointManager`).

    Parameters (from ``params``):
      [scenario] Ts (s), waypoint_period (s)
      [control]  Kp_theta (deg/deg), Ki_theta (deg/(deg s)), k_x ((m/s)/m), Kp_v (1/(m/s)), Ki_v (1/m),
                 D_LA (m), D_lat (m), D_long (m), theta_ref_rate ("1Hz" | "10Hz"), throttle_limits [min, max]
      [steering] alpha_max_deg (deg)
      [clutch]   Gamma (1)
      [transmission] gear_ratios (only their number, to check the leader gear)
    Keywords: speed_threshold (m/s, Algorithm 1 "leader moving"), anti_windup (see above).
    """

    def __init__(self, params: Mapping[str, Any], *, speed_threshold: float = 1e-3, anti_windup: bool = True):
        self.Ts = _param_float(params, "scenario", "Ts")
        if self.Ts <= 0.0:
            raise ParameterError(f"[scenario] Ts: must be positive, got {self.Ts!r}")
        period = _param_float(params, "scenario", "waypoint_period")
        ratio = period / self.Ts
        n = round(ratio)
        if n < 1 or abs(ratio - n) > 1e-6 * max(1.0, ratio):
            raise ParameterError(
                f"[scenario] waypoint_period: must be a positive integer multiple of Ts = {self.Ts!r} s, "
                f"got {period!r} s"
            )
        self.waypoint_every = int(n)

        rate = _param(params, "control", "theta_ref_rate")
        if rate not in ("1Hz", "10Hz"):
            raise ParameterError(f"[control] theta_ref_rate: expected '1Hz' or '10Hz', got {rate!r}")
        self.theta_ref_rate = rate
        self._theta_ref_every_sample = rate == "10Hz"

        self.k_x = _param_float(params, "control", "k_x")
        self.D_long = _param_float(params, "control", "D_long")
        self.D_lat = _param_float(params, "control", "D_lat")
        limits = _param(params, "control", "throttle_limits")
        try:
            lo, hi = (float(v) for v in limits)
        except (TypeError, ValueError):
            raise ParameterError(f"[control] throttle_limits: expected [min, max], got {limits!r}") from None
        if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
            raise ParameterError(f"[control] throttle_limits: expected finite min <= max, got {limits!r}")
        self.throttle_min = lo
        self.throttle_max = hi
        self.anti_windup = bool(anti_windup)

        self.alpha_max_deg = _param_float(params, "steering", "alpha_max_deg")
        if self.alpha_max_deg <= 0.0:
            raise ParameterError(f"[steering] alpha_max_deg: must be positive, got {self.alpha_max_deg!r}")
        self.clutch_command = _param_float(params, "clutch", "Gamma")
        self._n_gears = _n_gears(params)

        self.heading_pi = TustinPI(
            _param_float(params, "control", "Kp_theta"),
            _param_float(params, "control", "Ki_theta"),
            self.Ts,
            u_min=-self.alpha_max_deg,
            u_max=self.alpha_max_deg,
        )
        self.speed_pi = TustinPI(
            _param_float(params, "control", "Kp_v"), _param_float(params, "control", "Ki_v"), self.Ts
        )
        self.waypoints = WaypointManager.from_params(params, speed_threshold=speed_threshold)
        self.reset()

    def reset(self) -> None:
        """Back to the state before the first sample (k = 0, empty way-point list, zero PI memories)."""
        self.heading_pi.reset()
        self.speed_pi.reset()
        self.waypoints.reset()
        self.k = 0
        self.theta_ref: float | None = None
        self.x_e = 0.0
        self.lateral_error = 0.0
        self.d = 0.0
        self.v_ref = 0.0
        self.v_error = 0.0
        self.heading_error_deg = 0.0
        self.waypoint_updated = False

    def update(
        self,
        t: float,
        x: float,
        y: float,
        heading: float,
        speed: float,
        leader_x: float,
        leader_y: float,
        leader_heading: float,
        leader_speed: float,
        leader_throttle: float,
        leader_gear: int,
    ) -> ControlOutput:
        """Commands for the current sample; call exactly once per sample period Ts."""
        _finite(t, "t")
        x = _finite(x, "follower x")
        y = _finite(y, "follower y")
        heading = _finite(heading, "follower heading")
        speed = _finite(speed, "follower speed")
        xl = _finite(leader_x, "leader x")
        yl = _finite(leader_y, "leader y")
        hl = _finite(leader_heading, "leader heading")
        vl = _finite(leader_speed, "leader speed")
        pil = _finite(leader_throttle, "leader throttle")
        gear = _gear(leader_gear, self._n_gears, "leader gear")

        wp_now = self.k % self.waypoint_every == 0
        if wp_now:
            self.waypoints.update(xl, yl, hl, vl, x, y, heading)
        if wp_now or self._theta_ref_every_sample:
            sel = self.waypoints.selected
            if sel is not None:
                self.theta_ref = math.atan2(sel[1] - y, sel[0] - x)
            elif wp_now:
                self.theta_ref = heading
        self.waypoint_updated = wp_now

        err = math.degrees(wrap_angle(self.theta_ref - heading))
        alpha = self.heading_pi.step(err)

        ch = math.cos(heading)
        sh = math.sin(heading)
        d = (xl - x) * ch + (yl - y) * sh
        x_e = self.D_long - d
        v_ref = -self.k_x * x_e + vl
        v_e = v_ref - speed
        if self.anti_windup:
            self.speed_pi.u_min = self.throttle_min - pil
            self.speed_pi.u_max = self.throttle_max - pil
        throttle = pil + self.speed_pi.step(v_e)
        # The clip stays even with anti-windup: Pi_leader + (limit - Pi_leader) can round past the limit.
        if throttle > self.throttle_max:
            throttle = self.throttle_max
        elif throttle < self.throttle_min:
            throttle = self.throttle_min

        self.heading_error_deg = err
        self.d = d
        self.x_e = x_e
        self.v_ref = v_ref
        self.v_error = v_e
        self.lateral_error = -(x - xl) * math.sin(hl) + (y - yl) * math.cos(hl) - self.D_lat
        self.k += 1
        return ControlOutput(throttle, gear, alpha, self.clutch_command)

    def get_state(self) -> dict[str, Any]:
        """Every internal quantity, as JSON-serialisable plain types."""
        return {
            "k": self.k,
            "theta_ref": self.theta_ref,
            "heading_pi": self.heading_pi.get_state(),
            "speed_pi": self.speed_pi.get_state(),
            "waypoints": self.waypoints.get_state(),
            "x_e": self.x_e,
            "lateral_error": self.lateral_error,
            "d": self.d,
            "v_ref": self.v_ref,
            "v_error": self.v_error,
            "heading_error_deg": self.heading_error_deg,
            "waypoint_updated": self.waypoint_updated,
        }

    def set_state(self, state: Mapping[str, Any]) -> None:
        k = _state_get(state, "k", "Follower")
        if isinstance(k, bool) or not isinstance(k, int) or k < 0:
            raise InputRangeError(f"Follower.set_state: state['k'] must be a non-negative int, got {k!r}")
        theta_ref = _state_get(state, "theta_ref", "Follower")
        self.heading_pi.set_state(_state_get(state, "heading_pi", "Follower"))
        self.speed_pi.set_state(_state_get(state, "speed_pi", "Follower"))
        self.waypoints.set_state(_state_get(state, "waypoints", "Follower"))
        self.k = k
        self.theta_ref = None if theta_ref is None else _finite(theta_ref, "state['theta_ref']")
        for key in ("x_e", "lateral_error", "d", "v_ref", "v_error", "heading_error_deg"):
            setattr(self, key, _finite(_state_get(state, key, "Follower"), f"state[{key!r}]"))
        self.waypoint_updated = bool(_state_get(state, "waypoint_updated", "Follower"))
