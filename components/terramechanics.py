"""Track-terrain and sled-snow interaction (paper section 2.3, eqs. 22-33; Wong 2008).

Per track (left and right alike), with W = m_T g / 2 the normal load of one track:

* slip ratio  i = (r omega - v) / max(|r omega|, |v|): 1 - v/(r omega) when driving, r omega / v - 1 in skid.
  The max is smoothed, max(a, b) ~ (a + b + sqrt((a - b)^2 + eps^2)) / 2 with eps = v_eps_long, so i is
  continuous through standstill (i = 0 there) instead of dividing by zero.
* traction (eq. 22 with the Janosi-Hanamoto exponent e^(-i l / K); paper-notes item 5), extended into skid as
  an odd function of i:  F = (A c + W tan Phi) sign(i) (1 - K / (|i| l) (1 - e^(-|i| l / K))).
* sinkage and compaction resistance (eqs. 23-24) with Bekker's plate width b = the track width
  0.9144 m = A / l, not the 2.98 m track spacing (paper-notes item 6). They depend on W only, so they are
  constants of the vehicle and terrain. R_c opposes the track's motion: R = R_c tanh(v / v_eps_long).
* lateral resistance on each half-track segment (eq. 25), sign() smoothed as tanh(v_y,seg / v_eps_lat) and
  W the load of the segment (W/2): R_l = -tanh(v_y,seg / v_eps_lat) (mu_r + mu_z) W / 2, with
  mu_r = max(0, h_rho + m_rho ln rho) (eq. 26 with the sign that decreases with the turning radius;
  paper-notes item 7), rho = max(rho_min, |v_T| / |theta_dot|) at the CG; rho = inf (mu_r = 0) when
  theta_dot = 0.

Sled (eqs. 27-33): constant magnitude R_SD = eta m_B g N opposing the sled CG velocity expressed in frame 3;
|v_SD| is regularised as sqrt(v3x^2 + v3y^2 + v_eps_sled^2), so the force fades to zero at standstill.

Regularisation scales (section [regularisation], 0.01 m/s each) are far below operating speeds (0-4 m/s):
at 1 m/s, tanh(v/0.01) differs from sign(v) by 4e-87.
"""

from __future__ import annotations

import math

from .errors import ParameterError


class Terramechanics:
    """Bekker-Wong track forces and the sled resistance for one tractor-sled on one terrain."""

    def __init__(self, params: dict):
        b, t, s, reg = params["body"], params["terrain"], params["sled"], params["regularisation"]
        self.A = float(b["A"])
        self.l = float(b["l"])
        self.r = float(b["r"])
        self.bw = float(b["track_width"])
        g = float(b["g"])
        self.W = float(b["m_T"]) * g / 2.0
        self.n = float(t["n"])
        self.k_c = float(t["k_c"])
        self.k_phi = float(t["k_phi"])
        self.c = float(t["c"])
        self.phi = math.radians(float(t["phi_deg"]))
        self.K = float(t["K"])
        self.mu_z = float(t["mu_z"])
        self.m_rho = float(t["m_rho"])
        self.h_rho = float(t["h_rho"])
        self.rho_min = float(t["rho_min"])
        if self.m_rho >= 0.0:
            raise ParameterError(
                f"terrain.m_rho = {self.m_rho}: expected a negative slope (eq. 26, paper-notes item 7)"
            )
        # Turning radius beyond which mu_r = h_rho + m_rho ln(rho) would turn negative and is clipped to 0.
        self.rho_zero = math.exp(-self.h_rho / self.m_rho)
        self.eps_lat = float(reg["v_eps_lat"])
        self.eps_sled = float(reg["v_eps_sled"])
        self.eps_long = float(reg["v_eps_long"])
        self.F_max = self.A * self.c + self.W * math.tan(self.phi)
        modulus = self.k_c / self.bw + self.k_phi
        self.sinkage = ((self.W / self.A) / modulus) ** (1.0 / self.n)
        self.R_c = self.bw * modulus * self.sinkage ** (self.n + 1.0) / (self.n + 1.0)
        self.R_SD = float(s["eta"]) * float(s["m_B"]) * g * float(s["N"])
        self._lK = self.l / self.K
        self._eps_long2 = self.eps_long * self.eps_long
        self._eps_sled2 = self.eps_sled * self.eps_sled

    def slip(self, omega: float, v: float) -> float:
        """Slip ratio i [1] of a track with driver speed omega [rad/s] and ground speed v [m/s]."""
        rw = self.r * omega
        a, b = abs(rw), abs(v)
        den = 0.5 * (a + b + math.sqrt((a - b) * (a - b) + self._eps_long2))
        return (rw - v) / den

    def traction(self, i: float) -> float:
        """Traction F [N] of one track at slip i (eq. 22, odd in i)."""
        u = abs(i) * self._lK
        if u < 1e-6:
            shape = u * (0.5 - u / 6.0)  # series of 1 - (1 - e^-u)/u: the closed form cancels near 0
        else:
            shape = 1.0 + math.expm1(-u) / u
        return self.F_max * shape if i >= 0.0 else -self.F_max * shape

    def compaction_resistance(self, v: float) -> float:
        """Signed compaction resistance [N] of one track moving at v [m/s] (eq. 23), positive opposing +i1."""
        return self.R_c * math.tanh(v / self.eps_long)

    def lateral_coefficient(self, speed: float, yaw_rate: float) -> float:
        """mu_r(rho) + mu_z [1] at the CG turning radius rho = speed / |yaw_rate| (eq. 26)."""
        w = abs(yaw_rate)
        if speed >= w * self.rho_zero:  # also covers w == 0 (straight running): no division
            return self.mu_z
        rho = speed / w
        if rho < self.rho_min:
            rho = self.rho_min
        return self.h_rho + self.m_rho * math.log(rho) + self.mu_z

    def lateral_force(self, v_seg: float, mu: float) -> float:
        """Signed lateral resistance [N] along +j1 of one half-track segment moving sideways at v_seg."""
        return -math.tanh(v_seg / self.eps_lat) * mu * 0.5 * self.W

    def sled_resistance(self, v3x: float, v3y: float) -> tuple[float, float]:
        """(R_SD,x, R_SD,y) [N] in frame 3 opposing the sled CG velocity (eqs. 27-28, 32-33)."""
        k = -self.R_SD / math.sqrt(v3x * v3x + v3y * v3y + self._eps_sled2)
        return k * v3x, k * v3y
