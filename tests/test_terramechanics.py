"""Track-terrain and sled-snow forces (components/terramechanics.py): eqs. 22-28 by hand (Bekker-Wong).

Vehicle values of components/parameters.toml used by hand: m_T = 25000 kg (W = m_T g / 2 = 122625 N per track),
A = 2.97 m^2, l = 3.25 m, track width b = 0.9144 m (the "b" of eqs. 23-24, paper-notes item 6), r = 0.7851 m,
g = 9.81 m/s^2; sled eta = 0.11, m_B = 10000 kg, N = 8; lateral m_rho = -0.0433, h_rho = 0.3004, rho_min = 0.01 m.
Terrains: the default [terrain] and Wong's three snow presets (Theory of Ground Vehicles, Table 2.3).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.optimize import brentq

from components.errors import ParameterError, SimulationError
from components.parameters import load_parameters
from components.terramechanics import Terramechanics
from components.tractor import trim

G = 9.81
W = 25000.0 * G / 2.0  # 122625 N
A, L, B_TRACK, R = 2.97, 3.25, 0.9144, 0.7851
R_SD = 0.11 * 10000.0 * G * 8  # 86328 N

# name: (n, k_c [N/m^(n+1)], k_phi [N/m^(n+2)], c [Pa], phi [deg], K [m])
TERRAINS = {
    None: (1.0, 0.0, 800.0e3, 17.2e3, 21.5, 0.03488),
    "snow_us": (1.6, 4.37e3, 196.72e3, 1.03e3, 19.7, 0.035),
    "snow_us_harrison": (1.6, 2.49e3, 245.90e3, 0.62e3, 23.2, 0.035),
    "snow_sweden": (1.44, 10.55e3, 66.08e3, 6.0e3, 20.7, 0.035),
}
# Hand results (eqs. 22-24 evaluated with a calculator): sinkage z [m], R_c [N], F_max = A c + W tan(phi) [N].
HAND = {
    None: (0.051610, 974.23, 99387.3),
    "snow_us": (0.37129, 5391.4, 46965.2),
    "snow_us_harrison": (0.32559, 4727.8, 54398.5),
    "snow_sweden": (0.64510, 9981.5, 64156.1),
}


def terramechanics(terrain=None):
    return Terramechanics(load_parameters(terrain=terrain))


def hand_traction(i, c, phi_deg, K):
    """Eq. 22 with the Janosi-Hanamoto exponent e^(-i l / K) (paper-notes item 5), for i > 0."""
    return (A * c + W * math.tan(math.radians(phi_deg))) * (1.0 - K / (i * L) * (1.0 - math.exp(-i * L / K)))


def test_parameter_file_matches_the_values_of_this_test(params):
    b, s, t = params["body"], params["sled"], params["terrain"]
    assert (b["m_T"], b["A"], b["l"], b["track_width"], b["r"], b["g"]) == (25000.0, A, L, B_TRACK, R, G)
    assert (s["eta"], s["m_B"], s["N"]) == (0.11, 10000.0, 8)
    assert (t["m_rho"], t["h_rho"], t["rho_min"], t["mu_z"]) == (-0.0433, 0.3004, 0.01, 0.0)
    for name, (n, k_c, k_phi, c, phi, K) in TERRAINS.items():
        t = load_parameters(terrain=name)["terrain"]
        assert (t["n"], t["k_c"], t["k_phi"], t["c"], t["phi_deg"], t["K"]) == (n, k_c, k_phi, c, phi, K)


# ------------------------------------------------------------------------------------------------------------
# traction (eq. 22)


# Default terrain, F_max = 2.97 * 17200 + 122625 * tan(21.5 deg) = 51084 + 48303.3 = 99387.3 N, l/K = 93.177:
#   i = 0.01: 1 - (1 - e^-0.93177) / 0.93177 = 0.349469 -> 34732.8 N
#   i = 0.05: 1 - (1 - e^-4.6588) / 4.6588   = 0.787388 -> 78256.4 N
#   i = 0.2:  1 - (1 - e^-18.635) / 18.635   = 0.946338 -> 94054.0 N
#   i = 1.0:  1 - (1 - e^-93.177) / 93.177   = 0.989268 -> 98320.6 N
@pytest.mark.parametrize("i,hand", [(0.01, 34732.8), (0.05, 78256.4), (0.2, 94054.0), (1.0, 98320.6)])
def test_traction_default_terrain_by_hand(i, hand):
    t = terramechanics()
    assert t.F_max == pytest.approx(99387.3, rel=1e-6)
    assert t.traction(i) == pytest.approx(hand, rel=2e-6)
    assert t.traction(i) == pytest.approx(hand_traction(i, 17.2e3, 21.5, 0.03488), rel=1e-12)


@pytest.mark.parametrize("name", list(TERRAINS))
@pytest.mark.parametrize("i", [1e-4, 0.01, 0.05, 0.2, 1.0])
def test_traction_every_terrain(name, i):
    n, k_c, k_phi, c, phi, K = TERRAINS[name]
    t = terramechanics(name)
    assert t.F_max == pytest.approx(HAND[name][2], rel=1e-6)
    assert t.traction(i) == pytest.approx(hand_traction(i, c, phi, K), rel=1e-9)


def test_traction_equals_the_mean_shear_of_janosi_hanamoto_over_the_track():
    # Eq. 22 is the average over the contact length of tau(x) = tau_max (1 - e^(-j/K)), with shear
    # displacement j = i x: F = (A c + W tan phi) / l * int_0^l (1 - e^(-i x / K)) dx. Checked with scipy quad.
    t = terramechanics()
    for i in (0.003, 0.02, 0.3):
        mean, _ = quad(lambda x, i=i: 1.0 - math.exp(-i * x / t.K), 0.0, L)
        assert t.traction(i) == pytest.approx(t.F_max * mean / L, rel=1e-9)


def test_traction_is_odd_monotone_continuous_and_below_its_limit():
    t = terramechanics()
    i = np.concatenate([-np.logspace(0, -9, 300), [0.0], np.logspace(-9, 0, 300)])
    F = np.array([t.traction(x) for x in i])
    assert t.traction(0.0) == 0.0
    assert np.all(np.diff(F) > 0.0)  # strictly increasing in i
    assert np.all(np.abs(F) < t.F_max)  # never reaches A c + W tan(phi)
    for x in (1e-7, 1e-6, 1e-5, 0.03, 0.5):  # skid: odd extension
        assert t.traction(-x) == -t.traction(x)
    # Near 0 (series branch below i l / K = 1e-6) F ~ F_max i l / (2 K): continuous and with the right slope.
    for x in (1e-9, 1.07e-8, 1.08e-8, 1e-7):
        assert t.traction(x) == pytest.approx(t.F_max * (x * L / t.K) / 2 * (1 - x * L / t.K / 3), rel=1e-6)


# ------------------------------------------------------------------------------------------------------------
# sinkage and compaction resistance (eqs. 23-24)


@pytest.mark.parametrize("name", list(TERRAINS))
def test_sinkage_and_compaction_resistance(name):
    n, k_c, k_phi, c, phi, K = TERRAINS[name]
    t = terramechanics(name)
    modulus = k_c / B_TRACK + k_phi
    z = ((W / A) / modulus) ** (1.0 / n)  # eq. 24
    R_c = B_TRACK * modulus * z ** (n + 1.0) / (n + 1.0)  # eq. 23
    assert t.sinkage == pytest.approx(z, rel=1e-12)
    assert t.R_c == pytest.approx(R_c, rel=1e-12)
    assert (t.sinkage, t.R_c) == pytest.approx(HAND[name][:2], rel=2e-5)
    # R_c is the work of pressing the track width into the snow to depth z, per unit length travelled:
    # R_c = b int_0^z (k_c / b + k_phi) s^n ds (Bekker).
    work, _ = quad(lambda s: B_TRACK * modulus * s**n, 0.0, z)
    assert t.R_c == pytest.approx(work, rel=1e-9)


def test_compaction_resistance_uses_track_width_not_track_spacing():
    # With the 2.98 m track spacing as b (eqs. 23-24 read literally) R_c would differ: the default terrain has
    # k_c = 0, so z is the same, but R_c scales with b: 974.2 N * 2.98 / 0.9144 = 3175 N.
    t = terramechanics()
    assert t.R_c == pytest.approx(0.9144 * 800e3 * (41287.879 / 800e3) ** 2 / 2, rel=1e-6)
    assert t.R_c < 1000.0


def test_compaction_resistance_opposes_motion():
    t = terramechanics()
    assert t.compaction_resistance(3.0) == pytest.approx(974.23, rel=1e-5)
    assert t.compaction_resistance(-3.0) == pytest.approx(-974.23, rel=1e-5)
    assert t.compaction_resistance(0.0) == 0.0
    assert abs(t.compaction_resistance(0.001)) < 0.1 * t.R_c  # fades inside the 0.01 m/s regularisation


# ------------------------------------------------------------------------------------------------------------
# slip ratio


@pytest.mark.parametrize(
    "omega,v,hand",
    [
        (4.0, 2.8, 1.0 - 2.8 / (0.7851 * 4.0)),  # driving: 1 - v / (r omega) = 0.108394
        (3.89935, 3.01811, 1.0 - 3.01811 / (0.7851 * 3.89935)),
        (2.0, 2.0, 0.7851 * 2.0 / 2.0 - 1.0),  # r omega < v: skid, -0.21490
        (3.0, 2.8, 0.7851 * 3.0 / 2.8 - 1.0),  # skid: r omega / v - 1 = -0.158821
        (0.0, 1.5, -1.0),  # locked tracks sliding: full skid
        (5.0, 0.0, 1.0),  # spinning on the spot: full slip
        (-4.0, -2.8, -(1.0 - 2.8 / (0.7851 * 4.0))),  # reversing: traction points backwards
    ],
)
def test_slip_ratio_definitions(omega, v, hand):
    t = terramechanics()
    # The max(r omega, v) of the denominator is smoothed over 0.01 m/s: a relative error below 3e-5 here.
    assert t.slip(omega, v) == pytest.approx(hand, rel=3e-5, abs=3e-5)


def test_slip_ratio_at_standstill_is_zero_and_continuous():
    t = terramechanics()
    assert t.slip(0.0, 0.0) == 0.0
    for eps in (1e-9, 1e-6):
        assert abs(t.slip(eps, 0.0)) < 1e-3 and abs(t.slip(0.0, eps)) < 1e-3
    # bounded: |i| <= 1 while the driver and the ground speed have the same sign (with opposite signs, a
    # track spinning against the motion, |i| = (|r omega| + |v|) / max(...) lies between 1 and 2)
    rng = np.random.default_rng(3)
    for omega, v in rng.uniform(-6, 6, size=(500, 2)):
        i = t.slip(omega, v)
        if omega * v >= 0.0:
            assert abs(i) <= 1.0 + 1e-12
        else:
            assert 1.0 - 1e-12 <= abs(i) <= 2.0 and np.sign(i) == np.sign(omega)


# ------------------------------------------------------------------------------------------------------------
# lateral resistance (eqs. 25-26)


def test_lateral_coefficient_log_law_and_clips():
    t = terramechanics()
    # rho where h_rho + m_rho ln rho = 0: exp(0.3004 / 0.0433) = 1030.34 m
    assert t.rho_zero == pytest.approx(math.exp(0.3004 / 0.0433), rel=1e-12)
    assert t.rho_zero == pytest.approx(1030.34, rel=1e-5)
    for speed, yaw, hand in [
        (3.0, 0.3, 0.3004 - 0.0433 * math.log(10.0)),  # rho = 10 m: 0.200698
        (3.0, 0.03, 0.3004 - 0.0433 * math.log(100.0)),  # rho = 100 m: 0.100996
        (3.0, -0.03, 0.3004 - 0.0433 * math.log(100.0)),  # sign of the yaw rate does not matter
        (3.0, 3.0 / 1000.0, 0.3004 - 0.0433 * math.log(1000.0)),  # just inside the clip: 0.001299
        (3.0, 3.0 / 1100.0, 0.0),  # beyond rho_zero: clipped at 0, not negative
        (3.0, 0.0, 0.0),  # straight running: rho = inf
        (0.0, 0.0, 0.0),
        (1e-4, 0.5, 0.3004 - 0.0433 * math.log(0.01)),  # rho = 2e-4 m < rho_min: 0.499804
        (0.0, 0.5, 0.3004 - 0.0433 * math.log(0.01)),  # turning on the spot
    ]:
        assert t.lateral_coefficient(speed, yaw) == pytest.approx(hand, rel=1e-12, abs=1e-15), (speed, yaw)
    # mu_r decreases with the turning radius (paper-notes item 7) and is continuous at rho_zero
    rho = np.logspace(-3, 4, 400)
    mu = np.array([t.lateral_coefficient(r * 0.2, 0.2) for r in rho])
    assert np.all(np.diff(mu) <= 0.0) and mu.min() == 0.0 and mu.max() == pytest.approx(0.499804, rel=1e-5)
    assert t.lateral_coefficient(0.2 * t.rho_zero * (1 - 1e-9), 0.2) < 1e-9


def test_lateral_force_of_a_half_track_segment():
    t = terramechanics()
    mu = 0.2
    # R_l = -sign(v) mu W / 2 on each half-track segment (W/2 of load): 12262.5 N at mu = 0.2
    assert t.lateral_force(0.5, mu) == pytest.approx(-mu * W / 2, rel=1e-12)
    assert t.lateral_force(-0.5, mu) == pytest.approx(mu * W / 2, rel=1e-12)
    assert t.lateral_force(0.0, mu) == 0.0


def test_positive_lateral_slope_is_rejected():
    with pytest.raises(ParameterError, match="m_rho"):
        Terramechanics(load_parameters(overrides={"terrain.m_rho": 0.0433}))


# ------------------------------------------------------------------------------------------------------------
# sled (eqs. 27-33)


def test_sled_resistance_magnitude_and_direction():
    t = terramechanics()
    assert R_SD == pytest.approx(86328.0, rel=1e-12)  # 0.11 * 10000 * 9.81 * 8 = 86.3 kN
    assert t.R_SD == pytest.approx(R_SD, rel=1e-12)
    rng = np.random.default_rng(11)
    for v in rng.uniform(-4, 4, size=(200, 2)):
        if np.hypot(*v) < 0.5:
            continue
        Rx, Ry = t.sled_resistance(*v)
        mag = math.hypot(Rx, Ry)
        # magnitude eta m_B g N (up to the 0.01 m/s regularisation: R_SD |v| / sqrt(|v|^2 + 0.01^2))
        assert mag == pytest.approx(R_SD, rel=2e-4)
        # exactly opposite to the velocity
        assert (Rx * v[0] + Ry * v[1]) / (mag * np.hypot(*v)) == pytest.approx(-1.0, abs=1e-12)
    Rx, Ry = t.sled_resistance(3.0, 0.0)
    assert Rx == pytest.approx(-R_SD, rel=1e-5) and Ry == 0.0
    assert t.sled_resistance(0.0, 0.0) == (0.0, 0.0)  # fades at standstill (regularised)


# ------------------------------------------------------------------------------------------------------------
# mobility on Wong's presets (paper-notes "Terrain choice")


@pytest.mark.parametrize(
    "name,need_hand,towable",
    [
        (None, 88276.5, True),
        ("snow_us", 97110.9, False),
        ("snow_us_harrison", 95783.6, True),
        ("snow_sweden", 106291.0, True),
    ],
)
def test_traction_limit_against_sled_and_compaction_resistance(name, need_hand, towable):
    t = terramechanics(name)
    need = R_SD + 2 * HAND[name][1]
    assert need == pytest.approx(need_hand, rel=2e-6)
    assert R_SD + 2 * t.R_c == pytest.approx(need_hand, rel=2e-5)
    limit = 2 * t.F_max
    assert (limit > need) == towable
    if towable:
        # the straight-line slip that balances the resistance (both tracks): 2 F(i) = 2 R_c + R_SD
        i_star = brentq(lambda i: 2 * t.traction(i) - need, 1e-9, 1.0)
        assert 0.0 < i_star < 0.2


def test_snow_us_cannot_tow_the_sled():
    # paper-notes: max traction 2 (A c + W tan phi) = 2 (2.97 * 1030 + 122625 tan 19.7 deg) = 93.9 kN
    # < R_SD + 2 R_c = 86.3 + 2 * 5.39 = 97.1 kN.
    F_max = 2.97 * 1030.0 + 122625.0 * math.tan(math.radians(19.7))
    assert 2 * F_max == pytest.approx(93.93e3, rel=1e-4)
    assert 2 * F_max < 97.1e3
    t = terramechanics("snow_us")
    assert 2 * t.F_max == pytest.approx(2 * F_max, rel=1e-12)
    assert all(2 * t.traction(i) < R_SD + 2 * t.R_c for i in np.linspace(0.0, 1.0, 101))
    # Dynamically: any straight-line "steady state" the trim finds is a crawl at almost full slip, where only
    # the 0.01 m/s regularisation of the sled and compaction resistances lets traction balance them.
    p = load_parameters(terrain="snow_us")
    try:
        x = trim(p, gear=9, throttle=0.9)
    except SimulationError:  # no steady state at all is also "cannot tow"
        return
    assert x[5] < 0.1
    assert 1.0 - x[5] / (R * x[10]) > 0.95


@pytest.mark.parametrize("name,tau_hand", [("snow_us_harrison", 1818.0), ("snow_sweden", 2020.0)])
def test_clutch_torque_needed_in_gear_12(name, tau_hand):
    # paper-notes: the straight-line load reflected to the clutch in gear 12 is (R_SD + 2 R_c) r / (g_12 g_FD)
    # (+ 2 zeta omega / (g_12 g_FD) = 2.4 N m of driver damping, left out here): 1818 N m on Harrison snow and
    # 2020 N m on Swedish snow. Both exceed the dynamic capacity tau_fd = 1800 N m: once slipping in gear 12,
    # the clutch cannot carry the load and cannot re-lock (paper-notes item 22).
    t = terramechanics(name)
    need = R_SD + 2 * t.R_c
    tau = need * R / (1.512 * 27.35316)
    assert tau == pytest.approx(tau_hand, abs=3.0)
    assert 1800.0 < tau < 2200.0
