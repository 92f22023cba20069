"""Lagrange derivation of the 7-DOF tractor-drawbar-sled body model and generator of its code.

The model is the one of section 2.2 of the paper (eqs. 1-21), with the resolutions of
``paper-notes.md`` (items 8-12):

* generalized coordinates q = [X, Y, theta, phi, psi, phiL, phiR]; frame 1 on the tractor CG at
  angle theta, frame 2 (drawbar, at the hitch) at theta + phi, frame 3 (sled) at theta + psi, each
  rotated from frame 0 by R(a) = [[cos a, sin a], [-sin a, cos a]] (eq. 6), so i_k = (cos a, sin a)
  and j_k = (-sin a, cos a) in frame 0;
* sled CG r_SD = r_T - L_TA i1 - L_A i2 - (L_SD/2 + L_TS) i3 (eq. 5), kinetic energy eqs. 3, 9-12;
* generalized forces by virtual work (eqs. 13-15), the lateral-resistance lever arm kept as the free
  symbol ``x_lat`` (eq. 14 prints l/2, A.19 and the project use l/4);
* Lagrange's equations in X, Y are rewritten with eqs. 16-19 and projected on i1 and j1, so that the
  unknowns are the body accelerations a = [vxd, vyd, thdd, phidd, psidd, omegaLd, omegaRd] and the
  system reads M(phi, psi) a = B(state, forces).

Running ``python -m components.derivation.derive_body [OUTPUT]`` derives the model, prints the
comparison with the typed Appendix A (and eq. 29) and writes the generated scalar-Python module
(default ``components/body_equations.py``).
"""

from __future__ import annotations

import argparse
import re
import sys
from dataclasses import dataclass
from pathlib import Path

import sympy as sp

GENERATOR_COMMAND = "python -m components.derivation.derive_body"
DEFAULT_OUTPUT = Path(__file__).resolve().parents[1] / "body_equations.py"

# Every scalar symbol of the model. Names double as the argument names of the generated functions
# and as the names used in the typed Appendix A expressions.
SYMBOL_NAMES = (
    # state: orientation angles and body velocities (eq. 20, rates of phiL/phiR named omegaL/omegaR)
    "theta",
    "phi",
    "psi",
    "vx",
    "vy",
    "thd",
    "phid",
    "psid",
    "omegaL",
    "omegaR",
    # body accelerations
    "vxd",
    "vyd",
    "thdd",
    "phidd",
    "psidd",
    "omegaLd",
    "omegaRd",
    # inertial and geometric parameters
    "m_T",
    "m_SD",
    "J_T",
    "J_SD",
    "J_S",
    "L_TA",
    "L_A",
    "L_SD",
    "L_TS",
    "b",
    "l",
    "x_lat",
    "r",
    "zeta",
    # applied forces and torques
    "F_L",
    "F_R",
    "R_L",
    "R_R",
    "R_lLF",
    "R_lLR",
    "R_lRF",
    "R_lRR",
    "R_SDx",
    "R_SDy",
    "tau_L",
    "tau_R",
)

BODY_ACCELERATIONS = ("vxd", "vyd", "thdd", "phidd", "psidd")
DRIVER_ACCELERATIONS = ("omegaLd", "omegaRd")

MASS_MATRIX_ARGS = ("phi", "psi", "m_T", "m_SD", "J_T", "J_SD", "L_TA", "L_A", "L_SD", "L_TS")
FORCE_VECTOR_ARGS = (
    "phi",
    "psi",
    "vx",
    "vy",
    "thd",
    "phid",
    "psid",
    "F_L",
    "F_R",
    "R_L",
    "R_R",
    "R_lLF",
    "R_lLR",
    "R_lRF",
    "R_lRR",
    "R_SDx",
    "R_SDy",
    "m_T",
    "m_SD",
    "L_TA",
    "L_A",
    "L_SD",
    "L_TS",
    "b",
    "x_lat",
)
SLED_VELOCITY_ARGS = ("phi", "psi", "vx", "vy", "thd", "phid", "psid", "L_TA", "L_A", "L_SD", "L_TS")

