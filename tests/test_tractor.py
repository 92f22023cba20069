"""One tractor: body (components/body.py) + powertrain (components/tractor.py), integrated with scipy.

The steady states are checked against an independent solution of the hand-written straight-line equations
(eq. 22 traction, eqs. 23-24 compaction resistance, eq. 27 sled resistance, eqs. 36-37 engine torque, the
driver row A.22-A.23 and the static transmission eqs. 44, 54-55), found with scipy.optimize. Values of
components/parameters.toml, written out: m_T = 25000 kg, m_SD = 80000 kg, J_S = 300 kg m^2, zeta = 10 N m s,
r = 0.7851 m, A = 2.97 m^2, l = 3.25 m, b_track = 0.9144 m; default terrain c = 17.2 kPa, phi = 21.5 deg,
K = 0.03488 m, n = 1, k_c = 0, k_phi = 800 kN/m^3; sled eta m_B g N = 0.11 * 10000 * 9.81 * 8; engine
P_max = 424.4 kW at 1865 rpm, a, b, c = 0.6526, 1.6948, 1.3474, governor 2300 rpm, chi = 10 rad/s;
g_FD = 27.35316 and the 16 gear ratios.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from components.body import Body, solve_spd5
from components.errors import SimulationError
from components.parameters import load_parameters
from components.tractor import I_DEVIATION, I_OMEGA_E, I_PRESSURE, N_STATES, Tractor, trim

RPM = 2.0 * math.pi / 60.0
G = 9.81
M_T, M_SD, J_S, ZETA, R = 25000.0, 80000.0, 300.0, 10.0, 0.7851
A, L, B_TRACK = 2.97, 3.25, 0.9144
W = M_T * G / 2.0
C_SNOW, PHI, K_SHEAR, K_PHI = 17.2e3, math.radians(21.5), 0.03488, 800.0e3
R_SD = 0.11 * 10000.0 * G * 8
RATIOS = [
    8.44205,
    6.64811,
    5.25283,
    4.13660,
    3.47409,
    3.08571,
    2.73585,
    2.43000,
    2.16166,
    1.92000,
    1.70231,
    1.51200,
    1.26984,
    1.00000,
    0.79012,
    0.62222,
]
G_FD = 27.35316
# Absolute tolerances per state (15: 12 body, omega_e, P_h, d), as in components/monolithic.py.
ATOL = np.array((1e-6, 1e-6, 1e-8, 1e-8, 1e-8, 1e-7, 1e-7, 1e-8, 1e-8, 1e-8, 1e-7, 1e-7, 1e-6, 1.0, 1e-3))


# ------------------------------------------------------------------------------------------------------------
# hand-written straight-line equations


def hand_traction(i):
    return (A * C_SNOW + W * math.tan(PHI)) * (1.0 - K_SHEAR / (i * L) * (1.0 - math.exp(-i * L / K_SHEAR)))


def hand_compaction():
    z = (W / A) / K_PHI  # eq. 24 with n = 1, k_c = 0
    return B_TRACK * K_PHI * z**2 / 2.0  # eq. 23


def hand_engine_torque(omega_e, throttle):
    n = omega_e / (1865.0 * RPM)
    tau = 424.4e3 / (1865.0 * RPM) * (0.6526 + 1.6948 * n - 1.3474 * n * n)
    return max(0.0, throttle * math.tanh(max(0.0, (2300.0 - omega_e / RPM) * RPM) / 10.0) * tau)


def hand_steady_state(gear, throttle):
    """(v, omega, slip) of the straight-line steady state, or None when there is none.

    Longitudinal balance: 2 F(i) = 2 R_c + eta m_B g N    -> i (independent of the engine)
    Drivers:              r F(i) + zeta omega = 1/2 g_FD g tau_e(g g_FD omega)   -> omega (upper, stable root)
    Kinematics:           v = r omega (1 - i)
    """
    i = brentq(lambda s: 2 * hand_traction(s) - 2 * hand_compaction() - R_SD, 1e-9, 1.0, xtol=1e-15)
    g = RATIOS[gear - 1]

    def residual(w):
        return 0.5 * G_FD * g * hand_engine_torque(g * G_FD * w, throttle) - R * hand_traction(i) - ZETA * w

    # Scan down from the governor speed for the first sign change: the upper root, where the engine torque
    # falls with speed (the lower one, on the rising part of the torque curve, is unstable).
    w_gov = 2300.0 * RPM / (g * G_FD)
    grid = np.linspace(w_gov, 0.05 * w_gov, 4000)
    vals = [residual(w) for w in grid]
    for k in range(len(grid) - 1):
        if vals[k] < 0.0 <= vals[k + 1]:
            w = brentq(residual, grid[k + 1], grid[k], xtol=1e-14)
            return R * w * (1.0 - i), w, i
    return None


def ode(tractor):
    def f(t, y):
        dx = [0.0] * N_STATES
        tractor.rhs(y.tolist(), 0, dx)
        return dx

    return f


def test_parameter_file_matches_the_values_of_this_test(params):
    b, t = params["body"], params["terrain"]
    assert (b["m_T"], b["m_SD"], b["J_S"], b["zeta"], b["r"], b["A"], b["l"], b["track_width"]) == (
        M_T,
        M_SD,
        J_S,
        ZETA,
        R,
        A,
        L,
        B_TRACK,
    )
    assert (t["c"], t["phi_deg"], t["K"], t["n"], t["k_c"], t["k_phi"]) == (C_SNOW, 21.5, K_SHEAR, 1.0, 0.0, K_PHI)
    assert params["transmission"]["gear_ratios"] == RATIOS and params["transmission"]["g_FD"] == G_FD


# ------------------------------------------------------------------------------------------------------------
# solve_spd5


def test_solve_spd5_matches_numpy_on_random_spd_matrices():
    rng = np.random.default_rng(2024)
    iu = np.triu_indices(5)
    for k in range(300):
        Q = rng.normal(size=(5, 5))
        scale = 10.0 ** rng.uniform(-3, 6, size=5)  # badly scaled, like kg next to kg m^2
        M = (Q @ Q.T + 0.05 * np.eye(5)) * np.sqrt(np.outer(scale, scale))
        b = rng.normal(size=5) * np.sqrt(scale)
        x = np.array(solve_spd5(tuple(M[iu]), *b))
        ref = np.linalg.solve(M, b)
        assert np.allclose(x, ref, rtol=1e-8, atol=1e-12 * np.abs(ref).max()), k
        assert np.allclose(M @ x, b, rtol=1e-9, atol=1e-9 * np.abs(b).max())


def test_solve_spd5_on_the_body_mass_matrix(params):
    from components import body_equations as eq

    body = Body(params)
    iu = np.triu_indices(5)
    for phi, psi in [(0.0, 0.0), (0.3, -0.2), (-1.0, 0.8)]:
        m = eq.mass_matrix(phi, psi, body.m_T, body.m_SD, body.J_T, body.J_SD, *body._geom)
        M = np.zeros((5, 5))
        M[iu] = m
        M = M + np.triu(M, 1).T
        rhs = np.array([1e4, -2e3, 5e4, 1e3, -3e5])
        assert np.allclose(solve_spd5(m, *rhs), np.linalg.solve(M, rhs), rtol=1e-10)


# ------------------------------------------------------------------------------------------------------------
# the body's Jacobian columns

_velocity = st.floats(-20.0, 20.0, allow_nan=False)


@settings(max_examples=120, deadline=None)
@given(
    angles=st.tuples(*[st.floats(-1.2, 1.2, allow_nan=False)] * 3),
    rates=st.tuples(_velocity, st.floats(-3.0, 3.0), st.floats(-1.0, 1.0), st.floats(-2.0, 2.0), st.floats(-2.0, 2.0)),
    drivers=st.tuples(st.floats(-80.0, 80.0), st.floats(-80.0, 80.0)),
    torques=st.tuples(st.floats(-3e4, 3e4), st.floats(-3e4, 3e4)),
    stiff=st.sampled_from([(5, 6, 7, 10, 11), (10,), (11, 5), (8, 9, 6), (7, 10, 11, 9)]),
    terrain=st.sampled_from([None, "snow_sweden", "snow_us"]),
)
def test_the_bodys_jacobian_columns_are_the_forward_differences_bit_for_bit(
    angles, rates, drivers, torques, stiff, terrain
):
    """Body.stiff_columns (the mass matrix factored once, a driver's column from its own traction alone)
    gives the floats that perturbing the state and evaluating forces() and derivatives() again gives
    (the integrator's generic columns): at any state, on the stiff states the body uses and other
    subsets of its velocities, on three terrains."""
    from components.integrators import Integrators
    from components.models import BodyModel

    m = BodyModel(load_parameters(terrain=terrain))
    m.STIFF_STATES = stiff
    m.initialize(0.0)
    m.sprocket_torque_left, m.sprocket_torque_right = torques
    x = [10.0, -3.0, *angles, *rates, *drivers]
    f0 = [0.0] * 12
    m._derivatives(x, f0)
    gdt = 0.0341
    want = Integrators._stiff_columns(m, x, gdt, f0, [0.0] * 12)
    got = m._stiff_columns(list(x), gdt, f0, [0.0] * 12)
    assert [[v.hex() for v in col] for col in got] == [[v.hex() for v in col] for col in want]


# ------------------------------------------------------------------------------------------------------------
# body symmetry


def test_body_is_mirror_symmetric(params):
    # Mirroring about the X axis (Y, theta, phi, psi, v_y and all rates change sign; left and right swap) must
    # mirror the derivatives: no hidden handedness in the derivation or the terrain forces.
    body = Body(params)
    rng = np.random.default_rng(5)
    sign = np.array([1, -1, -1, -1, -1, 1, -1, -1, -1, -1, 1, 1], dtype=float)
    for _ in range(50):
        s = np.array(
            [
                rng.uniform(-50, 50),
                rng.uniform(-50, 50),
                rng.uniform(-3, 3),
                rng.uniform(-0.5, 0.5),
                rng.uniform(-0.5, 0.5),
                rng.uniform(0.5, 4),
                rng.uniform(-0.5, 0.5),
                rng.uniform(-0.3, 0.3),
                rng.uniform(-0.3, 0.3),
                rng.uniform(-0.3, 0.3),
                rng.uniform(1, 6),
                rng.uniform(1, 6),
            ]
        )
        tau_L, tau_R = rng.uniform(0, 4e4, size=2)
        m = s * sign
        m[10], m[11] = s[11], s[10]
        d1, d2 = [0.0] * 12, [0.0] * 12
        body.forces(list(s))
        body.derivatives(list(s), tau_L, tau_R, d1)
        body.forces(list(m))
        body.derivatives(list(m), tau_R, tau_L, d2)
        d1, d2 = np.array(d1), np.array(d2)
        expect = d1 * sign
        expect[10], expect[11] = d1[11], d1[10]
        assert np.allclose(d2, expect, rtol=1e-9, atol=1e-9)


_FORCES = ("slip_left", "slip_right", "F_L", "F_R", "R_L", "R_R", "R_lF", "R_lR", "R_SDx", "R_SDy")


def _forces_of(params, s) -> list[str]:
    """The forces of state ``s`` from a body that has evaluated nothing before, as the bits of their reprs."""
    fresh = Body(params)
    fresh.forces(list(s))
    return [repr(getattr(fresh, name)) for name in _FORCES]


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.floats(-3.0, 3.0), min_size=12, max_size=12),
    st.lists(st.booleans(), min_size=9, max_size=9),
    st.lists(st.integers(0, 2), min_size=1, max_size=6),
)
def test_the_forces_kept_for_a_state_are_those_of_that_state_to_the_bit(state, zeros, order):
    """Body.forces keeps what it evaluated for s[3:12] (unless a value there is zero): asked again for a
    state it saw just before, for another (also one that differs only in the sign of a zero velocity,
    which == does not see and the lateral forces' and slips' signs of zero follow), or for one whose
    position alone moved, it holds to the bit what a body that evaluated nothing before gives."""
    params = load_parameters()
    a, b = list(state), list(state)
    for i, zero in enumerate(zeros):  # where zeros says: 0.0 in a, -0.0 in b
        if zero:
            a[3 + i], b[3 + i] = 0.0, -0.0
    moved = list(a)
    moved[0] += 5.0  # X, Y and the heading enter no force
    moved[2] -= 0.5
    states = (a, b, moved)
    body = Body(params)
    for k in order:
        body.forces(list(states[k]))
        assert [repr(getattr(body, name)) for name in _FORCES] == _forces_of(params, states[k])


_NONZERO = st.floats(-3.0, 3.0).filter(lambda v: v != 0.0)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(_NONZERO, min_size=12, max_size=12),
    st.lists(st.lists(_NONZERO, min_size=12, max_size=12), max_size=2),
    st.lists(st.tuples(st.integers(0, 5), st.floats(-4e4, 4e4), st.floats(-4e4, 4e4)), max_size=8),
)
def test_the_rates_kept_for_a_state_are_forces_then_derivatives_to_the_bit(state, others, asks):
    """Body.rates, asked for states in any order with any sprocket torques (an iterated step starts again
    from the same state with other torques), writes what forces() then derivatives() of a body
    that evaluated nothing before write, to the bit: also for the same state turned (the heading enters
    eqs. 16-17, though no force) and for two that differ only in the sign of a zero yaw rate."""
    params = load_parameters()
    turned = list(state)
    turned[2] += 0.5
    plus, minus = list(state), list(state)
    plus[7], minus[7] = 0.0, -0.0
    states = [state, turned, plus, minus, *others]
    body = Body(params)
    every_pair = [(i, 1e4, 2e4) for i in (0, 1, 0, 2, 3, 2, 0)]  # each state right after each other kind
    for k, tau_L, tau_R in every_pair + asks:
        s = states[k % len(states)]
        got = [0.0] * 12
        body.rates(list(s), tau_L, tau_R, got)
        fresh = Body(params)
        want = [0.0] * 12
        fresh.forces(list(s))
        fresh.derivatives(list(s), tau_L, tau_R, want)
        assert [repr(v) for v in got] == [repr(v) for v in want], (k, s)


# ------------------------------------------------------------------------------------------------------------
# straight-line steady state


def test_trim_gear_9_against_the_hand_equations(params):
    v, w, i = hand_steady_state(9, 0.9)
    # default terrain: i = 1.413 %, v = 3.018 m/s at 2201.7 rpm
    assert (v, w * 2.16166 * G_FD / RPM, i) == pytest.approx((3.0181, 2201.7, 0.014132), rel=2e-4)
    x = trim(params, gear=9, throttle=0.9, x0=5.0, y0=-2.0, heading=0.3)
    assert x[5] == pytest.approx(v, rel=1e-5)
    assert x[10] == pytest.approx(w, rel=1e-5) and x[11] == x[10]
    assert x[I_OMEGA_E] == pytest.approx(2.16166 * G_FD * w, rel=1e-5)
    assert (x[0], x[1], x[2]) == (5.0, -2.0, 0.3)
    assert np.all(x[[3, 4, 6, 7, 8, 9, I_PRESSURE, I_DEVIATION]] == 0.0)
    tr = Tractor(params, gear=9)
    tr.set_commands(0.9, 0.0, 1.0)
    sig = tr.signals(list(x), 0)
    assert sig["body"]["slip_left"] == pytest.approx(i, rel=1e-3)
    # each track carries half the resistance: F = R_c + R_SD / 2 = 974.23 + 43164 N
    assert sig["body"]["traction_force_left"] == pytest.approx(hand_compaction() + R_SD / 2, rel=1e-5)


@pytest.mark.parametrize(
    "gear,throttle",
    [
        (1, 0.9),
        (3, 0.9),
        (5, 0.3),
        (9, 0.6),
        (10, 0.6),
        (12, 0.98),
        (13, 0.9),
        (14, 1.0),
        (6, 0.3),
        (12, 0.6),
        (14, 0.9),
        (16, 1.0),
    ],
)
def test_trim_in_other_gears_against_the_hand_equations(params, gear, throttle):
    hand = hand_steady_state(gear, throttle)
    if hand is None:
        # The engine cannot carry the load at any speed in this gear: no steady state.
        with pytest.raises(SimulationError, match="no straight-line steady state"):
            trim(params, gear=gear, throttle=throttle)
        return
    v, w, _ = hand
    x = trim(params, gear=gear, throttle=throttle)
    # The code regularises |v_SD| and the slip denominator over 0.01 m/s, which the hand equations do not:
    # a relative difference of order (0.01 m/s / v)^2, 1.3e-4 in gear 1 (0.62 m/s).
    tol = 1e-5 + (0.01 / v) ** 2
    assert x[5] == pytest.approx(v, rel=tol)
    assert x[10] == pytest.approx(w, rel=tol)


# scipy's finite-difference Jacobian grows its step factor without bound for the lateral states, whose
# derivatives stay exactly 0 on a straight run, until the factor overflows: a harmless warning of num_jac.
@pytest.mark.slow
@pytest.mark.filterwarnings("ignore:overflow encountered in multiply:RuntimeWarning")
def test_straight_run_settles_at_the_hand_steady_state(params):
    # Locked clutch, throttle 0.9, gear 9, no steering; start 10 % slower than the steady state.
    v, w, i = hand_steady_state(9, 0.9)
    tr = Tractor(params, gear=9, locked=True)
    tr.set_commands(0.9, 0.0, 1.0)
    x0 = np.zeros(N_STATES)
    x0[5], x0[10], x0[11] = 0.9 * v, 0.9 * w, 0.9 * w
    x0[I_OMEGA_E] = 2.16166 * G_FD * 0.9 * w
    sol = solve_ivp(ode(tr), (0.0, 60.0), x0, method="Radau", rtol=1e-7, atol=ATOL, t_eval=[1.0, 30.0, 60.0])
    assert sol.success
    end = sol.y[:, -1]
    assert end[5] == pytest.approx(v, rel=1e-5)
    assert end[10] == pytest.approx(w, rel=1e-5) and end[11] == pytest.approx(w, rel=1e-5)
    assert end[I_OMEGA_E] == pytest.approx(2.16166 * G_FD * w, rel=1e-5)  # eq. 41 kept by the slaved state
    assert 1.0 - end[5] / (R * end[10]) == pytest.approx(i, rel=2e-3)
    # still straight: no lateral motion, sled and drawbar aligned (round-off of order 1e-17 in the left/right
    # sums excites the lightly damped sled mode to a few 1e-9: physically zero)
    assert np.all(np.abs(sol.y[[1, 2, 3, 4, 6, 7], :]) < 1e-6)
    # X advanced by about v * 60 s (it started slower)
    assert 0.97 * v * 60.0 < end[0] < v * 60.0
    # equals the trim as well
    x_trim = trim(params, gear=9, throttle=0.9)
    assert np.allclose(end[[5, 10, 11, I_OMEGA_E]], x_trim[[5, 10, 11, I_OMEGA_E]], rtol=1e-5)
    # accelerating from the slower start: v rises monotonically to the steady state
    assert sol.y[5, 0] < sol.y[5, 1] <= v * (1 + 1e-6)


# ------------------------------------------------------------------------------------------------------------
# turning


@pytest.fixture(scope="module")
def turns():
    params = load_parameters()
    x0 = trim(params, gear=9, throttle=0.9)
    runs = {}
    for alpha in (30.0, -30.0):
        tr = Tractor(params, gear=9, locked=True)
        tr.set_commands(0.9, alpha, 1.0)
        runs[alpha] = solve_ivp(
            ode(tr), (0.0, 10.0), x0, method="Radau", rtol=1e-8, atol=ATOL, t_eval=np.linspace(0.0, 10.0, 201)
        )
    return runs


def test_positive_steering_turns_left_negative_right(turns):
    left, right = turns[30.0], turns[-30.0]
    assert left.success and right.success
    t = left.t
    late = t >= 1.0
    assert np.all(left.y[7, late] > 0.02)  # yaw rate, rad/s
    assert np.all(right.y[7, late] < -0.02)
    assert left.y[2, -1] > 0.5 and right.y[2, -1] < -0.5  # heading after 10 s [rad]
    assert np.all(left.y[I_PRESSURE, 1:] > 0.0) and np.all(right.y[I_PRESSURE, 1:] < 0.0)  # P_h sign = alpha sign
    assert np.all(left.y[11, late] > left.y[10, late])  # right driver faster in a left turn


def test_left_and_right_turns_are_mirror_images(turns):
    left, right = turns[30.0], turns[-30.0]
    assert np.allclose(left.y[7], -right.y[7], rtol=1e-6, atol=1e-9)
    assert np.allclose(left.y[I_PRESSURE], -right.y[I_PRESSURE], rtol=1e-6, atol=10.0)
    assert np.allclose(left.y[10], right.y[11], rtol=1e-7)
    assert np.allclose(left.y[5], right.y[5], rtol=1e-7)


def test_steady_turn_is_set_by_the_pump_motor_flow_balance(turns):
    # Held steering: P_h settles where pump and motor flows balance, omega_R - omega_L = D_P g_P omega_e /
    # (D_M g_ST) with D_P = 30/170 * 120e-6 m^3/rad (eq. 59 with dP/dt = 0): a speed-ratio steering.
    run = turns[30.0]
    y = run.y[:, -1]
    D_P = 30.0 / 170.0 * 120e-6
    dw_hand = D_P * 1.0 * y[I_OMEGA_E] / (105e-6 * 160.0)
    assert y[11] - y[10] == pytest.approx(dw_hand, rel=1e-3)
    # The track speed difference gives the kinematic yaw rate r (omega_R - omega_L) / b = 0.0764 rad/s with
    # no slip; the tracks slip sideways and longitudinally, so the real yaw rate is lower, but of that order.
    kinematic = R * dw_hand / 2.98
    assert 0.7 * kinematic < y[7] < kinematic
    # The drawbar and sled lag behind the tractor's left rotation: their angles relative to it are negative.
    assert y[3] < 0.0 and y[4] < 0.0


# ------------------------------------------------------------------------------------------------------------
# shifting a locked tractor


def test_apply_gear_slaves_engine_speed_and_starts_the_deviation(params):
    x = list(trim(params, gear=9, throttle=0.9))
    tr = Tractor(params, gear=9, locked=True)
    tr.set_commands(0.9, 0.0, 1.0)
    tau_in = tr.signals(x, 0)["clutch_transmission"]["clutch_torque"]
    w_e_old = x[I_OMEGA_E]
    assert tr.apply_gear(x, 0, 10) is True
    assert tr.apply_gear(x, 0, 10) is False
    # eq. 41 with the new ratio: the engine speed drops by g_10 / g_9 = 1.92 / 2.16166 at once (paper-notes 18)
    assert x[I_OMEGA_E] == pytest.approx(w_e_old * 1.92 / 2.16166, rel=1e-12)
    assert x[I_OMEGA_E] / RPM == pytest.approx(2201.70 * 1.92 / 2.16166, rel=1e-5)  # 1955.6 rpm
    assert x[I_DEVIATION] == pytest.approx((2.16166 - 1.92) * tau_in, rel=1e-12)


def test_update_clutch_unlocks_when_gamma_is_too_small(params):
    x = list(trim(params, gear=9, throttle=0.9))
    tr = Tractor(params, gear=9, locked=True)
    tr.set_commands(0.9, 0.0, 0.3)  # capacity 0.3 * 2200 = 660 N m
    slip, tau47, capacity = tr.clutch_quantities(x, 0)
    assert slip == 0.0 and capacity == pytest.approx(660.0)
    # eq. 47 at the trim: (150 tau_e + 15 tau_load) / 165 with tau_load = 2 F r / (g g_FD)
    sig = tr.signals(x, 0)
    tau_load = 2 * (hand_compaction() + R_SD / 2) * R / (2.16166 * G_FD)
    assert tau47 == pytest.approx((150 * sig["engine"]["torque"] + 15 * tau_load) / 165, rel=1e-5)
    assert tr.update_clutch(x, 0) is True and not tr.ct.locked
    assert x[I_OMEGA_E] == pytest.approx(tr.ct.input_speed(x[10], x[11]), rel=1e-15)


# ------------------------------------------------------------------------------------------------------------
# coasting: dissipation


@pytest.mark.parametrize("locked", [True, False])
def test_coast_with_throttle_zero_dissipates_to_rest(params, locked):
    x0 = trim(params, gear=9, throttle=0.9)
    tr = Tractor(params, gear=9, locked=locked)
    tr.set_commands(0.0, 0.0, 1.0)
    t = np.linspace(0.0, 12.0, 241)
    sol = solve_ivp(ode(tr), (0.0, 12.0), x0, method="Radau", rtol=1e-8, atol=ATOL, t_eval=t)
    assert sol.success
    v, w, w_e = sol.y[5], sol.y[10], sol.y[I_OMEGA_E]
    # Straight motion: kinetic energy of tractor + sled, the two drivers and (unlocked) the engine shaft;
    # with a locked clutch the engine inertia is not part of the model (Table 1 stick mode, paper-notes 18).
    ke = 0.5 * (M_T + M_SD) * v**2 + 2 * 0.5 * J_S * w**2 + (0.0 if locked else 0.5 * 15.0 * w_e**2)
    assert np.all(np.diff(ke) <= 1e-9 * ke[0])  # never gains energy
    assert ke[-1] < 1e-12 * ke[0]
    assert abs(v[-1]) < 1e-6 and abs(w[-1]) < 1e-6
    assert np.all(v > -1e-6)  # comes to rest, does not reverse
    if locked:
        # Deceleration while moving: tracks skid, drivers are slaved to the ground speed; with the sled and
        # compaction resistance constant, dv/dt = -(R_SD + 2 R_c) / (m_T + m_SD + 2 J_S / r^2) = -0.8324 m/s^2
        # (the driver damping adds 2 zeta omega / r / M < 0.1 %).
        decel = (R_SD + 2 * hand_compaction()) / (M_T + M_SD + 2 * J_S / R**2)
        assert decel == pytest.approx(0.8324, rel=1e-3)
        mid = (t >= 0.5) & (t <= 3.0)
        measured = -np.polyfit(t[mid], v[mid], 1)[0]
        assert measured == pytest.approx(decel, rel=0.01)
        stop_time = t[np.argmax(v < 1e-3)]
        assert stop_time == pytest.approx(3.0181 / decel, abs=0.15)  # 3.63 s
