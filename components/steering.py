"""Hydraulic differential steering (paper section 2.4.4, eqs. 56-64).

    D_P = clip(alpha, +-alpha_max) / alpha_max * D_P,max          (eq. 58, alpha in deg, alpha_max = 170 deg)
    Q_h = D_P g_P omega_e - D_M g_ST (omega_R - omega_L)           (eqs. 56, 57, 59)
    dP_h/dt = beta / V_h * Q_h                                     (eq. 60)
    tau_P = D_P P_h,  tau_M = D_M P_h                              (eqs. 61-62)
    tau_R,L = 1/2 g_FD tau_t,out +- f g_ST tau_M                   (eqs. 63-64)

The final drive g_FD is missing from eqs. 63-64 as printed; with eq. 44 (omega_t,out = 1/2 g_FD sum omega)
each driver gets 1/2 g_FD tau_t,out (paper-notes item 16). f = ``steer_torque_factor`` = 1/2 as printed,
which delivers half the power the motor absorbs (paper-notes item 17); 1.0 is the power-consistent choice.
A positive steering angle builds positive pressure, adds torque to the right driver and turns the tractor
left (counter-clockwise, positive yaw).

Inputs: steering_angle alpha [deg] (saturated at +-alpha_max, documented clamp), engine_speed [rad/s],
transmission_torque tau_t,out [N.m], sprocket_speed_left/right [rad/s].
Outputs: pump_torque g_P tau_P [N.m] (as seen by the engine shaft), sprocket_torque_left/right [N.m],
pressure P_h [Pa]. State: P_h [Pa].
"""

from __future__ import annotations

from .errors import InputRangeError


class Steering:
    """Variable-displacement pump, hose volume and fixed-displacement steer motor; one state, P_h [Pa]."""

    def __init__(self, params: dict):
        s = params["steering"]
        self.D_M = float(s["D_M"])
        self.D_P_max = float(s["D_P_max"])
        self.V_h = float(s["V_h"])
        self.beta = float(s["beta"])
        self.g_P = float(s["g_P"])
        self.g_ST = float(s["g_ST"])
        self.alpha_max = float(s["alpha_max_deg"])
        self.factor = float(s["steer_torque_factor"])
        self.g_FD = float(params["transmission"]["g_FD"])
        self.stiffness = self.beta / self.V_h  # Pa per m^3 of net inflow

    def pump_displacement(self, alpha_deg: float) -> float:
        """D_P [m^3/rad] of eq. 58, alpha saturated at +-alpha_max."""
        if alpha_deg != alpha_deg:
            raise InputRangeError("steering input 'steering_angle' is NaN; expected degrees in [-170, 170]")
        a = self.alpha_max
        alpha_deg = -a if alpha_deg < -a else a if alpha_deg > a else alpha_deg
        return alpha_deg / a * self.D_P_max

    def pressure_rate(self, D_P: float, omega_e: float, omega_L: float, omega_R: float) -> float:
        """dP_h/dt [Pa/s] of eqs. 59-60."""
        return self.stiffness * (D_P * self.g_P * omega_e - self.D_M * self.g_ST * (omega_R - omega_L))

    def pump_torque(self, D_P: float, P_h: float) -> float:
        """Pump load reflected to the engine shaft, g_P tau_P [N.m] (eqs. 56, 61)."""
        return self.g_P * D_P * P_h

    def sprocket_torques(self, tau_out: float, P_h: float) -> tuple[float, float]:
        """(tau_L, tau_R) [N.m] of eqs. 62-64."""
        common = 0.5 * self.g_FD * tau_out
        steer = self.factor * self.g_ST * self.D_M * P_h
        return common - steer, common + steer