# Upper triangle of the 5x5 body block, row by row (0-based indices).
UPPER_TRIANGLE = tuple((i, j) for i in range(5) for j in range(i, 5))

# Appendix A of the paper, typed as printed. Key: equation label; value: (the entries the equation
# assigns, the printed right-hand side). Readings of OCR artefacts, all checked by compare():
#   A.7   prints "M(2,3) = 3,2 = ..."; the symmetric partner M(3,2) is read for "3,2".
#   A.19  prints "1/4 IR_ILF - 1/4 IR_ILLR + 1/4 IR_IRF - 1/4 IR_IRR", read as (1/4) l R_l..; the
#         upper-case R_SD,Y / R_SD,X are the R_SDy / R_SDx of the other entries.
#   A.22-23 write phi_dot_L, phi_dot_R for the driver rates, named omegaL, omegaR here.
APPENDIX_A: dict[str, tuple[tuple[str, ...], str]] = {
    "A.1": (("M(1,1)",), "m_SD + m_T"),
    "A.2": (("M(1,2)", "M(2,1)"), "0"),
    "A.3": (("M(1,3)", "M(3,1)"), "1/2*m_SD*(2*L_A*sin(phi) + L_SD*sin(psi) + 2*L_TS*sin(psi))"),
    "A.4": (("M(1,4)", "M(4,1)"), "L_A*m_SD*sin(phi)"),
    "A.5": (("M(1,5)", "M(5,1)"), "1/2*m_SD*sin(psi)*(L_SD + 2*L_TS)"),
    "A.6": (("M(2,2)",), "m_SD + m_T"),
    "A.7": (("M(2,3)", "M(3,2)"), "-1/2*m_SD*(2*L_TA + 2*L_A*cos(phi) + L_SD*cos(psi) + 2*L_TS*cos(psi))"),
    "A.8": (("M(2,4)", "M(4,2)"), "-L_A*m_SD*cos(phi)"),
    "A.9": (("M(2,5)",), "-1/2*m_SD*cos(psi)*(L_SD + 2*L_TS)"),
    "A.10": (
        ("M(3,3)",),
        "m_SD*L_TA**2 + 2*m_SD*cos(phi)*L_TA*L_A + m_SD*cos(psi)*L_TA*L_SD"
        " + 2*m_SD*cos(psi)*L_TA*L_TS + m_SD*L_A**2 + m_SD*cos(phi - psi)*L_A*L_SD"
        " + 2*m_SD*cos(phi - psi)*L_A*L_TS + 1/4*m_SD*L_SD**2 + m_SD*L_SD*L_TS"
        " + m_SD*L_TS**2 + J_SD + J_T",
    ),
    "A.11": (
        ("M(3,4)", "M(4,3)"),
        "1/2*(L_A*m_SD*(2*L_A + 2*L_TA*cos(phi) + L_SD*cos(phi - psi) + 2*L_TS*cos(phi - psi)))",
    ),
    "A.12": (
        ("M(3,5)", "M(5,3)"),
        "J_SD + 1/4*L_SD**2*m_SD + L_TS**2*m_SD + L_SD*L_TS*m_SD"
        " + 1/2*(L_TA*L_SD*m_SD*cos(psi)) + L_TA*L_TS*m_SD*cos(psi)"
        " + 1/2*L_A*L_SD*m_SD*cos(phi - psi) + L_A*L_TS*m_SD*cos(phi - psi)",
    ),
    "A.13": (("M(4,4)",), "L_A**2*m_SD"),
    "A.14": (("M(4,5)", "M(5,4)"), "1/2*L_A*m_SD*cos(phi - psi)*(L_SD + 2*L_TS)"),
    "A.15": (("M(5,5)",), "1/4*m_SD*L_SD**2 + m_SD*L_SD*L_TS + m_SD*L_TS**2 + J_SD"),
    "A.16": (("M(6,6)", "M(6,7)"), "J_S"),
    "A.17": (
        ("B(1,1)",),
        "F_L + F_R - R_L - R_R + R_SDx*cos(psi)"
        " - R_SDy*sin(psi) + thd*m_SD*vy + thd*m_T*vx"
        " - L_TA*thd**2*m_SD - phid**2*L_A*m_SD*cos(phi)"
        " - thd**2*L_A*m_SD*cos(phi) - 1/2*psid**2*L_SD*m_SD*cos(psi)"
        " - 1/2*thd**2*L_SD*m_SD*cos(psi) - psid**2*L_TS*m_SD*cos(psi)"
        " - thd**2*L_TS*m_SD*cos(psi) - 2*phid*thd*L_A*m_SD*cos(phi)"
        " - psid*thd*L_SD*m_SD*cos(psi) - 2*psid*thd*L_TS*m_SD*cos(psi)",
    ),
    "A.18": (
        ("B(2,1)",),
        "R_lLF + R_lLR + R_lRF + R_lRR + R_SDy*cos(psi)"
        " + R_SDx*sin(psi) - thd*m_SD*vx - thd*m_T*vy"
        " - phid**2*L_A*m_SD*sin(phi) - thd**2*L_A*m_SD*sin(phi)"
        " - 1/2*psid**2*L_SD*m_SD*sin(psi) - 1/2*thd**2*L_SD*m_SD*sin(psi)"
        " - psid**2*L_TS*m_SD*sin(psi) - thd**2*L_TS*m_SD*sin(psi)"
        " - 2*phid*thd*L_A*m_SD*sin(phi) - psid*thd*L_SD*m_SD*sin(psi)"
        " - 2*psid*thd*L_TS*m_SD*sin(psi)",
    ),
    "A.19": (
        ("B(3,1)",),
        "1/2*F_R*b - 1/2*F_L*b + 1/2*R_L*b - 1/2*R_R*b - 1/2*R_SDy*L_SD"
        " - R_SDy*L_TS + 1/4*l*R_lLF - 1/4*l*R_lLR + 1/4*l*R_lRF - 1/4*l*R_lRR"
        " - R_SDy*L_A*cos(phi - psi) + R_SDx*L_A*sin(phi - psi)"
        " - R_SDy*L_TA*cos(psi) - R_SDx*L_TA*sin(psi) + L_TA*thd*m_SD*vx"
        " + L_TA*phid**2*L_A*m_SD*sin(phi) + 1/2*L_TA*psid**2*L_SD*m_SD*sin(psi)"
        " + L_TA*psid**2*L_TS*m_SD*sin(psi) + 1/2*phid**2*L_A*L_SD*m_SD*sin(phi - psi)"
        " + phid**2*L_A*L_TS*m_SD*sin(phi - psi) - 1/2*psid**2*L_A*L_SD*m_SD*sin(phi - psi)"
        " - psid**2*L_A*L_TS*m_SD*sin(phi - psi) + thd*L_A*m_SD*vx*cos(phi)"
        " + 1/2*thd*L_SD*m_SD*vx*cos(psi) + thd*L_TS*m_SD*vx*cos(psi)"
        " + thd*L_A*m_SD*vy*sin(phi) + 1/2*thd*L_SD*m_SD*vy*sin(psi)"
        " + thd*L_TS*m_SD*vy*sin(psi) + 2*L_TA*phid*thd*L_A*m_SD*sin(phi)"
        " + L_TA*psid*thd*L_SD*m_SD*sin(psi) + 2*L_TA*psid*thd*L_TS*m_SD*sin(psi)"
        " + phid*thd*L_A*L_SD*m_SD*sin(phi - psi) + 2*phid*thd*L_A*L_TS*m_SD*sin(phi - psi)"
        " - psid*thd*L_A*L_SD*m_SD*sin(phi - psi) - 2*psid*thd*L_A*L_TS*m_SD*sin(phi - psi)",
    ),
    "A.20": (
        ("B(4,1)",),
        "-1/2*L_A*(2*R_SDy*cos(phi - psi) - 2*R_SDx*sin(phi - psi)"
        " + psid**2*L_SD*m_SD*sin(phi - psi) + thd**2*L_SD*m_SD*sin(phi - psi)"
        " + 2*psid**2*L_TS*m_SD*sin(phi - psi) + 2*thd**2*L_TS*m_SD*sin(phi - psi)"
        " - 2*thd*m_SD*vx*cos(phi) - 2*thd*m_SD*vy*sin(phi)"
        " + 2*L_TA*thd**2*m_SD*sin(phi) + 2*psid*thd*L_SD*m_SD*sin(phi - psi)"
        " + 4*psid*thd*L_TS*m_SD*sin(phi - psi))",
    ),
    "A.21": (
        ("B(5,1)",),
        "1/2*(L_SD + 2*L_TS)*(phid**2*L_A*m_SD*sin(phi - psi) - R_SDy"
        " + thd**2*L_A*m_SD*sin(phi - psi) + thd*m_SD*vx*cos(psi)"
        " + thd*m_SD*vy*sin(psi) - L_TA*thd**2*m_SD*sin(psi)"
        " + 2*phid*thd*L_A*m_SD*sin(phi - psi))",
    ),
    "A.22": (("B(6,1)",), "tau_L - F_L*r - zeta*omegaL"),
    "A.23": (("B(7,1)",), "tau_R - F_R*r - zeta*omegaR"),
}

