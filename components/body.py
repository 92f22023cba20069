"""Vehicle-terrain body: the 7-DOF tractor-drawbar-sled model on snow (paper sections 2.2-2.3, Appendix A).

States (eq. 20), SI: X, Y [m], theta [rad] (heading), phi [rad] (drawbar relative to the tractor),
psi [rad] (sled relative to the tractor), v_x, v_y [m/s] (tractor CG velocity in frame 1), theta_dot,
phi_dot, psi_dot [rad/s], omega_L, omega_R [rad/s] (drivers).

The equations of motion M a = B come from the sympy derivation in ``components/derivation/derive_body.py``
and its generated code ``components/body_equations.py`` (which lists where Appendix A differs from the
derivation). The two driver rows decouple: J_S omega_dot = tau - F r - zeta omega (A.22-A.23), and the 5x5
body block is symmetric positive definite, solved here by a written-out scalar Cholesky factorisation
(no numpy arrays per call: this runs hundreds of thousands of times per simulation).

Forces (``components/terramechanics.py``): traction F_L, F_R and compaction resistance R_L, R_R of each track
from its slip, lateral resistance on four half-track segments at +-x_lat (x_lat = l/4, paper-notes item 8;
``body.lateral_lever = "l/2"`` selects eq. 14's lever), the sled resistance in frame 3 from the exact sled
velocity (paper-notes item 12).

Inputs: sprocket_torque_left, sprocket_torque_right [N.m].
Outputs: x, y [m], heading [rad], vx, vy, speed [m/s], yaw_rate [rad/s], drawbar_angle, sled_angle [rad],
sprocket_speed_left/right [rad/s], slip_left/right [1], sinkage [m], traction_force_left/right [N].
"""

from __future__ import annotations

import math
import types

from . import body_equations as eq
from .errors import ParameterError
from .terramechanics import Terramechanics

STATE_NAMES = (
    "x",
    "y",
    "heading",
    "drawbar_angle",
    "sled_angle",
    "vx",
    "vy",
    "yaw_rate",
    "drawbar_rate",
    "sled_rate",
    "sprocket_speed_left",
    "sprocket_speed_right",
)
STATE_UNITS = ("m", "m", "rad", "rad", "rad", "m/s", "m/s", "rad/s", "rad/s", "rad/s", "rad/s", "rad/s")
N_STATES = len(STATE_NAMES)


def _bind(fn, constants):
    """``fn`` with its trailing parameters fixed to ``constants`` (as defaults of a copy of the function)."""
    return types.FunctionType(
        fn.__code__, fn.__globals__, fn.__name__, tuple(float(c) for c in constants), fn.__closure__
    )


def cholesky5(m):
    """The Cholesky factor L (M = L L^T) of the 5x5 symmetric positive definite matrix given by its upper
    triangle ``m`` (15 entries), as its lower triangle row by row (15 entries)."""
    m11, m12, m13, m14, m15, m22, m23, m24, m25, m33, m34, m35, m44, m45, m55 = m
    # Written out: a loop over 5x5 lists costs several times more in CPython.
    l11 = math.sqrt(m11)
    l21 = m12 / l11
    l31 = m13 / l11
    l41 = m14 / l11
    l51 = m15 / l11
    l22 = math.sqrt(m22 - l21 * l21)
    l32 = (m23 - l31 * l21) / l22
    l42 = (m24 - l41 * l21) / l22
    l52 = (m25 - l51 * l21) / l22
    l33 = math.sqrt(m33 - l31 * l31 - l32 * l32)
    l43 = (m34 - l41 * l31 - l42 * l32) / l33
    l53 = (m35 - l51 * l31 - l52 * l32) / l33
    l44 = math.sqrt(m44 - l41 * l41 - l42 * l42 - l43 * l43)
    l54 = (m45 - l51 * l41 - l52 * l42 - l53 * l43) / l44
    l55 = math.sqrt(m55 - l51 * l51 - l52 * l52 - l53 * l53 - l54 * l54)
    return l11, l21, l22, l31, l32, l33, l41, l42, l43, l44, l51, l52, l53, l54, l55


