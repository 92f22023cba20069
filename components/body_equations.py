# GENERATED FILE - do not edit by hand.
# Written by `python -m components.derivation.derive_body` (components/derivation/derive_body.py);
# regenerate after changing the derivation.
"""Body dynamics of the tractor-drawbar-sled system: M(phi, psi) a = B (paper eqs. 1-21).

Generated from a sympy Lagrange derivation; see components/derivation/derive_body.py for the
model, frames and sign conventions. a = [vxd, vyd, thdd, phidd, psidd] (body accelerations of
the tractor in frame 1 and the rates of the drawbar and sled angles relative to frame 1).
Forces: F_L, F_R traction along +i1; R_L, R_R compaction resistance along -i1; R_lLF, R_lLR,
R_lRF, R_lRR signed lateral resistances along +j1 at +/-x_lat on the left (+b/2) and right
(-b/2) tracks; R_SDx, R_SDy sled resistance on i3, j3 at the sled CG.

The driver rows decouple and are not generated: J_S omegaLd = tau_L - F_L r - zeta omegaL and
J_S omegaRd = tau_R - F_R r - zeta omegaR (A.22-A.23, A.16 corrected).

mass_matrix() returns the upper triangle of the symmetric 5x5 body block row by row
(M11, M12, M13, M14, M15, M22, M23, M24, M25, M33, M34, M35, M44, M45, M55); M11 = M22 =
m_T + m_SD and M12 = 0. force_vector() returns B1..B5. sled_velocity_frame3() returns the
exact sled CG velocity on i3 and j3 (paper-notes item 12).

Discrepancies with Appendix A and eq. 29 (checked symbolically by the generator and by
tests/test_body_equations.py; "derived - printed" with x_lat = l/4):

* A.7 [reading]: prints "M(2,3) = 3,2 = ...": the symmetric partner M(3,2) is meant. Derived
  M(2,3) = M(3,2) equals the printed expression.
* A.9 [reading]: lists no symmetric partner. Derived M(5,2) = M(2,5), equal to the printed
  expression.
* A.16 [typo]: prints "M(6,6) = M(6,7) = J_S". Derived (used): M(6,6) = M(7,7) = J_S and M(6,7)
  = M(7,6) = 0; the two drivers are not inertially coupled. derived - printed = -J_S.
* A.17 [typo]: prints "+ thd m_T v_x". Derived (used): "+ thd m_T v_y", the same centripetal
  form as the "+ thd m_SD v_y" term; all other terms match. derived - printed = -m_T*thd*(vx -
  vy).
* A.18 [typo]: prints "- thd m_T v_y". Derived (used): "- thd m_T v_x", as the "- thd m_SD v_x"
  term; all other terms match. derived - printed = -m_T*thd*(vx - vy).
* A.19 [reading]: prints "1/4 IR_ILF - 1/4 IR_ILLR + 1/4 IR_IRF - 1/4 IR_IRR", OCR for (1/4) l
  (R_lLF - R_lLR + R_lRF - R_lRR). Derived: x_lat (R_lLF - R_lLR + R_lRF - R_lRR), so B(3,1)
  matches only with the lever x_lat = l/4 (the half-track centroid); eq. 14's l/2 does not.
  force_vector() takes x_lat as an argument (the project passes l/4).
* eq. 29 [typo]: the printed sled velocity drops theta_dot from the drawbar and sled rotation
  terms (phi and psi are relative to frame 1, so the absolute rates are thd + phid and thd +
  psid) and adds v_x i1 + v_y j1 without rotating it into frame 3. Derived (used,
  sled_velocity_frame3): v_SD . i3 and v_SD . j3 of the exact kinematics. derived - printed:
  v.i3 by L_A*thd*sin(phi - psi) + vx*cos(psi) - vx + vy*sin(psi); v.j3 by -(2*L_A*thd*cos(phi -
  psi) + L_SD*thd + 2*L_TS*thd + 2*vx*sin(psi) - 2*vy*cos(psi) + 2*vy)/2.

All other Appendix A entries (A.1-A.6, A.8, A.10-A.15, A.20-A.23) equal the derivation as
  printed.
"""
import math

APPENDIX_A_TYPOS = ('A.16', 'A.17', 'A.18', 'eq. 29')
APPENDIX_A_READINGS = ('A.7', 'A.9', 'A.19')


def mass_matrix(phi, psi, m_T, m_SD, J_T, J_SD, L_TA, L_A, L_SD, L_TS):
    """Upper triangle of the 5x5 body mass matrix, row by row (15 floats)."""
    x0 = m_SD + m_T
    x1 = L_A*m_SD
    x2 = x1*math.sin(phi)
    x3 = math.sin(psi)
    x4 = L_TS*m_SD
    x5 = L_SD*x3
    x6 = (0.5)*m_SD
    x7 = x3*x4 + x5*x6
    x8 = L_TA*m_SD
    x9 = math.cos(phi)
    x10 = x1*x9
    x11 = math.cos(psi)
    x12 = L_SD*x11
    x13 = x11*x4 + x12*x6
    x14 = L_A**2*m_SD
    x15 = x12*x8
    x16 = L_A*x8*x9
    x17 = L_TS*x11
    x18 = x17*x8
    x19 = x10*x12
    x20 = x2*x5
    x21 = x10*x17
    x22 = L_TS*x2*x3
    x23 = J_SD + (0.25)*L_SD**2*m_SD + L_SD*x4 + L_TS**2*m_SD
    x24 = (0.5)*x19 + (0.5)*x20 + x21 + x22
    return (
        x0,
        0.0,
        x2 + x7,
        x2,
        x7,
        x0,
        -x10 - x13 - x8,
        -x10,
        -x13,
        J_T + L_TA**2*m_SD + x14 + x15 + 2*x16 + 2*x18 + x19 + x20 + 2*x21 + 2*x22 + x23,
        x14 + x16 + x24,
        (0.5)*x15 + x18 + x23 + x24,
        x14,
        x24,
        x23,
    )


