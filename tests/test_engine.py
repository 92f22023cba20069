"""Engine (components/engine.py) against eqs. 34-37 and 40 of the paper, evaluated by hand.

Values of components/parameters.toml [engine], written out here on purpose (a change of the parameter file
must show up as a failing hand calculation, not silently move the expected numbers):
  P_max = 424.4 kW at Omega_0 = 1865 rpm, a = 0.6526, b = 1.6948, c = 1.3474 (Simscape diesel),
  Omega_gov = 2300 rpm, chi = 10 rad/s, J_e = 15 kg m^2, zeta_e = 1 N m s/rad.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from components.engine import Engine
from components.errors import InputRangeError
from components.parameters import load_parameters

RPM = 2.0 * math.pi / 60.0
P_MAX, OMEGA_0, OMEGA_GOV = 424.4e3, 1865.0 * RPM, 2300.0 * RPM
A, B, C = 0.6526, 1.6948, 1.3474
CHI, J_E, ZETA_E = 10.0, 15.0, 1.0


def hand_torque(rpm: float, throttle: float) -> float:
    """Eq. 36 with the taper of eq. 37 (max(0, .) form), clipped at 0, written out independently."""
    w = rpm * RPM
    n = w / OMEGA_0
    poly = (A * n + B * n**2 - C * n**3) / n  # eq. 36: (a n + b n^2 - c n^3) / n
    pi_eff = throttle * math.tanh(max(0.0, OMEGA_GOV - w) / CHI)  # eq. 37
    return max(0.0, pi_eff * P_MAX / OMEGA_0 * poly)


@pytest.fixture()
def engine(params):
    return Engine(params)


def test_parameter_file_matches_the_values_of_this_test(params):
    e = params["engine"]
    assert (e["P_max"], e["Omega_0_rpm"], e["Omega_gov_rpm"]) == (424.4e3, 1865.0, 2300.0)
    assert (e["a"], e["b"], e["c"], e["chi"], e["J_e"], e["zeta_e"]) == (A, B, C, CHI, J_E, ZETA_E)


def test_polynomial_has_its_power_maximum_one_at_n_equal_1():
    # p(n) = a n + b n^2 - c n^3 must satisfy p(1) = 1 and p'(1) = 0 for P_max/Omega_0 to mean what it says.
    assert A + B - C == pytest.approx(1.0, abs=1e-12)
    assert A + 2 * B - 3 * C == pytest.approx(0.0, abs=1e-12)


# Hand values at throttle 1: tau = 2173.0 N m * (a + b n - c n^2) * tanh((2300 - rpm) * 2 pi / 60 / 10).
#   1300 rpm: n = 0.69705, poly = 1.1793, tanh(10.47) = 1      -> 2562.6 N m, 348.9 kW
#   1600 rpm: n = 0.85791, poly = 1.1149, tanh(7.330) = 1       -> 2422.7 N m, 405.9 kW
#   1865 rpm: n = 1,       poly = 1,      tanh(4.555) = 0.99978 -> 2172.6 N m, 424.3 kW
#   2100 rpm: n = 1.12601, poly = 0.8526, tanh(2.094) = 0.97012 -> 1797.4 N m, 395.3 kW
HAND_TABLE = [
    (1300.0, 2562.6, 348.9e3),
    (1600.0, 2422.7, 405.9e3),
    (1865.0, 2172.6, 424.3e3),
    (2100.0, 1797.4, 395.3e3),
]


@pytest.mark.parametrize("rpm,tau_hand,power_hand", HAND_TABLE)
def test_torque_and_power_at_full_throttle(engine, rpm, tau_hand, power_hand):
    w = rpm * RPM
    tau = engine.torque(w, 1.0)
    assert tau == pytest.approx(tau_hand, rel=2e-4)  # the rounded hand table
    assert tau == pytest.approx(hand_torque(rpm, 1.0), rel=1e-12)
    assert tau * w == pytest.approx(power_hand, rel=3e-4)


@pytest.mark.parametrize("throttle", [0.0, 0.25, 0.9, 0.98])
@pytest.mark.parametrize("rpm", [1300.0, 1600.0, 1865.0, 2100.0, 2250.0])
def test_torque_is_linear_in_throttle(engine, rpm, throttle):
    assert engine.torque(rpm * RPM, throttle) == pytest.approx(hand_torque(rpm, throttle), rel=1e-12, abs=1e-9)


def test_torque_table_of_the_spt_code_is_reproduced_within_the_documented_band(params):
    # parameters.toml: "the fit reproduces that table within +-2 % for 1300-2000 rpm, +4 % at 2100 rpm".
    e = params["engine"]
    for rpm, table in zip(e["torque_table_rpm"], e["torque_table_Nm"]):
        if rpm > 2100:
            continue  # the taper of eq. 37 takes over there
        n = rpm * RPM / OMEGA_0
        untapered = P_MAX / OMEGA_0 * (A + B * n - C * n * n)
        limit = 0.045 if rpm == 2100 else 0.021
        assert abs(untapered / table - 1.0) < limit, rpm


def test_maximum_power_is_P_max_at_Omega_0_reduced_only_by_the_taper(engine):
    # Far below the governor speed the taper is tanh((2300 - 1865) rpm / chi) = tanh(4.5553) = 0.999779, so
    # the peak power is P_max * 0.999779 = 424.306 kW, at (almost) Omega_0 = 1865 rpm.
    taper = math.tanh((2300.0 - 1865.0) * RPM / 10.0)
    assert taper == pytest.approx(0.999779, abs=1e-6)
    assert engine.torque(OMEGA_0, 1.0) * OMEGA_0 == pytest.approx(P_MAX * taper, rel=1e-12)
    best = minimize_scalar(
        lambda w: -engine.torque(w, 1.0) * w, bounds=(1300 * RPM, 2300 * RPM), method="bounded", options={"xatol": 1e-6}
    )
    # The taper's slope shifts the maximum slightly below Omega_0; the power there is within 0.03 % of P_max.
    assert -best.fun == pytest.approx(P_MAX, rel=3e-4)
    assert -best.fun <= P_MAX
    assert 1840.0 < best.x / RPM <= 1865.0


def test_taper_gives_zero_torque_at_and_above_the_governor_speed(engine):
    for rpm in (2300.0, 2300.001, 2400.0, 3000.0, 5000.0):
        assert engine.torque(rpm * RPM, 1.0) == 0.0
        assert engine.effective_throttle(rpm * RPM, 1.0) == 0.0
    assert engine.torque(2299.0 * RPM, 1.0) > 0.0


def test_effective_throttle_decreases_monotonically_towards_the_governor_speed(engine):
    rpm = np.linspace(1300.0, 2300.0, 1001)
    eff = np.array([engine.effective_throttle(r * RPM, 0.9) for r in rpm])
    assert np.all(np.diff(eff) < 0.0)
    assert eff[-1] == 0.0
    # Hand values: Pi tanh((2300 - rpm) (2 pi / 60) / 10) at 2200 and 2290 rpm.
    assert engine.effective_throttle(2200 * RPM, 0.9) == pytest.approx(0.9 * math.tanh(100 * RPM / 10), rel=1e-12)
    assert engine.effective_throttle(2200 * RPM, 0.9) == pytest.approx(0.9 * 0.78071, rel=1e-4)
    assert engine.effective_throttle(2290 * RPM, 0.9) == pytest.approx(0.9 * 0.10434, rel=1e-3)
    # The taper is the |.| of eq. 37 only below 2300 rpm: above it the throttle must not rise again.
    assert all(engine.effective_throttle(r * RPM, 1.0) == 0.0 for r in (2310.0, 2500.0, 2800.0))


def test_negative_polynomial_is_clipped_to_zero():
    # With the governor moved out of the way, the polynomial a + b n - c n^2 crosses 0 at
    # n = (b + sqrt(b^2 + 4 a c)) / (2 c) = 1.56694, i.e. 2922.3 rpm: the engine must not motor beyond it.
    engine = Engine(load_parameters(overrides={"engine.Omega_gov_rpm": 10000.0}))
    n_root = (B + math.sqrt(B * B + 4 * A * C)) / (2 * C)
    assert n_root * 1865.0 == pytest.approx(2922.3, abs=0.1)
    assert engine.torque(0.99 * n_root * OMEGA_0, 1.0) > 0.0
    for n in (1.01 * n_root, 2.0, 3.0):
        poly = A + B * n - C * n * n
        assert poly < 0.0
        assert engine.torque(n * OMEGA_0, 1.0) == 0.0
    # Negative shaft speed: a + b n - c n^2 < 0 for n < -0.31 as well.
    assert engine.torque(-0.5 * OMEGA_0, 1.0) == 0.0


def test_acceleration_of_eq_40(engine):
    # J_e w' = tau_e - zeta_e w - tau_c - tau_P: 15 w' = 2000 - 1 * 200 - 1500 - 120 = 180 -> w' = 12 rad/s^2.
    assert engine.acceleration(200.0, 2000.0, 1500.0, 120.0) == pytest.approx(12.0, rel=1e-12)
    # Free engine at 2100 rpm, full throttle, no load: w' = (1797.4 - 219.9) / 15 = 105.17 rad/s^2.
    w = 2100 * RPM
    tau = engine.torque(w, 1.0)
    assert engine.acceleration(w, tau, 0.0, 0.0) == pytest.approx(
        (hand_torque(2100, 1.0) - ZETA_E * w) / J_E, rel=1e-12
    )
    assert engine.acceleration(w, tau, 0.0, 0.0) == pytest.approx(105.17, rel=1e-3)
    # A clutch torque above the engine torque decelerates it.
    assert engine.acceleration(w, tau, 2000.0, 0.0) < 0.0


@pytest.mark.parametrize(
    "raw,clamped", [(-0.3, 0.0), (0.0, 0.0), (0.42, 0.42), (1.0, 1.0), (1.7, 1.0), (-math.inf, 0.0), (math.inf, 1.0)]
)
def test_throttle_is_clamped_to_the_unit_interval(raw, clamped):
    assert Engine.check_throttle(raw) == clamped


def test_nan_throttle_is_an_error_naming_the_input():
    with pytest.raises(InputRangeError, match="throttle"):
        Engine.check_throttle(float("nan"))
    with pytest.raises(InputRangeError, match="throttle"):
        Engine.check_throttle(np.nan)


def test_invalid_engine_parameters_are_rejected():
    with pytest.raises(InputRangeError, match="J_e"):
        Engine(load_parameters(overrides={"engine.J_e": 0.0}))