def solve_cholesky5(factor, b0, b1, b2, b3, b4):
    """Solve L L^T x = b for the factor of :func:`cholesky5`: forward, then back substitution."""
    l11, l21, l22, l31, l32, l33, l41, l42, l43, l44, l51, l52, l53, l54, l55 = factor
    y1 = b0 / l11
    y2 = (b1 - l21 * y1) / l22
    y3 = (b2 - l31 * y1 - l32 * y2) / l33
    y4 = (b3 - l41 * y1 - l42 * y2 - l43 * y3) / l44
    y5 = (b4 - l51 * y1 - l52 * y2 - l53 * y3 - l54 * y4) / l55
    x5 = y5 / l55
    x4 = (y4 - l54 * x5) / l44
    x3 = (y3 - l43 * x4 - l53 * x5) / l33
    x2 = (y2 - l32 * x3 - l42 * x4 - l52 * x5) / l22
    x1 = (y1 - l21 * x2 - l31 * x3 - l41 * x4 - l51 * x5) / l11
    return x1, x2, x3, x4, x5


def solve_spd5(m, b0, b1, b2, b3, b4):
    """Solve the 5x5 symmetric positive definite system given by its upper triangle ``m`` (15 entries)."""
    return solve_cholesky5(cholesky5(m), b0, b1, b2, b3, b4)


