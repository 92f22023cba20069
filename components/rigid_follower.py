"""The rigid-formation follower (slot ``controller``, role ``follower``, FMU ``follower_rigid``): the
alternative to the paper's flexible follower, described in ``alternatives.py``.

The rectangular formation of the paper's Fig. 9(a): the follower tracks the point D_long behind and D_lat
beside the leader in the leader's frame, with the paper follower's inputs, outputs and PI loops. Its
steering angle output is in rad (deg on the steering input).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from .control_law import ControlOutput, TustinPI, _param, _param_float, _throttle_limits, wrap_angle
from .controller_models import FollowerModel
from .errors import InputRangeError
from .model_variables import Var


class RigidFormationFollower:
    """Follower of a rigid rectangular formation (the paper's Fig. 9(a)), sampled at Ts.

    The formation slot is fixed in the leader's frame (i_L along its heading, j_L to its left)::

        P_ref = P_L - D_long i_L + D_lat j_L          (D_lat < 0: to the right, as in eqs. 65-66)

    and moves with the leader as a rigid body: its velocity is v_L i_L + omega_L k x (P_ref - P_L) =
    (v_L - omega_L D_lat) i_L - omega_L D_long j_L, with the leader's yaw rate omega_L estimated from two
    heading samples (wrap(theta_L[k] - theta_L[k-1]) / Ts; 0 at the first sample). The follower steers
    along the velocity that carries it onto the slot::

        V_d = V_slot - k_x (P_F - P_ref),   theta_ref = atan2(V_d),   v_ref = |V_d|

    (the paper's gain k_x in both directions), then the paper follower's loops: alpha = PI_theta(deg(wrap(
    theta_ref - theta_F))) saturated at +-alpha_max, Pi = clip(Pi_L + PI_v(v_ref - v_F)) with the same
    anti-windup, gear = leader gear, clutch = Gamma. A leader yaw oscillation moves the slot sideways D_long
    times as fast, which is why a rigid formation hands the leader's oscillation on to the follower.

    Diagnostics of the last sample: ``longitudinal_error`` = (P_F - P_ref) . i_L (> 0: ahead of the slot, too
    close, the sign of the paper's x_e), ``lateral_error`` = (P_F - P_ref) . j_L (> 0: too far left),
    ``v_ref`` [m/s], ``theta_ref`` [rad], ``leader_yaw_rate`` [rad/s], ``reference_point`` (X, Y) [m].

    Parameters: [scenario] Ts; [control] Kp_theta, Ki_theta, k_x, Kp_v, Ki_v, D_lat, D_long, throttle_limits;
    [steering] alpha_max_deg; [clutch] Gamma; [transmission] gear_ratios (their number).
    """

    def __init__(self, params: Mapping[str, Any]):
        self.Ts = _param_float(params, "scenario", "Ts", positive=True)
        self.k_x = _param_float(params, "control", "k_x")
        self.D_long = _param_float(params, "control", "D_long")
        self.D_lat = _param_float(params, "control", "D_lat")
        self.throttle_min, self.throttle_max = _throttle_limits(params)
        self.alpha_max_deg = _param_float(params, "steering", "alpha_max_deg", positive=True)
        self.clutch_command = _param_float(params, "clutch", "Gamma")
        self.n_gears = len(_param(params, "transmission", "gear_ratios"))
        gain = lambda key: _param_float(params, "control", key)  # noqa: E731
        self.heading_pi = TustinPI(
            gain("Kp_theta"), gain("Ki_theta"), self.Ts, u_min=-self.alpha_max_deg, u_max=self.alpha_max_deg
        )
        self.speed_pi = TustinPI(gain("Kp_v"), gain("Ki_v"), self.Ts)
        self.reset()

    def reset(self) -> None:
        self.heading_pi.reset()
        self.speed_pi.reset()
        self.prev_leader_heading: float | None = None
        self.leader_yaw_rate = 0.0
        self.longitudinal_error = 0.0
        self.lateral_error = 0.0
        self.v_ref = 0.0
        self.theta_ref = 0.0
        self.reference_point = (0.0, 0.0)

    def update(
        self, t, x, y, heading, speed, leader_x, leader_y, leader_heading, leader_speed, leader_throttle, leader_gear
    ) -> ControlOutput:
        """Commands for the current sample; call exactly once per sample period Ts."""
        values = (t, x, y, heading, speed, leader_x, leader_y, leader_heading, leader_speed, leader_throttle)
        names = (
            "t",
            "follower x",
            "follower y",
            "follower heading",
            "follower speed",
            "leader x",
            "leader y",
            "leader heading",
            "leader speed",
            "leader throttle",
        )
        for name, v in zip(names, values):
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise InputRangeError(f"{name}: expected a finite number, got {v!r}")
        g = leader_gear
        if not isinstance(g, (int, float)) or not math.isfinite(g) or g != int(g) or not 1 <= g <= self.n_gears:
            raise InputRangeError(f"leader gear: expected an integer gear in 1..{self.n_gears}, got {leader_gear!r}")
        c, s = math.cos(leader_heading), math.sin(leader_heading)
        xr = leader_x - self.D_long * c - self.D_lat * s
        yr = leader_y - self.D_long * s + self.D_lat * c
        ex, ey = x - xr, y - yr
        w = 0.0 if self.prev_leader_heading is None else wrap_angle(leader_heading - self.prev_leader_heading) / self.Ts
        self.prev_leader_heading = float(leader_heading)
        along, across = leader_speed - w * self.D_lat, -w * self.D_long  # slot velocity in the leader frame
        vdx = along * c - across * s - self.k_x * ex
        vdy = along * s + across * c - self.k_x * ey
        v_ref = math.hypot(vdx, vdy)
        theta_ref = math.atan2(vdy, vdx) if v_ref > 1e-9 else float(heading)
        alpha = self.heading_pi.step(math.degrees(wrap_angle(theta_ref - heading)))
        self.speed_pi.u_min = self.throttle_min - leader_throttle
        self.speed_pi.u_max = self.throttle_max - leader_throttle
        throttle = min(self.throttle_max, max(self.throttle_min, leader_throttle + self.speed_pi.step(v_ref - speed)))
        self.leader_yaw_rate, self.v_ref, self.theta_ref = w, v_ref, theta_ref
        self.longitudinal_error = ex * c + ey * s
        self.lateral_error = -ex * s + ey * c
        self.reference_point = (xr, yr)
        return ControlOutput(throttle, int(g), alpha, self.clutch_command)

    def get_state(self) -> dict[str, Any]:
        return {
            "heading_pi": self.heading_pi.get_state(),
            "speed_pi": self.speed_pi.get_state(),
            "prev_leader_heading": self.prev_leader_heading,
            "leader_yaw_rate": self.leader_yaw_rate,
            "longitudinal_error": self.longitudinal_error,
            "lateral_error": self.lateral_error,
            "v_ref": self.v_ref,
            "theta_ref": self.theta_ref,
            "reference_point": list(self.reference_point),
        }

    def set_state(self, state: Mapping[str, Any]) -> None:
        self.heading_pi.set_state(state["heading_pi"])
        self.speed_pi.set_state(state["speed_pi"])
        p = state["prev_leader_heading"]
        self.prev_leader_heading = None if p is None else float(p)
        for key in ("leader_yaw_rate", "longitudinal_error", "lateral_error", "v_ref", "theta_ref"):
            setattr(self, key, float(state[key]))
        x_ref, y_ref = (float(v) for v in state["reference_point"])
        self.reference_point = (x_ref, y_ref)


_RIGID_INITIAL_DEPENDS = {
    "throttle": ("x", "y", "speed", "leader_x", "leader_y", "leader_heading", "leader_speed", "leader_throttle"),
    "gear_command": ("leader_gear",),
    "steering_angle": ("x", "y", "heading", "leader_x", "leader_y", "leader_heading", "leader_speed"),
    "clutch_command": (),
    "longitudinal_error": ("x", "y", "leader_x", "leader_y", "leader_heading"),
    "lateral_error": ("x", "y", "leader_x", "leader_y", "leader_heading"),
    "speed_reference": ("x", "y", "leader_x", "leader_y", "leader_heading", "leader_speed"),
}


class RigidFollowerModel(FollowerModel):
    """Rigid-formation follower (slot controller, role follower), with the paper follower's interface."""

    name = "controller"
    model_name = "TraverseRigidFollower"
    description = (
        "Autonomous follower of a rigid rectangular formation (Cook et al. 2017 Fig. 9(a)): tracks the "
        "point D_long behind and D_lat beside the leader in the leader frame; PI heading and speed "
        "control with the leader's throttle and gear fed forward; steering angle in rad"
    )
    # INPUTS and _commands: the paper follower's (inherited), so either fits the same wiring
    OUTPUTS = (
        Var(
            "throttle",
            "Real",
            "output",
            "1",
            "Throttle command Pi",
            variability="discrete",
            initial_depends=_RIGID_INITIAL_DEPENDS["throttle"],
        ),
        Var(
            "gear_command",
            "Integer",
            "output",
            None,
            "Gear command 1..16 (the leader's)",
            variability="discrete",
            initial_depends=_RIGID_INITIAL_DEPENDS["gear_command"],
        ),
        Var(
            "steering_angle",
            "Real",
            "output",
            "rad",
            "Steering angle alpha (positive turns left)",
            variability="discrete",
            initial_depends=_RIGID_INITIAL_DEPENDS["steering_angle"],
        ),
        Var(
            "clutch_command",
            "Real",
            "output",
            "1",
            "Clutch engagement command Gamma",
            variability="discrete",
            initial_depends=(),
        ),
        Var(
            "longitudinal_error",
            "Real",
            "output",
            "m",
            "Position ahead of the formation slot along the leader's axis at the last sample (positive: too close)",
            variability="discrete",
            initial_depends=_RIGID_INITIAL_DEPENDS["longitudinal_error"],
        ),
        Var(
            "lateral_error",
            "Real",
            "output",
            "m",
            "Position left of the formation slot in the leader frame at the last sample (positive: too far left)",
            variability="discrete",
            initial_depends=_RIGID_INITIAL_DEPENDS["lateral_error"],
        ),
        Var(
            "speed_reference",
            "Real",
            "output",
            "m/s",
            "Speed reference |V_d| at the last sample",
            variability="discrete",
            initial_depends=_RIGID_INITIAL_DEPENDS["speed_reference"],
        ),
    )

    def _build_physics(self, params):
        self.ctl = RigidFormationFollower(params)
        self.Ts = self.ctl.Ts

    def _sample_outputs(self):
        out = self._commands()
        c = self.ctl
        return {
            "throttle": out.throttle,
            "gear_command": out.gear_command,
            "steering_angle": math.radians(out.steering_angle_deg),
            "clutch_command": out.clutch_command,
            "longitudinal_error": c.longitudinal_error,
            "lateral_error": c.lateral_error,
            "speed_reference": c.v_ref,
        }
