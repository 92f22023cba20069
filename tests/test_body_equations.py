"""Checks of the generated body equations (components/body_equations.py).

The generated code is compared with a fresh sympy derivation, with the kinetic energy written
independently in numpy (mass matrix = Hessian of T; energy and momentum conservation of the
force-free system), with the typed Appendix A, and with its own regeneration.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from components import body_equations as be

PAPER = dict(m_T=25000.0, m_SD=80000.0, J_T=1.5e5, J_SD=3.98e6, L_TA=0.82, L_A=1.0, L_SD=21.0, L_TS=6.0)
MASS_PARAMS = ("m_T", "m_SD", "J_T", "J_SD", "L_TA", "L_A", "L_SD", "L_TS")
GENERATED = Path(be.__file__)


@pytest.fixture(scope="module")
def db():
    pytest.importorskip("sympy")
    from components.derivation import derive_body

    return derive_body


@pytest.fixture(scope="module")
def derivation(db):
    return db.derive()


def full_mass_matrix(phi, psi, p):
    upper = be.mass_matrix(phi, psi, *(p[k] for k in MASS_PARAMS))
    M = np.zeros((5, 5))
    M[np.triu_indices(5)] = upper
    return M + np.triu(M, 1).T


# ---------------------------------------------------------------------------------------------
# Kinematics written directly from eq. 5, independent of the derivation.


def unit_x(a):
    return np.array([np.cos(a), np.sin(a)])


def unit_y(a):
    return np.array([-np.sin(a), np.cos(a)])


def positions(q, p):
    X, Y, th, phi, psi = q
    r_T = np.array([X, Y])
    r_SD = r_T - p["L_TA"] * unit_x(th) - p["L_A"] * unit_x(th + phi) - (p["L_SD"] / 2 + p["L_TS"]) * unit_x(th + psi)
    return r_T, r_SD


def coordinate_rates(theta, body):
    vx, vy, thd, phid, psid = body
    return np.array([vx * np.cos(theta) - vy * np.sin(theta), vy * np.cos(theta) + vx * np.sin(theta), thd, phid, psid])


def kinetic_energy_from_positions(q, body, p, h=1e-5):
    """T with the CG velocities obtained by differencing the position vectors along q + s qdot."""
    qd = coordinate_rates(q[2], body)
    (rT_p, rSD_p), (rT_m, rSD_m) = positions(q + h * qd, p), positions(q - h * qd, p)
    v_T, v_SD = (rT_p - rT_m) / (2 * h), (rSD_p - rSD_m) / (2 * h)
    thd, psid = body[2], body[4]
    return 0.5 * (p["m_T"] * v_T @ v_T + p["J_T"] * thd**2 + p["m_SD"] * v_SD @ v_SD + p["J_SD"] * (thd + psid) ** 2)


def cg_velocities(q, body, p):
    """Closed-form CG velocities: d/dt of eq. 5 with d(i_k)/dt = (absolute rate) j_k."""
    th, phi, psi = q[2:5]
    _, _, thd, phid, psid = body
    v_T = coordinate_rates(th, body)[:2]
    v_SD = (
        v_T
        - p["L_TA"] * thd * unit_y(th)
        - p["L_A"] * (thd + phid) * unit_y(th + phi)
        - (p["L_SD"] / 2 + p["L_TS"]) * (thd + psid) * unit_y(th + psi)
    )
    return v_T, v_SD


def invariants(y, p):
    """Kinetic energy, linear momentum (frame 0) and angular momentum about the origin."""
    q, body = y[:5], y[5:]
    r_T, r_SD = positions(q, p)
    v_T, v_SD = cg_velocities(q, body, p)
    thd, psid = body[2], body[4]
    T = 0.5 * (p["m_T"] * v_T @ v_T + p["J_T"] * thd**2 + p["m_SD"] * v_SD @ v_SD + p["J_SD"] * (thd + psid) ** 2)
    momentum = p["m_T"] * v_T + p["m_SD"] * v_SD

    def cross(a, b):
        return a[0] * b[1] - a[1] * b[0]

    spin = p["m_T"] * cross(r_T, v_T) + p["J_T"] * thd + p["m_SD"] * cross(r_SD, v_SD) + p["J_SD"] * (thd + psid)
    return T, momentum, spin


# ---------------------------------------------------------------------------------------------
# 1. Generated code == fresh derivation


def random_case(rng):
    case = dict(
        phi=rng.uniform(-1.5, 1.5),
        psi=rng.uniform(-1.5, 1.5),
        vx=rng.uniform(-5, 5),
        vy=rng.uniform(-2, 2),
        thd=rng.uniform(-1, 1),
        phid=rng.uniform(-1, 1),
        psid=rng.uniform(-1, 1),
        m_T=rng.uniform(1e3, 1e5),
        m_SD=rng.uniform(1e3, 2e5),
        J_T=rng.uniform(1e4, 1e6),
        J_SD=rng.uniform(1e5, 1e7),
        L_TA=rng.uniform(0.1, 3),
        L_A=rng.uniform(0.2, 3),
        L_SD=rng.uniform(1, 30),
        L_TS=rng.uniform(0.5, 10),
        b=rng.uniform(1, 4),
        x_lat=rng.uniform(0.2, 2),
    )
    for name in ("F_L", "F_R", "R_L", "R_R", "R_lLF", "R_lLR", "R_lRF", "R_lRR", "R_SDx", "R_SDy"):
        case[name] = rng.uniform(-1e5, 1e5)
    return case


@pytest.mark.slow
def test_generated_code_equals_fresh_derivation(db, derivation):
    import sympy as sp

    S = derivation.symbols
    targets = [
        (be.mass_matrix, db.MASS_MATRIX_ARGS, [derivation.M[i, j] for i, j in db.UPPER_TRIANGLE]),
        (be.force_vector, db.FORCE_VECTOR_ARGS, list(derivation.B)),
        (be.sled_velocity_frame3, db.SLED_VELOCITY_ARGS, list(derivation.v3)),
    ]
    rng = np.random.default_rng(20170502)
    cases = [random_case(rng) for _ in range(20)]
    for func, args, exprs in targets:
        reference = sp.lambdify([S[a] for a in args], exprs, modules="math")
        for case in cases:
            values = [case[a] for a in args]
            got, want = np.array(func(*values)), np.array(reference(*values))
            assert got.shape == want.shape
            scale = np.max(np.abs(want))
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * scale, err_msg=func.__name__)


def test_generated_signatures(db):
    import inspect

    for func, args in (
        (be.mass_matrix, db.MASS_MATRIX_ARGS),
        (be.force_vector, db.FORCE_VECTOR_ARGS),
        (be.sled_velocity_frame3, db.SLED_VELOCITY_ARGS),
    ):
        assert tuple(inspect.signature(func).parameters) == args
    M = be.mass_matrix(0.3, -0.2, *(PAPER[k] for k in MASS_PARAMS))
    assert len(M) == 15 and all(type(m) is float for m in M)
    assert M[0] == M[5] == PAPER["m_T"] + PAPER["m_SD"] and M[1] == 0.0


# ---------------------------------------------------------------------------------------------
# 2. Mass matrix == Hessian of T in the body velocities, and SPD


@pytest.mark.parametrize("seed", range(5))
def test_mass_matrix_is_hessian_of_kinetic_energy(seed):
    rng = np.random.default_rng(seed)
    p = dict(PAPER) if seed == 0 else {k: PAPER[k] * rng.uniform(0.3, 3) for k in MASS_PARAMS}
    q = np.array(
        [
            rng.uniform(-50, 50),
            rng.uniform(-50, 50),
            rng.uniform(-np.pi, np.pi),
            rng.uniform(-1.4, 1.4),
            rng.uniform(-1.4, 1.4),
        ]
    )
    M = full_mass_matrix(q[3], q[4], p)

    # T is exactly quadratic in the body velocities, so a central second difference about zero
    # velocity is exact up to rounding for any step; unit steps keep the rounding small.
    h = 1.0
    E = np.eye(5) * h

    def T(v):
        return kinetic_energy_from_positions(q, v, p)

    H = np.empty((5, 5))
    for i in range(5):
        for j in range(5):
            H[i, j] = (T(E[i] + E[j]) - T(E[i] - E[j]) - T(E[j] - E[i]) + T(-E[i] - E[j])) / (4 * h * h)

    np.testing.assert_allclose(M, H, rtol=1e-6, atol=1e-6 * np.max(np.abs(M)))
    assert np.array_equal(M, M.T)
    assert np.all(np.linalg.eigvalsh(M) > 0)
    np.linalg.cholesky(M)


# ---------------------------------------------------------------------------------------------
# 3. Force-free motion conserves energy and momentum

ZERO_FORCES = (0.0,) * 10  # F_L, F_R, R_L, R_R, R_lLF, R_lLR, R_lRF, R_lRR, R_SDx, R_SDy


def force_free_rhs(p, extra_force=None):
    mass = tuple(p[k] for k in MASS_PARAMS)
    geometry = (p["m_T"], p["m_SD"], p["L_TA"], p["L_A"], p["L_SD"], p["L_TS"], 2.98, 0.8125)

    def rhs(t, y):
        X, Y, th, phi, psi, vx, vy, thd, phid, psid = y
        M = np.zeros((5, 5))
        M[np.triu_indices(5)] = be.mass_matrix(phi, psi, *mass)
        M = M + np.triu(M, 1).T
        B = np.array(be.force_vector(phi, psi, vx, vy, thd, phid, psid, *ZERO_FORCES, *geometry))
        if extra_force is not None:
            B = B + extra_force(y)
        a = np.linalg.solve(M, B)
        c, s = np.cos(th), np.sin(th)
        return np.concatenate(([vx * c - vy * s, vy * c + vx * s, thd, phid, psid], a))

    return rhs


Y0 = np.array([0.0, 0.0, 0.0, 0.2, -0.3, 3.0, 0.2, 0.3, -0.5, 0.4])


def integrate(p, t_end, extra_force=None):
    t_eval = np.linspace(0.0, t_end, 201)
    sol = solve_ivp(
        force_free_rhs(p, extra_force), (0.0, t_end), Y0, method="DOP853", rtol=1e-10, atol=1e-10, t_eval=t_eval
    )
    assert sol.success, sol.message
    return sol


def test_force_free_motion_conserves_energy_and_momentum():
    p = PAPER
    sol = integrate(p, 20.0)
    T0, p0, h0 = invariants(sol.y[:, 0], p)
    history = [invariants(y, p) for y in sol.y.T]
    T = np.array([e[0] for e in history])
    P = np.array([e[1] for e in history])
    H = np.array([e[2] for e in history])

    # The initial state makes the drawbar and sled swing through large angles, so conservation is
    # a test of the coupling terms and not of a near-steady state.
    assert np.ptp(sol.y[3]) > 0.1 and np.ptp(sol.y[4]) > 0.1
    assert np.max(np.abs(T / T0 - 1)) < 1e-7
    assert np.max(np.linalg.norm(P - p0, axis=1)) / np.linalg.norm(p0) < 1e-7
    spin_scale = (p["m_T"] + p["m_SD"]) * np.linalg.norm(Y0[5:7]) * (p["L_SD"] + p["L_TS"])
    assert np.max(np.abs(H - h0)) / spin_scale < 1e-7


def test_energy_check_detects_the_appendix_coriolis_typos():
    # A.17/A.18 as printed add m_T thd (vx - vy) to B1 and B2; the same check must catch that.
    p = PAPER

    def typo(y):
        return np.array([1.0, 1.0, 0.0, 0.0, 0.0]) * p["m_T"] * y[7] * (y[5] - y[6])

    sol = integrate(p, 2.0, typo)
    T0 = invariants(sol.y[:, 0], p)[0]
    drift = max(abs(invariants(y, p)[0] / T0 - 1) for y in sol.y.T)
    assert drift > 1e-4


# ---------------------------------------------------------------------------------------------
# 4. Appendix A: the docstring's discrepancy list is what the derivation finds


def docstring_classification():
    found = re.findall(r"^\* (A\.\d+|eq\. 29) \[(typo|reading)\]:", be.__doc__, flags=re.MULTILINE)
    labels = [label for label, _ in found]
    assert len(labels) == len(set(labels))
    return {label: kind for label, kind in found}


@pytest.mark.slow  # the sympy derivation (3 s) is made for these alone: the full suite runs them
def test_appendix_discrepancy_list_matches_derivation(db, derivation):
    listed = docstring_classification()
    typos = {k for k, v in listed.items() if v == "typo"}
    readings = {k for k, v in listed.items() if v == "reading"}
    assert typos == set(be.APPENDIX_A_TYPOS) and readings == set(be.APPENDIX_A_READINGS)
    assert {"A.16", "A.17", "A.18", "eq. 29"} <= typos
    assert {"A.7", "A.9", "A.19"} <= readings

    rows = db.compare(derivation)
    assert {r.label for r in rows} == set(db.APPENDIX_A)
    differing = {r.label for r in rows if not r.matches}
    assert differing == typos - {"eq. 29"}
    for r in rows:
        if r.label not in typos:
            assert r.matches, (r.label, r.entry, r.difference)


@pytest.mark.slow  # the sympy derivation (3 s) is made for these alone: the full suite runs them
def test_appendix_typos_are_what_the_docstring_says(db, derivation):
    import sympy as sp

    S = derivation.symbols
    diff = {(r.label, r.entry): r.difference for r in db.compare(derivation)}
    assert diff[("A.16", "M(6,6)")] == 0
    assert diff[("A.16", "M(6,7)")] == -S["J_S"]
    assert derivation.M_full[5, 6] == 0 and derivation.M_full[6, 6] == S["J_S"]
    coriolis = S["m_T"] * S["thd"] * (S["vy"] - S["vx"])
    assert sp.expand(diff[("A.17", "B(1,1)")] - coriolis) == 0
    assert sp.expand(diff[("A.18", "B(2,1)")] - coriolis) == 0


@pytest.mark.slow  # the sympy derivation (3 s) is made for these alone: the full suite runs them
def test_appendix_readings(db, derivation):
    S = derivation.symbols
    M = derivation.M_full
    assert M[1, 2] == M[2, 1] and M[1, 4] == M[4, 1]

    def a19(lever):
        return [r for r in db.compare(derivation, lever) if r.label == "A.19"][0]

    assert a19("l/4").matches
    assert not a19("l/2").matches
    assert derivation.B[2].has(S["x_lat"]) and not derivation.B[2].has(S["l"])


@pytest.mark.slow  # the sympy derivation (3 s) is made for these alone: the full suite runs them
def test_eq29_is_wrong_and_the_stated_corrections_fix_it(db, derivation):
    assert any(e != 0 for e in db.compare_eq29(derivation))
    assert all(e == 0 for e in db.compare_eq29(derivation, corrected=True))
    # Independent numeric check of sled_velocity_frame3 against the closed-form CG velocity.
    rng = np.random.default_rng(7)
    for _ in range(10):
        q = np.array([0.0, 0.0, rng.uniform(-3, 3), rng.uniform(-1, 1), rng.uniform(-1, 1)])
        body = rng.uniform(-2, 2, 5)
        _, v_SD = cg_velocities(q, body, PAPER)
        th3 = q[2] + q[4]
        v3 = be.sled_velocity_frame3(q[3], q[4], *body, *(PAPER[k] for k in ("L_TA", "L_A", "L_SD", "L_TS")))
        np.testing.assert_allclose(v3, [v_SD @ unit_x(th3), v_SD @ unit_y(th3)], rtol=1e-12, atol=1e-12)


# ---------------------------------------------------------------------------------------------
# 5. Regeneration is reproducible


@pytest.mark.slow  # the sympy derivation (3 s) is made for these alone: the full suite runs them
def test_generator_reproduces_committed_module(db, derivation, tmp_path):
    out = db.write_module(tmp_path / "body_equations.py", derivation)
    assert out.read_text(encoding="utf-8") == GENERATED.read_text(encoding="utf-8")
    header = GENERATED.read_text(encoding="utf-8").splitlines()[:3]
    assert any("GENERATED" in line for line in header)
    assert any(db.GENERATOR_COMMAND in line for line in header)
    assert "sympy" not in GENERATED.read_text(encoding="utf-8").split('"""', 2)[2]