# The project's lateral lever (paper-notes item 8) and eq. 14's, as used by the A.19 comparison.
LEVER_PROJECT = "l/4"
LEVER_EQ14 = "l/2"

# Discrepancies between the derivation and Appendix A / eq. 29, as they go into the generated
# docstring. "typo": the printed expression differs symbolically from the derivation; "reading":
# the printed expression matches once the OCR/notation is read as stated. compare() must confirm
# exactly this classification, otherwise the generator refuses to write the module.
DISCREPANCIES: dict[str, tuple[str, str]] = {
    "A.7": (
        "reading",
        'prints "M(2,3) = 3,2 = ...": the symmetric partner M(3,2) is meant. Derived '
        "M(2,3) = M(3,2) equals the printed expression.",
    ),
    "A.9": ("reading", "lists no symmetric partner. Derived M(5,2) = M(2,5), equal to the printed expression."),
    "A.16": (
        "typo",
        'prints "M(6,6) = M(6,7) = J_S". Derived (used): M(6,6) = M(7,7) = J_S and '
        "M(6,7) = M(7,6) = 0; the two drivers are not inertially coupled.",
    ),
    "A.17": (
        "typo",
        'prints "+ thd m_T v_x". Derived (used): "+ thd m_T v_y", the same centripetal form as '
        'the "+ thd m_SD v_y" term; all other terms match.',
    ),
    "A.18": (
        "typo",
        'prints "- thd m_T v_y". Derived (used): "- thd m_T v_x", as the "- thd m_SD v_x" term; all other terms match.',
    ),
    "A.19": (
        "reading",
        'prints "1/4 IR_ILF - 1/4 IR_ILLR + 1/4 IR_IRF - 1/4 IR_IRR", OCR for '
        "(1/4) l (R_lLF - R_lLR + R_lRF - R_lRR). Derived: x_lat (R_lLF - R_lLR + R_lRF - R_lRR), "
        "so B(3,1) matches only with the lever x_lat = l/4 (the half-track centroid); eq. 14's "
        "l/2 does not. force_vector() takes x_lat as an argument (the project passes l/4).",
    ),
    "eq. 29": (
        "typo",
        "the printed sled velocity drops theta_dot from the drawbar and sled rotation terms "
        "(phi and psi are relative to frame 1, so the absolute rates are thd + phid and "
        "thd + psid) and adds v_x i1 + v_y j1 without rotating it into frame 3. Derived "
        "(used, sled_velocity_frame3): v_SD . i3 and v_SD . j3 of the exact kinematics.",
    ),
}