class Body:
    """Tractor + drawbar + sled on snow; 12 states (eq. 20).

    Use ``forces(state)`` first (it depends on the state only and sets the track and sled forces, which the
    clutch needs for eq. 47), then ``derivatives(state, tau_L, tau_R, out)``.
    """

    def __init__(self, params: dict):
        b = params["body"]
        self.terrain = Terramechanics(params)
        self.m_T, self.m_SD = float(b["m_T"]), float(b["m_SD"])
        self.J_T, self.J_SD, self.J_S = float(b["J_T"]), float(b["J_SD"]), float(b["J_S"])
        self.zeta = float(b["zeta"])
        self.b = float(b["b"])
        self.l = float(b["l"])
        self.r = float(b["r"])
        self.L_TA, self.L_A, self.L_SD, self.L_TS = (
            float(b["L_TA"]),
            float(b["L_A"]),
            float(b["L_SD"]),
            float(b["L_TS"]),
        )
        lever = b.get("lateral_lever", "l/4")
        if lever not in ("l/4", "l/2"):
            raise ParameterError(f"body.lateral_lever: expected 'l/4' or 'l/2', got {lever!r}")
        self.x_lat = self.l / 4.0 if lever == "l/4" else self.l / 2.0
        self._geom = (self.L_TA, self.L_A, self.L_SD, self.L_TS)
        # The generated functions with this body's constants bound as their trailing defaults: the same code,
        # without passing eight constant arguments on each of the ~10^5 calls per simulated minute.
        self._mass_matrix = _bind(eq.mass_matrix, (self.m_T, self.m_SD, self.J_T, self.J_SD, *self._geom))
        self._force_vector = _bind(eq.force_vector, (self.m_T, self.m_SD, *self._geom, self.b, self.x_lat))
        self._sled_velocity = _bind(eq.sled_velocity_frame3, self._geom)
        # Last evaluated forces (outputs and the clutch's eq. 47 read them).
        self.slip_left = self.slip_right = 0.0
        self.F_L = self.F_R = self.R_L = self.R_R = 0.0
        self.R_lF = self.R_lR = 0.0
        self.R_SDx = self.R_SDy = 0.0
        self._forces_of: list[float] | None = None  # the s[3:12] the attributes above were evaluated for
        self._rates_kept: tuple | None = None  # rates(): (s[2:12], rows 0-9, F_L, F_R) of the last state

    def forces(self, s) -> None:
        """Evaluate every terrain force for state ``s`` (12 values) and keep them as attributes.

        The forces depend on s[3:12] alone (the positions X, Y and the heading enter no force), and the same
        state is asked for again and again: the first ROS2 stage of a step reads the state whose outputs
        the step before read, and the Jacobian's columns start from that stage's. So the attributes are
        kept for the s[3:12] they were evaluated for, unless one of its values is zero: == is the same
        bits for every other float, but -0.0 == 0.0, and a lateral force's sign of zero follows its
        velocity's."""
        key = s[3:12]
        if type(key) is not list:  # a numpy array's slice is a view, and its == an array
            key = list(key)
        if key == self._forces_of:
            return
        t = self.terrain
        vx, vy, thd = s[5], s[6], s[7]
        half_b = 0.5 * self.b * thd
        v_left, v_right = vx - half_b, vx + half_b
        self.slip_left = i_L = t.slip(s[10], v_left)
        self.slip_right = i_R = t.slip(s[11], v_right)
        self.F_L = t.traction(i_L)
        self.F_R = t.traction(i_R)
        self.R_L = t.compaction_resistance(v_left)
        self.R_R = t.compaction_resistance(v_right)
        mu = t.lateral_coefficient(math.sqrt(vx * vx + vy * vy), thd)
        # Left and right segments at the same longitudinal position slide sideways at the same speed.
        self.R_lF = t.lateral_force(vy + thd * self.x_lat, mu)
        self.R_lR = t.lateral_force(vy - thd * self.x_lat, mu)
        v3x, v3y = self._sled_velocity(s[3], s[4], vx, vy, thd, s[8], s[9])
        self.R_SDx, self.R_SDy = t.sled_resistance(v3x, v3y)
        # only once all are set (a force that raised leaves nothing kept); a zero's sign is not compared
        self._forces_of = None if 0.0 in key else key

    def derivatives(self, s, tau_L: float, tau_R: float, out, offset: int = 0) -> None:
        """Write ds/dt for state ``s`` into ``out[offset:offset+12]``; call ``forces(s)`` first."""
        th, phi, psi = s[2], s[3], s[4]
        vx, vy, thd = s[5], s[6], s[7]
        c, sn = math.cos(th), math.sin(th)
        R_lF, R_lR = self.R_lF, self.R_lR
        B = self._force_vector(
            phi,
            psi,
            vx,
            vy,
            thd,
            s[8],
            s[9],
            self.F_L,
            self.F_R,
            self.R_L,
            self.R_R,
            R_lF,
            R_lR,
            R_lF,
            R_lR,
            self.R_SDx,
            self.R_SDy,
        )
        a = solve_cholesky5(cholesky5(self._mass_matrix(phi, psi)), *B)
        out[offset] = vx * c - vy * sn  # eq. 16
        out[offset + 1] = vy * c + vx * sn  # eq. 17
        out[offset + 2] = thd
        out[offset + 3] = s[8]
        out[offset + 4] = s[9]
        out[offset + 5] = a[0]
        out[offset + 6] = a[1]
        out[offset + 7] = a[2]
        out[offset + 8] = a[3]
        out[offset + 9] = a[4]
        out[offset + 10] = (tau_L - self.F_L * self.r - self.zeta * s[10]) / self.J_S  # A.22
        out[offset + 11] = (tau_R - self.F_R * self.r - self.zeta * s[11]) / self.J_S  # A.23

    def rates(self, s, tau_L: float, tau_R: float, out) -> None:
        """``forces(s)`` then ``derivatives(s, tau_L, tau_R, out)`` (12 values), the same floats, with what
        does not depend on the sprocket torques (every row but the drivers' A.22-A.23, and the tractions they
        read) kept for the s[2:12] of the last state asked, under forces()' rule for zeros. For the state a
        step starts from (``Integrators._first_stage``): a master iterating a step restores that state and
        steps again with other torques. On a kept state the force attributes are left as they were: every
        reader of them evaluates its own state first."""
        key = s[2:12]
        if type(key) is not list:  # as in forces()
            key = list(key)
        kept = self._rates_kept
        if kept is not None and kept[0] == key:
            _, rows, F_L, F_R = kept
            out[:10] = rows
            out[10] = (tau_L - F_L * self.r - self.zeta * s[10]) / self.J_S  # A.22, as derivatives()
            out[11] = (tau_R - F_R * self.r - self.zeta * s[11]) / self.J_S  # A.23
            return
        self.forces(s)
        self.derivatives(s, tau_L, tau_R, out)
        self._rates_kept = None if 0.0 in key else (key, out[:10], self.F_L, self.F_R)

    # States whose columns stiff_columns makes: the mass matrix and the heading's cos and sin do not depend
    # on them (X, Y, theta, phi, psi are the positions).
    VELOCITY_STATES = frozenset(range(5, 12))

    def stiff_columns(self, s, tau_L: float, tau_R: float, f0, stiff, gdt: float) -> list[tuple[float, ...]]:
        """For each state j of ``stiff`` (of VELOCITY_STATES), the forward difference
        ``gdt * (f(s + d e_j) - f0) / d``, d = 1e-7 (1 + |s_j|), of the derivatives f that :meth:`forces` and
        :meth:`derivatives` give, with ``f0`` = f(s): bit for bit the columns that perturbing the state and
        evaluating both again would give (tests/test_tractor.py), at about half the cost.

        What does not depend on the perturbed velocity is made once: the mass matrix and its Cholesky
        factor (functions of phi and psi), cos and sin of the heading; for a driver speed every force but
        that track's traction (its slip is the only force that driver's speed enters), for the lateral speed
        every force but the lateral ones and the sled's. The body's force attributes are left as the last
        full :meth:`forces` set them; every reader of them evaluates the forces of its own state first."""
        th, phi, psi = s[2], s[3], s[4]
        c, sn = math.cos(th), math.sin(th)
        factor = cholesky5(self._mass_matrix(phi, psi))
        t = self.terrain
        r, zeta, J_S = self.r, self.zeta, self.J_S
        self.forces(s)
        base = (self.F_L, self.F_R, self.R_L, self.R_R, self.R_lF, self.R_lR, self.R_SDx, self.R_SDy)
        g0, g1, g2, g3, g4, g5, g6, g7, g8, g9, g10, g11 = f0
        x = list(s)
        columns: list[tuple[float, ...]] = []
        for j in stiff:
            xj = x[j]
            d = 1e-7 * (1.0 + abs(xj))
            x[j] = xj + d
            vx, vy, thd = x[5], x[6], x[7]
            if j == 10:  # the left slip alone, as forces() computes it
                F_L = t.traction(t.slip(x[10], vx - 0.5 * self.b * thd))
                F_R, R_L, R_R, R_lF, R_lR, R_SDx, R_SDy = base[1:]
            elif j == 11:
                F_R = t.traction(t.slip(x[11], vx + 0.5 * self.b * thd))
                F_L, R_L, R_R, R_lF, R_lR, R_SDx, R_SDy = base[0], *base[2:]
            elif j == 6:  # the lateral speed enters the lateral forces and the sled's alone, as in forces()
                F_L, F_R, R_L, R_R = base[:4]
                mu = t.lateral_coefficient(math.sqrt(vx * vx + vy * vy), thd)
                R_lF = t.lateral_force(vy + thd * self.x_lat, mu)
                R_lR = t.lateral_force(vy - thd * self.x_lat, mu)
                R_SDx, R_SDy = t.sled_resistance(*self._sled_velocity(phi, psi, vx, vy, thd, x[8], x[9]))
            else:
                self.forces(x)
                F_L, F_R, R_L, R_R = self.F_L, self.F_R, self.R_L, self.R_R
                R_lF, R_lR, R_SDx, R_SDy = self.R_lF, self.R_lR, self.R_SDx, self.R_SDy
            a0, a1, a2, a3, a4 = solve_cholesky5(
                factor,
                *self._force_vector(
                    phi, psi, vx, vy, thd, x[8], x[9], F_L, F_R, R_L, R_R, R_lF, R_lR, R_lF, R_lR, R_SDx, R_SDy
                ),
            )
            scale = gdt / d
            # (f - f0) * scale row by row, f as derivatives() writes it at the perturbed state
            columns.append(
                (
                    (vx * c - vy * sn - g0) * scale,
                    (vy * c + vx * sn - g1) * scale,
                    (thd - g2) * scale,
                    (x[8] - g3) * scale,
                    (x[9] - g4) * scale,
                    (a0 - g5) * scale,
                    (a1 - g6) * scale,
                    (a2 - g7) * scale,
                    (a3 - g8) * scale,
                    (a4 - g9) * scale,
                    ((tau_L - F_L * r - zeta * x[10]) / J_S - g10) * scale,
                    ((tau_R - F_R * r - zeta * x[11]) / J_S - g11) * scale,
                )
            )
            x[j] = xj
        return columns

    def sled_position(self, s) -> tuple[float, float]:
        """Sled CG [X, Y] in frame 0 (eq. 5), for plots."""
        th = s[2]
        d = 0.5 * self.L_SD + self.L_TS
        return (
            s[0] - self.L_TA * math.cos(th) - self.L_A * math.cos(th + s[3]) - d * math.cos(th + s[4]),
            s[1] - self.L_TA * math.sin(th) - self.L_A * math.sin(th + s[3]) - d * math.sin(th + s[4]),
        )