def force_vector(phi, psi, vx, vy, thd, phid, psid, F_L, F_R, R_L, R_R, R_lLF, R_lLR, R_lRF, R_lRR, R_SDx, R_SDy, m_T, m_SD, L_TA, L_A, L_SD, L_TS, b, x_lat):
    """Body force vector B1..B5 (5 floats)."""
    x0 = math.sin(psi)
    x1 = R_SDy*x0
    x2 = math.cos(psi)
    x3 = m_SD*thd**2
    x4 = L_TA*x3
    x5 = m_SD*thd
    x6 = psid*x5
    x7 = L_SD*x6
    x8 = x2*x7
    x9 = math.cos(phi)
    x10 = L_A*x9
    x11 = m_SD*phid**2
    x12 = x10*x11
    x13 = x10*x3
    x14 = L_TS*x2
    x15 = psid**2
    x16 = m_SD*x15
    x17 = x14*x16
    x18 = x14*x3
    x19 = phid*x5
    x20 = 2*x10
    x21 = x19*x20
    x22 = 2*x6
    x23 = x14*x22
    x24 = (0.5)*L_SD
    x25 = x2*x24
    x26 = x16*x25
    x27 = thd*vx
    x28 = m_SD*x27
    x29 = x0*x7
    x30 = math.sin(phi)
    x31 = L_A*x30
    x32 = x11*x31
    x33 = x3*x31
    x34 = L_TS*x0
    x35 = x16*x34
    x36 = x19*x31
    x37 = 2*x36
    x38 = x22*x34
    x39 = x0*x24
    x40 = x16*x39
    x41 = (0.5)*b
    x42 = R_SDx*x0
    x43 = R_SDy*x2
    x44 = x10*x42
    x45 = x10*x43
    x46 = x1*x31
    x47 = m_SD*thd*vy
    x48 = x17*x31
    x49 = x26*x31
    x50 = x31*x8
    x51 = x23*x31
    x52 = -L_SD*x0*x10*x19 + L_SD*x2*x36 - L_TS*R_SDy - R_SDy*x24 - x12*x34 - x12*x39 + x14*x28 + x14*x32 + x14*x37 - x21*x34 + x25*x28 + x25*x32 + x34*x47 + x39*x47
    x53 = -x13*x34 - x13*x39 + x18*x31 + x25*x33
    return (
        F_L + F_R - R_L - R_R + R_SDx*x2 + m_SD*thd*vy + m_T*thd*vy - x1 - x12 - x13 - x17 - x18 - x21 - x23 - x25*x3 - x26 - x4 - x8,
        R_SDx*x0 + R_SDy*x2 + R_lLF + R_lLR + R_lRF + R_lRR - m_T*x27 - x28 - x29 - x3*x34 - x3*x39 - x32 - x33 - x35 - x37 - x38 - x40,
        -F_L*x41 + F_R*x41 + L_TA*x28 + L_TA*x29 + L_TA*x32 + L_TA*x35 + L_TA*x37 + L_TA*x38 + L_TA*x40 - L_TA*x42 - L_TA*x43 + R_L*x41 - R_R*x41 + R_SDx*x2*x31 + R_lLF*x_lat - R_lLR*x_lat + R_lRF*x_lat - R_lRR*x_lat + x10*x28 + x10*x29 + x10*x35 + x10*x40 + x20*x34*x6 + x31*x47 - x44 - x45 - x46 - x48 - x49 - x50 - x51 + x52,
        L_A*L_SD*m_SD*psid*thd*x0*x9 + (0.5)*L_A*L_SD*m_SD*x0*x15*x9 + 2*L_A*L_TS*m_SD*psid*thd*x0*x9 + L_A*L_TS*m_SD*x0*x15*x9 + L_A*R_SDx*x2*x30 + L_A*m_SD*thd*vx*x9 + L_A*m_SD*thd*vy*x30 - x31*x4 - x44 - x45 - x46 - x48 - x49 - x50 - x51 - x53,
        -x34*x4 - x39*x4 + x52 + x53,
    )


def sled_velocity_frame3(phi, psi, vx, vy, thd, phid, psid, L_TA, L_A, L_SD, L_TS):
    """Sled CG velocity components (v . i3, v . j3)."""
    x0 = math.cos(psi)
    x1 = math.sin(psi)
    x2 = L_TA*thd
    x3 = L_A*phid
    x4 = math.sin(phi)
    x5 = x0*x4
    x6 = L_A*thd
    x7 = math.cos(phi)
    x8 = x1*x7
    x9 = (0.5)*L_SD
    x10 = x1*x4
    x11 = x0*x7
    return (
        vx*x0 + vy*x1 - x1*x2 + x3*x5 - x3*x8 + x5*x6 - x6*x8,
        -L_TS*psid - L_TS*thd - psid*x9 - thd*x9 - vx*x1 + vy*x0 - x0*x2 - x10*x3 - x10*x6 - x11*x3 - x11*x6,
    )
