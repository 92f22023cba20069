"""One tractor's continuous plant composed from the component classes (for the monolithic reference).

The co-simulation connects the same classes through FMUs; here they are wired directly, in the order the
signals flow within one instant (no algebraic loop: the body's outputs are states, the powertrain chain is
explicit):

    body state -> sprocket speeds, track forces -> omega_t,in -> engine speed (state, or omega_t,in when
    locked) -> tau_e -> pump torque (from P_h) -> tau_t,in -> tau_t,out -> sprocket torques -> accelerations

State vector of one tractor (15 values): the 12 body states of eq. 20, then omega_e [rad/s], P_h [Pa] and
the shift torque deviation d [N.m]. While the clutch is locked, omega_e is slaved to omega_t,in (eq. 41);
its derivative is then d(omega_t,in)/dt so that the state stays equal to the speed it stands for.
"""

from __future__ import annotations

import math

import numpy as np

from .body import N_STATES as N_BODY
from .body import STATE_NAMES as BODY_STATES
from .body import Body
from .clutch_transmission import ClutchTransmission
from .engine import RPM, Engine
from .errors import SimulationError
from .steering import Steering
from .trim_cache import TrimCache

N_STATES = N_BODY + 3
I_OMEGA_E, I_PRESSURE, I_DEVIATION = N_BODY, N_BODY + 1, N_BODY + 2
STATE_NAMES = BODY_STATES + ("engine_speed", "pressure", "shift_deviation")

# Output signals of each component, in the interface order of the project (issue 2); the CSV columns of a
# monolithic run are <vehicle>.<component>.<name>.
SIGNALS = {
    "engine": ("speed", "speed_rpm", "torque", "power"),
    "clutch_transmission": (
        "clutch_torque",
        "output_torque",
        "gear",
        "locked",
        "input_speed",
        "lock_torque",
        "switch_indicator",
    ),
    "steering": ("pump_torque", "sprocket_torque_left", "sprocket_torque_right", "pressure"),
    "body": (
        "x",
        "y",
        "heading",
        "vx",
        "vy",
        "speed",
        "yaw_rate",
        "drawbar_angle",
        "sled_angle",
        "sprocket_speed_left",
        "sprocket_speed_right",
        "slip_left",
        "slip_right",
        "sinkage",
        "traction_force_left",
        "traction_force_right",
    ),
}