def make_symbols() -> dict[str, sp.Symbol]:
    """Name -> real sympy Symbol for every name in SYMBOL_NAMES."""
    return {name: sp.Symbol(name, real=True) for name in SYMBOL_NAMES}


@dataclass(frozen=True)
class Derivation:
    """Result of derive(): body block (5x5, 5x1), full 7-DOF system, sled velocity in frame 3."""

    symbols: dict[str, sp.Symbol]
    M: sp.Matrix  # 5x5 body block of the mass matrix
    B: sp.Matrix  # 5x1 body block of the force vector
    v3: sp.Matrix  # 2x1 sled CG velocity components on i3, j3
    M_full: sp.Matrix  # 7x7, rows/columns ordered as the body accelerations
    B_full: sp.Matrix  # 7x1
    T: sp.Expr  # kinetic energy in body velocities (theta eliminated)


def _canonical(expr: sp.Expr, angles) -> sp.Expr:
    """Unique polynomial form in cos(a), sin(a) of each angle, with sin of degree <= 1.

    The monomials cos(a)^k and sin(a) cos(a)^k are linearly independent functions, so two
    trigonometric polynomials are equal exactly when these forms are identical. That makes both the
    elimination of theta and the comparison with Appendix A decidable without heuristic trigsimp.
    """
    e = sp.expand(sp.expand_trig(expr))
    for a in angles:
        s, c = sp.sin(a), sp.cos(a)
        e = e.replace(
            lambda x, s=s: x.is_Pow and x.base == s and x.exp.is_Integer and x.exp >= 2,
            lambda x, s=s, c=c: s ** (x.exp % 2) * (1 - c**2) ** (x.exp // 2),
        )
    return sp.expand(e)


def derive() -> Derivation:
    """Lagrange's equations (eqs. 1-15) in body velocities (eqs. 16-19), as M a = B.

    Raises RuntimeError if theta (or X, Y, phiL, phiR) survives the projection on frame 1, or if the
    equations are not linear in the accelerations: both would mean a modelling error.
    """
    S = make_symbols()
    g = S.__getitem__
    t = sp.Symbol("t", real=True)
    X, Y, th, ph, ps, pL, pR = (sp.Function(n, real=True)(t) for n in ("X", "Y", "theta", "phi", "psi", "phiL", "phiR"))
    q = [X, Y, th, ph, ps, pL, pR]

    def axes(a):
        return sp.Matrix([sp.cos(a), sp.sin(a)]), sp.Matrix([-sp.sin(a), sp.cos(a)])

    i1, j1 = axes(th)
    i2, _ = axes(th + ph)
    i3, j3 = axes(th + ps)
    c_sd = g("L_SD") / 2 + g("L_TS")

    r_T = sp.Matrix([X, Y])
    r_SD = r_T - g("L_TA") * i1 - g("L_A") * i2 - c_sd * i3
    v_T = r_T.diff(t)
    v_SD = r_SD.diff(t)
    thdot, psdot = th.diff(t), ps.diff(t)
    T = (
        g("m_T") * v_T.dot(v_T) / 2
        + g("J_T") * thdot**2 / 2
        + g("m_SD") * v_SD.dot(v_SD) / 2
        + g("J_SD") * (thdot + psdot) ** 2 / 2
        + g("J_S") * (pL.diff(t) ** 2 + pR.diff(t) ** 2) / 2
    )

    b2, xl, l2 = g("b") / 2, g("x_lat"), g("l") / 2
    # (force vector in frame 0, point of application) per eq. 14.
    point_forces = [
        (g("F_L") * i1, r_T + b2 * j1),
        (g("F_R") * i1, r_T - b2 * j1),
        (-g("R_L") * i1, r_T + l2 * i1 + b2 * j1),
        (-g("R_R") * i1, r_T + l2 * i1 - b2 * j1),
        (g("R_lLF") * j1, r_T + xl * i1 + b2 * j1),
        (g("R_lLR") * j1, r_T - xl * i1 + b2 * j1),
        (g("R_lRF") * j1, r_T + xl * i1 - b2 * j1),
        (g("R_lRR") * j1, r_T - xl * i1 - b2 * j1),
        (g("R_SDx") * i3 + g("R_SDy") * j3, r_SD),
    ]
    # Eq. 15: the driver torques act about j1 on phiL/phiR only (j1 . k1 = 0 for theta).
    torques = {
        pL: g("tau_L") - g("F_L") * g("r") - g("zeta") * pL.diff(t),
        pR: g("tau_R") - g("F_R") * g("r") - g("zeta") * pR.diff(t),
    }

    eoms = []
    for qj in q:
        Q = sum((F.dot(P.diff(qj)) for F, P in point_forces), sp.Integer(0)) + torques.get(qj, 0)
        qd = qj.diff(t)
        eoms.append(T.diff(qd).diff(t) - T.diff(qj) - Q)

    # Eqs. 16-19, with the relative angles and drivers renamed to body-velocity symbols.
    th_s, vx, vy, thd = g("theta"), g("vx"), g("vy"), g("thd")
    vxd, vyd = g("vxd"), g("vyd")
    c, s = sp.cos(th_s), sp.sin(th_s)
    to_body = {
        X.diff(t, 2): vxd * c - vyd * s - thd * (vy * c + vx * s),
        Y.diff(t, 2): vyd * c + vxd * s + thd * (vx * c - vy * s),
        X.diff(t): vx * c - vy * s,
        Y.diff(t): vy * c + vx * s,
        th.diff(t, 2): g("thdd"),
        th.diff(t): thd,
        ph.diff(t, 2): g("phidd"),
        ph.diff(t): g("phid"),
        ps.diff(t, 2): g("psidd"),
        ps.diff(t): g("psid"),
        pL.diff(t, 2): g("omegaLd"),
        pL.diff(t): g("omegaL"),
        pR.diff(t, 2): g("omegaRd"),
        pR.diff(t): g("omegaR"),
        th: th_s,
        ph: g("phi"),
        ps: g("psi"),
    }
    E = [e.xreplace(to_body) for e in eoms]
    E = [c * E[0] + s * E[1], -s * E[0] + c * E[1]] + E[2:]

    angles = (th_s, g("phi"), g("psi"))
    leftovers = {X, Y, pL, pR}

    def body_form(expr):
        e = _canonical(expr, angles)
        if e.has(th_s) or any(e.has(f) for f in leftovers) or e.has(sp.Derivative):
            raise RuntimeError(f"body-frame form still depends on theta or on X, Y, phiL, phiR: {e}")
        return e

    E = [body_form(e) for e in E]
    acc = [g(n) for n in BODY_ACCELERATIONS + DRIVER_ACCELERATIONS]
    M_full = sp.Matrix(E).jacobian(acc)
    zero_acc = {a: 0 for a in acc}
    B_full = sp.Matrix([-e.xreplace(zero_acc) for e in E])
    if M_full.free_symbols & set(acc):
        raise RuntimeError("equations of motion are not linear in the accelerations")
    residual = (M_full * sp.Matrix(acc) - B_full) - sp.Matrix(E)
    if any(sp.expand(r) != 0 for r in residual):
        raise RuntimeError("M a - B does not reproduce the equations of motion")

    body_velocity = v_SD.xreplace(to_body)
    v3 = sp.Matrix(
        [body_form(body_velocity.dot(i3.xreplace(to_body))), body_form(body_velocity.dot(j3.xreplace(to_body)))]
    )
    T_body = body_form(T.xreplace(to_body))

    return Derivation(symbols=S, M=M_full[:5, :5], B=B_full[:5, :], v3=v3, M_full=M_full, B_full=B_full, T=T_body)


# ---------------------------------------------------------------------------------------------
# Comparison with Appendix A and eq. 29


@dataclass(frozen=True)
class EntryComparison:
    label: str  # equation label, e.g. "A.17"
    entry: str  # e.g. "B(1,1)"
    difference: sp.Expr  # derived - printed, 0 when they agree

    @property
    def matches(self) -> bool:
        return self.difference == 0


def _angles(S):
    return (S["theta"], S["phi"], S["psi"])


def parse_printed(text: str, S: dict[str, sp.Symbol]) -> sp.Expr:
    local = dict(S)
    local.update(sin=sp.sin, cos=sp.cos)
    return sp.parse_expr(
        text,
        local_dict=local,
        global_dict={"Integer": sp.Integer, "Rational": sp.Rational, "Float": sp.Float, "Symbol": sp.Symbol},
    )


def derived_entry(d: Derivation, entry: str) -> sp.Expr:
    m = re.fullmatch(r"([MB])\((\d),(\d)\)", entry)
    if m is None:
        raise ValueError(f"not an Appendix A entry: {entry!r}")
    i, j = int(m.group(2)) - 1, int(m.group(3)) - 1
    return d.M_full[i, j] if m.group(1) == "M" else d.B_full[i, j]


def _readable(expr: sp.Expr) -> sp.Expr:
    # Differences are short; factoring turns the canonical polynomial into e.g. m_T*thd*(vx - vy).
    return sp.factor(sp.trigsimp(expr)) if expr != 0 else expr


def compare(d: Derivation, lever: str = LEVER_PROJECT) -> list[EntryComparison]:
    """Derived minus printed for every entry Appendix A assigns, with x_lat = lever."""
    S = d.symbols
    x_lat_value = parse_printed(lever, S)
    rows = []
    for label, (entries, text) in APPENDIX_A.items():
        printed = parse_printed(text, S)
        for entry in entries:
            derived = derived_entry(d, entry).xreplace({S["x_lat"]: x_lat_value})
            diff = _canonical(derived - printed, _angles(S))
            rows.append(EntryComparison(label, entry, _readable(diff)))
    return rows


def unprinted_entries(d: Derivation) -> list[tuple[str, sp.Expr]]:
    """Derived entries of the 7x7 system that Appendix A does not assign (implicitly or by typo)."""
    printed = {e for entries, _ in APPENDIX_A.values() for e in entries}
    rows = []
    for i in range(7):
        for j in range(7):
            name = f"M({i + 1},{j + 1})"
            if name not in printed:
                rows.append((name, d.M_full[i, j]))
    for i in range(7):
        name = f"B({i + 1},1)"
        if name not in printed:
            rows.append((name, d.B_full[i]))
    return rows


def eq29_velocity(S: dict[str, sp.Symbol], corrected: bool = False) -> sp.Matrix:
    """Eq. 29 read literally (frame-3 components), or with the two corrections of paper-notes 12.

    Literal: each term is taken in the frame its unit vectors belong to and brought to frame 3 by the
    printed R_3/1 = R(psi), R_3/2 = R(psi - phi); v_x i1 + v_y j1 carries no rotation, and the rates
    are theta_dot, phi_dot, psi_dot. Corrected: v_x i1 + v_y j1 rotated by R_3/1, and the absolute
    rates thd, thd + phid, thd + psid of frames 1, 2, 3.
    """

    def R(a):
        return sp.Matrix([[sp.cos(a), sp.sin(a), 0], [-sp.sin(a), sp.cos(a), 0], [0, 0, 1]])

    k = sp.Matrix([0, 0, 1])
    i = sp.Matrix([1, 0, 0])
    phi, psi, thd = S["phi"], S["psi"], S["thd"]
    rate2 = thd + S["phid"] if corrected else S["phid"]
    rate3 = thd + S["psid"] if corrected else S["psid"]
    v_tractor = sp.Matrix([S["vx"], S["vy"], 0])
    R31, R32 = R(psi), R(psi - phi)
    v = (
        (R31 * v_tractor if corrected else v_tractor)
        + R31 * (thd * k).cross(-S["L_TA"] * i)
        + R32 * (rate2 * k).cross(-S["L_A"] * i)
        + (rate3 * k).cross(-(S["L_SD"] / 2 + S["L_TS"]) * i)
    )
    return sp.Matrix(v[:2])


def compare_eq29(d: Derivation, corrected: bool = False) -> tuple[sp.Expr, sp.Expr]:
    """Derived minus eq. 29 for (v . i3, v . j3)."""
    S = d.symbols
    printed = eq29_velocity(S, corrected)
    return tuple(_readable(_canonical(d.v3[n] - printed[n], _angles(S))) for n in range(2))


def classification(d: Derivation) -> dict[str, str]:
    """Label -> "typo" / "reading" as established by the comparison (only labels with an issue)."""
    result = {}
    rows = compare(d)
    for label in APPENDIX_A:
        if any(not r.matches for r in rows if r.label == label):
            result[label] = "typo"
    if not all(r.matches for r in compare(d, LEVER_EQ14) if r.label == "A.19"):
        result.setdefault("A.19", "reading")
    # A.7/A.9 are readings when the entries they leave implicit follow from symmetry of the derivation.
    if "A.7" not in result and d.M_full[1, 2] == d.M_full[2, 1]:
        result["A.7"] = "reading"
    if "A.9" not in result and d.M_full[1, 4] == d.M_full[4, 1]:
        result["A.9"] = "reading"
    if any(e != 0 for e in compare_eq29(d)) and all(e == 0 for e in compare_eq29(d, corrected=True)):
        result["eq. 29"] = "typo"
    return result


def report(d: Derivation) -> str:
    lines = [f"Appendix A vs derivation (lateral lever x_lat = {LEVER_PROJECT}):"]
    for row in compare(d):
        status = "match" if row.matches else f"DIFFERS: derived - printed = {row.difference}"
        lines.append(f"  {row.label:5s} {row.entry:7s} {status}")
    lines.append(f"A.19 with eq. 14's lever x_lat = {LEVER_EQ14}:")
    for row in compare(d, LEVER_EQ14):
        if row.label == "A.19":
            status = "match" if row.matches else f"DIFFERS: derived - printed = {row.difference}"
            lines.append(f"  {row.label:5s} {row.entry:7s} {status}")
    lines.append("Derived entries that Appendix A does not print:")
    for name, value in unprinted_entries(d):
        lines.append(f"  {name:7s} = {value}")
    for corrected, title in ((False, "eq. 29 as printed"), (True, "eq. 29 corrected (R_3/1 v, absolute rates)")):
        dx, dy = compare_eq29(d, corrected)
        lines.append(f"Sled velocity, derived - {title}:")
        lines.append(f"  v.i3: {dx}")
        lines.append(f"  v.j3: {dy}")
    return "\n".join(lines)


def write_module(path: Path | str = DEFAULT_OUTPUT, derivation: Derivation | None = None) -> Path:
    """Write the generated module (the printer is in :mod:`.codegen`)."""
    from .codegen import write_module as write  # the code generator imports this module's tables

    return write(path, derivation)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "output",
        nargs="?",
        default=str(DEFAULT_OUTPUT),
        help="generated module (default: components/body_equations.py)",
    )
    args = parser.parse_args(argv)
    d = derive()
    print(report(d))
    path = write_module(args.output, d)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
