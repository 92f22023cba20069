"""Diesel engine of the MT865 (paper section 2.4.1, eqs. 34-37 and 40).

Torque demand (eq. 36) with the Simscape diesel polynomial::

    tau_e = Pi_eff * (P_max / Omega_0) * (a + b n - c n^2),   n = Omega / Omega_0

(eq. 36 divides the power polynomial of eq. 34 by n, so a + b n - c n^2 is what remains). Omega and Omega_0
are in rad/s so that P/Omega is a torque (paper-notes item 14). A negative torque (n beyond the polynomial's
root) is clipped to 0: the engine does not motor.

Governor taper (eq. 37), with the |.| of the paper replaced by max(0, .) so the throttle does not rise again
above the governor speed (paper-notes item 13)::

    Pi_eff = Pi * tanh(max(0, Omega_gov - Omega) / chi)

Shaft (eq. 40, the slip state of Table 1)::

    J_e d(omega_e)/dt = tau_e - zeta_e omega_e - tau_clutch - tau_pump

where tau_pump is the pump torque already reflected to the engine shaft (g_P tau_P). While the clutch is
locked (stick state, eq. 41) the engine speed is not a state of its own: it equals the transmission input
speed, and the engine inertia drops out of the drivetrain as in Table 1 (paper-notes item 18).

Inputs: throttle Pi [1] in [0, 1]; clutch_torque [N.m]; pump_torque [N.m] (at the engine shaft).
Outputs: speed [rad/s], speed_rpm [rpm], torque tau_e [N.m], power tau_e*omega_e [W].
State: omega_e [rad/s]. Parameters: section [engine] of the parameter file.
"""

from __future__ import annotations

import math

from .errors import InputRangeError, unit_fraction

RPM = 2.0 * math.pi / 60.0  # rad/s per rpm


class EngineShaft:
    """The engine shaft of eq. 40 and the throttle clamp, shared by every engine model (the paper's
    polynomial engine, the table engine): a subclass gives ``J_e``, ``zeta_e`` and the torque curve."""

    J_e: float
    zeta_e: float

    def acceleration(self, omega: float, tau_e: float, clutch_torque: float, pump_torque: float) -> float:
        """d(omega_e)/dt [rad/s^2] of eq. 40 (slip state), tau_e from torque()."""
        return (tau_e - self.zeta_e * omega - clutch_torque - pump_torque) / self.J_e

    @staticmethod
    def check_throttle(throttle: float) -> float:
        """Throttle is clamped to [0, 1] (documented clamp); NaN is an error naming the input."""
        return unit_fraction(throttle, "engine input 'throttle'")


class Engine(EngineShaft):
    """Polynomial diesel engine with governor taper; one state, the shaft speed omega_e [rad/s]."""

    def __init__(self, params: dict):
        e = params["engine"]
        self.P_max = float(e["P_max"])
        self.Omega_0 = float(e["Omega_0_rpm"]) * RPM
        self.Omega_gov = float(e["Omega_gov_rpm"]) * RPM
        self.a, self.b, self.c = float(e["a"]), float(e["b"]), float(e["c"])
        self.chi = float(e["chi"])
        self.J_e = float(e["J_e"])
        self.zeta_e = float(e["zeta_e"])
        if self.J_e <= 0 or self.chi <= 0 or self.Omega_0 <= 0:
            raise InputRangeError("engine: J_e, chi and Omega_0_rpm must be positive")
        self._k = self.P_max / self.Omega_0

    def effective_throttle(self, omega: float, throttle: float) -> float:
        """Throttle after the governor taper of eq. 37 (max(0, .) instead of |.|)."""
        return throttle * math.tanh(max(0.0, self.Omega_gov - omega) / self.chi)

    def torque(self, omega: float, throttle: float) -> float:
        """Engine torque tau_e [N.m] at shaft speed omega [rad/s] and throttle [1] (eqs. 36-37)."""
        n = omega / self.Omega_0
        tau = self._k * (self.a + self.b * n - self.c * n * n)
        if tau <= 0.0:
            return 0.0
        return tau * throttle * math.tanh(max(0.0, self.Omega_gov - omega) / self.chi)
