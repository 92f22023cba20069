"""The autonomous follower: Algorithm 1 (eqs. 65-68, :class:`WaypointManager`) and theta_ref (eq. 69) at
1 Hz, heading PI and speed PI with the leader's throttle/gear feed-forward at 10 Hz (eqs. 69-79)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from .control_law import (
    ControlOutput,
    TustinPI,
    _finite,
    _finite_values,
    _gear,
    _n_gears,
    _param,
    _param_float,
    _state_get,
    _throttle_limits,
    wrap_angle,
)
from .errors import InputRangeError, ParameterError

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
        leader_x, leader_y, leader_heading, leader_speed = _finite_values(
            "leader", x=leader_x, y=leader_y, heading=leader_heading, speed=leader_speed
        )
        x, y, heading = _finite_values("follower", x=x, y=y, heading=heading)
        if not leader_speed > self.speed_threshold:
            return self.selected

        xs = self.xs
        ys = self.ys
        xs.append(leader_x + self.D_lat * math.sin(-leader_heading))
        ys.append(leader_y + self.D_lat * math.cos(-leader_heading))

        half_pi = 0.5 * math.pi
        keep = [i for i in range(len(xs)) if abs(wrap_angle(math.atan2(ys[i] - y, xs[i] - x) - heading)) <= half_pi]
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
        self.selected = (
            None if sel is None else (_finite(sel[0], "state['selected']"), _finite(sel[1], "state['selected']"))
        )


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
        self.throttle_min, self.throttle_max = _throttle_limits(params)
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
        x, y, heading, speed = _finite_values("follower", x=x, y=y, heading=heading, speed=speed)
        xl, yl, hl, vl, pil = _finite_values(
            "leader", x=leader_x, y=leader_y, heading=leader_heading, speed=leader_speed, throttle=leader_throttle
        )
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

        assert self.theta_ref is not None  # the first sample (k = 0) always sets it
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