class Tractor:
    """Engine + clutch-transmission + steering + body of one tractor, with held controller commands."""

    def __init__(self, params: dict, *, gear: int, locked: bool = True):
        self.engine = Engine(params)
        self.ct = ClutchTransmission(params, gear=gear, locked=locked)
        self.steering = Steering(params)
        self.body = Body(params)
        self.throttle = 0.0
        self.alpha = 0.0
        self.gamma = 1.0
        self.D_P = 0.0
        self._acc = [0.0] * N_BODY

    def set_commands(self, throttle: float, steering_angle_deg: float, clutch_command: float) -> None:
        self.throttle = self.engine.check_throttle(throttle)
        self.alpha = steering_angle_deg
        self.D_P = self.steering.pump_displacement(steering_angle_deg)
        self.gamma = self.ct.check_clutch_command(clutch_command)

    def _powertrain(self, x, o):
        """Evaluate the instant's algebraic chain; returns the quantities the derivatives and outputs use."""
        body = self.body
        body.forces(x[o : o + N_BODY] if o else x)
        w_L, w_R = x[o + 10], x[o + 11]
        ct = self.ct
        w_in = ct.input_speed(w_L, w_R)
        w_e = w_in if ct.locked else x[o + I_OMEGA_E]
        tau_e = self.engine.torque(w_e, self.throttle)
        P_h = x[o + I_PRESSURE]
        tau_pump = self.steering.pump_torque(self.D_P, P_h)
        tau_in = ct.input_torque(tau_e, tau_pump, w_e, w_in, self.gamma)
        tau_out = ct.output_torque(tau_in, x[o + I_DEVIATION])
        tau_L, tau_R = self.steering.sprocket_torques(tau_out, P_h)
        return w_in, w_e, tau_e, tau_pump, tau_in, tau_out, tau_L, tau_R

    def rhs(self, x, o: int, dx) -> None:
        """Write the 15 state derivatives of the tractor at offset ``o`` of ``x`` into ``dx``."""
        w_in, w_e, tau_e, tau_pump, tau_in, tau_out, tau_L, tau_R = self._powertrain(x, o)
        self.body.derivatives(x[o : o + N_BODY] if o else x, tau_L, tau_R, dx, o)
        ct = self.ct
        if ct.locked:
            dx[o + I_OMEGA_E] = ct.ratio * 0.5 * ct.g_FD * (dx[o + 10] + dx[o + 11])
        else:
            dx[o + I_OMEGA_E] = self.engine.acceleration(w_e, tau_e, tau_in, tau_pump)
        dx[o + I_PRESSURE] = self.steering.pressure_rate(self.D_P, w_e, x[o + 10], x[o + 11])
        dx[o + I_DEVIATION] = ct.deviation_rate(x[o + I_DEVIATION])

    def clutch_quantities(self, x, o: int) -> tuple[float, float, float]:
        """(slip speed omega_e - omega_t,in, tau_c47, static capacity Gamma tau_fs) at the state."""
        w_in, w_e, tau_e, tau_pump, *_ = self._powertrain(x, o)
        b = self.body
        tau47 = self.ct.lock_torque(tau_e, tau_pump, w_e, b.F_L, b.F_R)
        return w_e - w_in, tau47, self.gamma * self.ct.tau_fs_max

    def update_clutch(self, x, o: int) -> bool:
        """Apply the stick/slip rules at the state; returns True when the clutch state changed.

        Either way the engine speed continues from omega_t,in: on unlocking the engine starts slipping from
        the speed it was slaved to, on locking it is pulled onto the shaft (within lock_slip).
        """
        slip, tau47, _ = self.clutch_quantities(x, o)
        w_in = self.ct.input_speed(x[o + 10], x[o + 11])
        changed = self.ct.update_mode(w_in + slip, w_in, tau47, self.gamma)
        if changed:
            x[o + I_OMEGA_E] = w_in
        return changed

    def apply_gear(self, x, o: int, gear_command) -> bool:
        """Shift to ``gear_command`` at the state; returns True when the gear changed."""
        if gear_command == self.ct.gear:
            return False
        tau_in = self._powertrain(x, o)[4]
        x[o + I_DEVIATION] = self.ct.shift(gear_command, tau_in, x[o + I_DEVIATION])
        if self.ct.locked:
            x[o + I_OMEGA_E] = self.ct.input_speed(x[o + 10], x[o + 11])  # eq. 41 with the new ratio
        return True

    def signals(self, x, o: int) -> dict[str, dict[str, float]]:
        """Every output signal of the four plant components at the state."""
        w_in, w_e, tau_e, tau_pump, tau_in, tau_out, tau_L, tau_R = self._powertrain(x, o)
        b = self.body
        vx, vy = x[o + 5], x[o + 6]
        tau47 = self.ct.lock_torque(tau_e, tau_pump, w_e, b.F_L, b.F_R)
        return {
            "engine": {"speed": w_e, "speed_rpm": w_e / RPM, "torque": tau_e, "power": tau_e * w_e},
            "clutch_transmission": {
                "clutch_torque": tau_in,
                "output_torque": tau_out,
                "gear": self.ct.gear,
                "locked": int(self.ct.locked),
                "input_speed": w_in,
                "lock_torque": tau47,
                "switch_indicator": self.ct.switch_indicator(w_e - w_in, tau47, self.gamma),
            },
            "steering": {
                "pump_torque": tau_pump,
                "sprocket_torque_left": tau_L,
                "sprocket_torque_right": tau_R,
                "pressure": x[o + I_PRESSURE],
            },
            "body": {
                "x": x[o],
                "y": x[o + 1],
                "heading": x[o + 2],
                "vx": vx,
                "vy": vy,
                "speed": math.sqrt(vx * vx + vy * vy),
                "yaw_rate": x[o + 7],
                "drawbar_angle": x[o + 3],
                "sled_angle": x[o + 4],
                "sprocket_speed_left": x[o + 10],
                "sprocket_speed_right": x[o + 11],
                "slip_left": b.slip_left,
                "slip_right": b.slip_right,
                "sinkage": b.terrain.sinkage,
                "traction_force_left": b.F_L,
                "traction_force_right": b.F_R,
            },
        }


TRIMS = TrimCache()  # the roots of earlier trims, on disk (components/trim_cache.py)


def trim(
    params: dict, *, gear: int, throttle: float, x0: float = 0.0, y0: float = 0.0, heading: float = 0.0
) -> np.ndarray:
    """Straight-line steady state (locked clutch, no steering, sled aligned) in ``gear`` at ``throttle``.

    Solves d(v_x)/dt = 0 and d(omega)/dt = 0 of the tractor's own equations for v_x and the common driver
    speed omega (paper-notes item 32: both tractors start in this steady state).
    """
    tractor = Tractor(params, gear=gear, locked=True)
    tractor.set_commands(throttle, 0.0, 1.0)
    x = np.zeros(N_STATES)
    dx = np.zeros(N_STATES)

    def residual(z):
        x[5], x[10], x[11] = z[0], z[1], z[1]
        tractor.rhs(x, 0, dx)
        return [dx[5], dx[10]]

    def solve():
        from scipy.optimize import root  # 0.4 s of import: only when the cache has no root (TRIMS)

        # Start from the no-slip speed at 90 % of the governor speed: inside the basin of the upper (stable)
        # root. In the low gears that root lies within a few rpm of the governor speed, on the steep taper of
        # eq. 37, where the 90 % guess does not converge: then start closer to the governor speed.
        for fraction in (0.9, 0.97, 0.99, 0.995, 0.999):
            w_guess = fraction * tractor.engine.Omega_gov / (tractor.ct.ratio * tractor.ct.g_FD)
            sol = root(residual, [0.95 * tractor.body.r * w_guess, w_guess], method="hybr", options={"xtol": 1e-13})
            if sol.success and sol.x[0] > 0:
                return list(sol.x)
        raise SimulationError(
            f"trim in gear {gear} at throttle {throttle}: no straight-line steady state ({sol.message})"
        )

    residual(TRIMS.solve({"params": params, "gear": gear, "throttle": throttle}, residual, solve))
    x[0], x[1], x[2] = x0, y0, heading
    x[I_OMEGA_E] = tractor.ct.input_speed(x[10], x[11])
    return x
