"""The manned leader of section 4: open-loop throttle/gear schedule and a heading PI towards a sequence
of way points."""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Mapping, Sequence
from typing import Any

from .control_law import (
    SCHEDULE_TIME_TOL,
    ControlOutput,
    TustinPI,
    _finite,
    _gear,
    _n_gears,
    _param,
    _param_float,
    _state_get,
    wrap_angle,
)
from .errors import InputRangeError, ParameterError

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
            self._wp = [
                (_finite(p[0], f"leader_wp[{i}][0]"), _finite(p[1], f"leader_wp[{i}][1]")) for i, p in enumerate(wps)
            ]
        except (TypeError, IndexError):
            raise ParameterError(f"leader way points: expected a list of [X, Y] pairs, got {wps!r}") from None
        except InputRangeError as exc:
            raise ParameterError(f"leader way points: {exc}") from None
        if not self._wp:
            raise ParameterError("leader way points: at least one way point is needed")
        if any(len(p) != 2 for p in wps):
            raise ParameterError(f"leader way points: expected [X, Y] pairs, got {wps!r}")

        sw = _param(params, "scenario", "leader_wp_switch") if switch_times is None else switch_times
        if isinstance(sw, (int, float)) and not isinstance(sw, bool):
            sw_list: list[Any] = [sw]
        elif isinstance(sw, Sequence) and not isinstance(sw, str):
            sw_list = list(sw)
        else:
            raise ParameterError(f"leader way-point switch times: expected a number or a list of numbers, got {sw!r}")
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
        self.heading_error_deg = _finite(
            _state_get(state, "heading_error_deg", "LeaderDriver"), "state['heading_error_deg']"
        )
        self.waypoint_index = int(_state_get(state, "waypoint_index", "LeaderDriver"))
