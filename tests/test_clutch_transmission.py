"""Wet clutch and power-shift transmission (components/clutch_transmission.py): Table 1, eqs. 38-55.

Parameter values used by hand (components/parameters.toml [clutch], [transmission], [engine], [body]):
  tau_f,max,d = 1800 N m, tau_f,max,s = 2200 N m, lambda = 1 rad/s, arm_slip = 2 rad/s, lock_slip = 1 rad/s,
  J_e = 15 kg m^2, J_t = 150 kg m^2, zeta_e = 1 N m s/rad, zeta_t = 10 N m s/rad, r = 0.7851 m,
  g_FD = 27.35316, delta_t = 0.25 s, the 16 gear ratios below.
"""

from __future__ import annotations

import copy
import math
import random

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from components.clutch_transmission import ClutchTransmission
from components.errors import InputRangeError, ParameterError
from components.parameters import load_parameters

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
G_FD, R = 27.35316, 0.7851
TAU_FD, TAU_FS, LAM = 1800.0, 2200.0, 1.0
J_E, J_T, ZETA_E, ZETA_T = 15.0, 150.0, 1.0, 10.0
DELTA_T = 0.25


def test_parameter_file_matches_the_values_of_this_test(params):
    c, t = params["clutch"], params["transmission"]
    assert (c["tau_f_max_d"], c["tau_f_max_s"], c["lambda"], c["arm_slip"], c["lock_slip"]) == (
        TAU_FD,
        TAU_FS,
        LAM,
        2.0,
        1.0,
    )
    assert (c["J_t"], c["zeta_t"], params["engine"]["J_e"], params["engine"]["zeta_e"]) == (J_T, ZETA_T, J_E, ZETA_E)
    assert t["gear_ratios"] == RATIOS and t["g_FD"] == G_FD and t["delta_t"] == DELTA_T
    assert params["body"]["r"] == R


# ------------------------------------------------------------------------------------------------------------
# slip torque (eq. 46)


@pytest.mark.parametrize(
    "slip,gamma,hand",
    [
        (0.5, 1.0, 831.811),  # 1800 tanh(0.5)
        (2.0, 0.5, 867.625),  # 900 tanh(2)
        (-1.0, 1.0, -1370.869),  # odd in the slip speed
        (0.25, 0.8, 352.683),  # 1440 tanh(0.25)
        (0.0, 1.0, 0.0),
        (30.0, 1.0, 1800.0),  # saturates at Gamma tau_fd
        (30.0, 0.0, 0.0),  # disengaged clutch carries nothing
    ],
)
def test_slip_torque_is_the_tanh_law(params, slip, gamma, hand):
    ct = ClutchTransmission(params, gear=9, locked=False)
    w_in = 200.0
    assert ct.slip_torque(w_in + slip, w_in, gamma) == pytest.approx(hand, rel=1e-6, abs=1e-9)
    assert ct.slip_torque(w_in + slip, w_in, gamma) == pytest.approx(
        gamma * TAU_FD * math.tanh(slip / LAM), rel=1e-12, abs=1e-12
    )
    # Slipping, the transmission input torque is the clutch torque (eq. 48), whatever the engine torque.
    assert ct.input_torque(2400.0, 50.0, w_in + slip, w_in, gamma) == pytest.approx(hand, rel=1e-6, abs=1e-9)


def test_locked_input_torque_is_engine_minus_pump_torque(params):
    ct = ClutchTransmission(params, gear=9, locked=True)
    # Eq. 49: tau_t,in = tau_e - g_P tau_P, independent of the (zero) slip and of Gamma.
    assert ct.input_torque(2100.0, 130.0, 220.0, 220.0, 1.0) == 1970.0
    assert ct.input_torque(2100.0, -40.0, 220.0, 220.0, 0.3) == 2140.0


# ------------------------------------------------------------------------------------------------------------
# eq. 47 and the stick/slip rules (eqs. 50-51)


def hand_tau47(tau_e, F_sum, gear, omega_e, zeta_t=ZETA_T):
    tau_load = F_sum * R / (RATIOS[gear - 1] * G_FD)  # eq. 45 reflected to the clutch (paper-notes 15)
    return (J_T * tau_e + J_E * tau_load - (J_T * ZETA_E - J_E * zeta_t) * omega_e) / (J_E + J_T)


def test_eq47_lock_torque_by_hand(params):
    ct = ClutchTransmission(params, gear=12, locked=True)
    # Gear 12, F_L + F_R = 106 kN: tau_load = 106000 * 0.7851 / (1.512 * 27.35316) = 2012.20 N m.
    # (J_t zeta_e - J_e zeta_t) = 150 * 1 - 15 * 10 = 0: with the paper's values the speed term vanishes.
    # tau_c = (150 * 2250 + 15 * 2012.20) / 165 = 2228.38 N m.
    assert ct.lock_torque(2250.0, 0.0, 200.0, 53000.0, 53000.0) == pytest.approx(2228.382, rel=1e-6)
    assert ct.lock_torque(2250.0, 0.0, 200.0, 53000.0, 53000.0) == pytest.approx(
        hand_tau47(2250.0, 106000.0, 12, 200.0), rel=1e-12
    )
    # As printed, eq. 47 has no pump term (clutch.tau_c47_includes_pump = false).
    assert ct.lock_torque(2250.0, 300.0, 200.0, 53000.0, 53000.0) == pytest.approx(2228.382, rel=1e-6)
    # The load split between the tracks does not matter.
    assert ct.lock_torque(2250.0, 0.0, 200.0, 80000.0, 26000.0) == pytest.approx(2228.382, rel=1e-6)


def test_eq47_speed_term_with_unequal_damping():
    p = load_parameters(overrides={"clutch.zeta_t": 5.0})
    ct = ClutchTransmission(p, gear=12, locked=True)
    # (150 * 1 - 15 * 5) = 75: tau_c = (150 * 2200 + 15 * 2012.20 - 75 * 200) / 165 = 2092.02 N m.
    assert ct.lock_torque(2200.0, 0.0, 200.0, 53000.0, 53000.0) == pytest.approx(2092.018, rel=1e-6)
    assert ct.lock_torque(2200.0, 0.0, 200.0, 53000.0, 53000.0) == pytest.approx(
        hand_tau47(2200.0, 106000.0, 12, 200.0, zeta_t=5.0), rel=1e-12
    )


def test_eq47_with_pump_term_option():
    p = load_parameters(overrides={"clutch.tau_c47_includes_pump": True})
    ct = ClutchTransmission(p, gear=12, locked=True)
    assert ct.lock_torque(2250.0, 300.0, 200.0, 53000.0, 53000.0) == pytest.approx(
        hand_tau47(2250.0 - 300.0, 106000.0, 12, 200.0), rel=1e-12
    )


def test_break_away_stick_to_slip(params):
    ct = ClutchTransmission(params, gear=12, locked=True)
    # 2182.93 N m <= 2200 N m: stays locked.
    below = ct.lock_torque(2200.0, 0.0, 200.0, 53000.0, 53000.0)
    assert below == pytest.approx(2182.927, rel=1e-6)
    assert ct.update_mode(200.0, 200.0, below, 1.0) is False and ct.locked
    # 2228.38 N m > 2200 N m: breaks away (eq. 51), and starts unarmed.
    above = ct.lock_torque(2250.0, 0.0, 200.0, 53000.0, 53000.0)
    assert ct.update_mode(200.0, 200.0, above, 1.0) is True
    assert not ct.locked and not ct.armed
    # The capacity scales with Gamma (eq. 39): Gamma = 0.9 -> 1980 N m breaks at 2000 N m, also in reverse.
    for tau in (2000.0, -2000.0):
        ct = ClutchTransmission(params, gear=12, locked=True)
        assert ct.update_mode(200.0, 200.0, tau, 0.9) is True and not ct.locked
    ct = ClutchTransmission(params, gear=12, locked=True)
    assert ct.update_mode(200.0, 200.0, 1970.0, 0.9) is False and ct.locked


def test_lock_up_needs_arming_then_small_slip_and_capacity(params):
    ct = ClutchTransmission(params, gear=10, locked=False)
    w_in = 210.0
    # Not armed: even zero slip does not lock (this is what prevents re-locking right after a break-away).
    assert ct.update_mode(w_in + 0.0, w_in, 1000.0, 1.0) is False and not ct.locked and not ct.armed
    assert ct.update_mode(w_in + 1.9, w_in, 1000.0, 1.0) is False and not ct.armed  # below arm_slip = 2
    assert ct.update_mode(w_in + 2.1, w_in, 1000.0, 1.0) is False and ct.armed  # armed, still slipping
    assert ct.update_mode(w_in + 1.2, w_in, 1000.0, 1.0) is False and not ct.locked  # 1.2 > lock_slip = 1
    assert ct.update_mode(w_in + 0.8, w_in, 2300.0, 1.0) is False and not ct.locked  # |tau_c47| > 2200
    assert ct.update_mode(w_in + 0.8, w_in, 2150.0, 0.9) is False and not ct.locked  # > Gamma 2200 = 1980
    assert ct.update_mode(w_in - 0.8, w_in, 2150.0, 1.0) is True  # eq. 50 (both signs)
    assert ct.locked and not ct.armed


def test_tanh_model_never_sticks():
    p = load_parameters(overrides={"clutch.model": "tanh"})
    ct = ClutchTransmission(p, gear=9, locked=True)
    assert not ct.locked  # the tanh model has no stick state
    for slip in (5.0, 0.0, 0.5):
        assert ct.update_mode(200.0 + slip, 200.0, 100.0, 1.0) is False
        assert not ct.locked
    assert ct.input_torque(2000.0, 0.0, 200.5, 200.0, 1.0) == pytest.approx(TAU_FD * math.tanh(0.5), rel=1e-12)


def test_event_guard_and_force_transition_agree_with_update_mode(params):
    rng = random.Random(7)
    states = [(True, False), (False, False), (False, True)]
    for _ in range(3000):
        locked, armed = rng.choice(states)
        slip = rng.uniform(-4.0, 4.0)
        tau47 = rng.uniform(-2600.0, 2600.0)
        gamma = rng.choice([1.0, 0.9, 0.5, rng.uniform(0.0, 1.0)])
        ct = ClutchTransmission(params, gear=9, locked=True)
        ct.locked, ct.armed = locked, armed
        g, direction = ct.event_guard(slip, tau47, gamma)
        forced = copy.copy(ct)
        forced.force_transition()
        before = ct.get_state()
        ct.update_mode(200.0 + slip, 200.0, tau47, gamma)
        after = ct.get_state()
        moved = after != before
        # The guard says the transition is due when g has crossed 0 in its direction.
        due = g > 0.0 if direction == 1 else g <= 0.0
        assert moved == due, (locked, armed, slip, tau47, gamma, g)
        if moved:
            # ... and then force_transition takes the same transition.
            assert forced.get_state() == after
        # Directions: stick->slip and arming happen on rising |.|, locking on falling.
        assert direction == (-1 if (not locked and armed) else 1)


def test_get_set_state_round_trip(params):
    ct = ClutchTransmission(params, gear=9, locked=True)
    other = ClutchTransmission(params, gear=1, locked=False)
    ct.update_mode(200.0, 200.0, 2500.0, 1.0)
    ct.update_mode(203.0, 200.0, 2500.0, 1.0)
    other.set_state(ct.get_state())
    assert other.get_state() == {"gear": 9, "locked": False, "armed": True}


# ------------------------------------------------------------------------------------------------------------
# commands


@pytest.mark.parametrize("bad", [0, 17, 2.5, float("nan"), -1, float("inf"), 16.0001])
def test_invalid_gear_command_is_an_error_naming_the_input(params, bad):
    ct = ClutchTransmission(params, gear=9, locked=True)
    with pytest.raises(InputRangeError, match="gear_command"):
        ct.check_gear(bad)
    with pytest.raises(InputRangeError, match="gear_command"):
        ct.shift(bad, 1500.0, 0.0)
    assert ct.gear == 9  # a rejected command leaves the gear engaged
    with pytest.raises(InputRangeError, match="gear_command"):
        ClutchTransmission(params, gear=bad)


@pytest.mark.parametrize("good", [1, 16, 9.0, np.int64(4), np.float64(12.0)])
def test_integral_gear_commands_are_accepted(params, good):
    ct = ClutchTransmission(params, gear=9, locked=True)
    assert ct.check_gear(good) == int(good)


@pytest.mark.parametrize("raw,clamped", [(-0.5, 0.0), (0.0, 0.0), (0.7, 0.7), (1.0, 1.0), (3.0, 1.0)])
def test_clutch_command_is_clamped(raw, clamped):
    assert ClutchTransmission.check_clutch_command(raw) == clamped


def test_nan_clutch_command_is_an_error_naming_the_input():
    with pytest.raises(InputRangeError, match="clutch_command"):
        ClutchTransmission.check_clutch_command(float("nan"))


def test_unimplemented_models_are_parameter_errors():
    with pytest.raises(ParameterError, match="shift_model"):
        ClutchTransmission(load_parameters(overrides={"transmission.shift_model": "literal"}))
    with pytest.raises(ParameterError, match="clutch.model"):
        ClutchTransmission(load_parameters(overrides={"clutch.model": "dry"}))


# ------------------------------------------------------------------------------------------------------------
# transmission: static relations (eqs. 42-44, 54-55) and shift transients (eqs. 52-53, deviation form)


@pytest.mark.parametrize("gear", range(1, 17))
def test_static_ratios_in_every_gear(params, gear):
    ct = ClutchTransmission(params, gear=gear, locked=True)
    g = RATIOS[gear - 1]
    w_L, w_R = 3.7, 4.1
    assert ct.ratio == g
    # omega_t,in = g_GR omega_t,out, omega_t,out = 1/2 g_FD (omega_L + omega_R)
    assert ct.input_speed(w_L, w_R) == pytest.approx(g * 0.5 * G_FD * (w_L + w_R), rel=1e-14)
    # tau_t,out = g_GR tau_t,in once the shift deviation has decayed (d = 0)
    assert ct.output_torque(1234.5, 0.0) == pytest.approx(g * 1234.5, rel=1e-14)
    # The transmission is lossless: tau_out omega_out = tau_in omega_in.
    w_out = 0.5 * G_FD * (w_L + w_R)
    assert ct.output_torque(1234.5, 0.0) * w_out == pytest.approx(1234.5 * ct.input_speed(w_L, w_R), rel=1e-14)


def test_gear_ratios_reproduce_the_caterpillar_top_speeds():
    # parameters.toml: the top speed per gear at 2100 rpm is v = r * 2100 rpm / (g g_FD) (Caterpillar 2002,
    # in km/h): 2.67 3.39 ... 36.22; "gives the Caterpillar per-gear top speeds to 0.8 %". The ratios are
    # the top-speed ratios to gear 14 (to 0.07 %, the rounding of the table); r and g_FD put the absolute
    # level 0.8 % above the table in every gear.
    top = [2.67, 3.39, 4.29, 5.45, 6.49, 7.30, 8.24, 9.28, 10.43, 11.74, 13.24, 14.91, 17.75, 22.54, 28.53, 36.22]
    for g, v_kmh in zip(RATIOS, top):
        assert 22.54 / g == pytest.approx(v_kmh, rel=7e-4)
        v = R * 2100 * 2 * math.pi / 60 / (g * G_FD) * 3.6
        assert v == pytest.approx(v_kmh, rel=0.009)


def test_upshift_starts_at_old_ratio_and_relaxes_with_delta_t(params):
    ct = ClutchTransmission(params, gear=9, locked=True)
    tau_in = 1500.0
    d0 = ct.shift(10, tau_in, 0.0)
    assert ct.gear == 10
    # d(t_s) = (g_old - g_new) tau_in = (2.16166 - 1.92) * 1500 = 362.49 N m
    assert d0 == pytest.approx(362.49, rel=1e-12)
    # so tau_out starts at g_old tau_in = 3242.49 N m (eq. 52's stated initial value) ...
    assert ct.output_torque(tau_in, d0) == pytest.approx(2.16166 * tau_in, rel=1e-12)
    # ... and relaxes to g_new tau_in = 2880 N m as d' = -d / delta_t.
    sol = solve_ivp(
        lambda t, d: [ct.deviation_rate(d[0])],
        (0.0, 6 * DELTA_T),
        [d0],
        method="RK45",
        rtol=1e-10,
        atol=1e-10,
        t_eval=[DELTA_T, 2 * DELTA_T, 6 * DELTA_T],
    )
    tau_out = [ct.output_torque(tau_in, d) for d in sol.y[0]]
    remaining = [(t - 2880.0) / (3242.49 - 2880.0) for t in tau_out]
    assert remaining[0] == pytest.approx(0.36788, rel=1e-5)  # e^-1 at t = delta_t
    assert remaining[1] == pytest.approx(math.exp(-2.0), rel=1e-6)
    assert remaining[2] == pytest.approx(math.exp(-6.0), rel=1e-5)  # 0.25 %: settled after 6 delta_t
    # and against the analytic solution of delta_t tau' + tau = g_new tau_in (eq. 52) at every point
    t = np.linspace(0.0, 1.5, 31)
    sol = solve_ivp(lambda t, d: [ct.deviation_rate(d[0])], (0.0, 1.5), [d0], rtol=1e-10, atol=1e-10, t_eval=t)
    exact = 1.92 * tau_in + (2.16166 - 1.92) * tau_in * np.exp(-t / DELTA_T)
    assert np.allclose(1.92 * tau_in + sol.y[0], exact, rtol=1e-8)


def test_downshift_starts_below_and_rises(params):
    ct = ClutchTransmission(params, gear=12, locked=True)
    d0 = ct.shift(11, 1800.0, 0.0)
    assert d0 == pytest.approx((1.51200 - 1.70231) * 1800.0, rel=1e-12) and d0 < 0
    assert ct.output_torque(1800.0, d0) == pytest.approx(1.512 * 1800.0, rel=1e-12)


def test_shift_during_a_shift_keeps_output_torque_continuous(params):
    ct = ClutchTransmission(params, gear=9, locked=True)
    d = ct.shift(10, 1500.0, 0.0)
    d *= math.exp(-0.1 / DELTA_T)  # 0.1 s into the relaxation
    before = ct.output_torque(1400.0, d)
    d = ct.shift(11, 1400.0, d)
    assert ct.output_torque(1400.0, d) == pytest.approx(before, rel=1e-12)
    assert ct.shift(11, 1400.0, d) == d  # an unchanged command is no shift


@pytest.mark.parametrize("g_old,g_new", [(1, 2), (9, 10), (15, 16), (12, 1), (16, 1)])
def test_shift_output_torque_starts_at_old_ratio_for_any_pair(params, g_old, g_new):
    ct = ClutchTransmission(params, gear=g_old, locked=True)
    d = ct.shift(g_new, 1000.0, 0.0)
    assert ct.output_torque(1000.0, d) == pytest.approx(RATIOS[g_old - 1] * 1000.0, rel=1e-12)
    assert ct.output_torque(1000.0, 0.0) == pytest.approx(RATIOS[g_new - 1] * 1000.0, rel=1e-12)


def test_switch_indicator_by_hand(params):
    """Distance to the next transition, scaled by its threshold (tau_fs = 2200 N m, arm_slip = 2 rad/s,
    lock_slip = 1 rad/s): positive while none is due."""
    ct = ClutchTransmission(params, gear=12, locked=True)
    assert ct.switch_indicator(0.0, 2100.0, 1.0) == pytest.approx((2200 - 2100) / 2200)
    assert ct.switch_indicator(0.0, -2208.0, 1.0) == pytest.approx((2200 - 2208) / 2200)  # |tau|: past it
    assert ct.switch_indicator(0.0, 1000.0, 0.5) == pytest.approx((1100 - 1000) / 2200)  # Gamma scales capacity
    ct.locked, ct.armed = False, False
    assert ct.switch_indicator(1.5, 1000.0, 1.0) == pytest.approx((2 - 1.5) / 2)
    ct.armed = True
    assert ct.switch_indicator(1.5, 1000.0, 1.0) == pytest.approx(0.5)  # max(0.5 / 1, -1200 / 2200)
    assert ct.switch_indicator(-0.5, 1000.0, 1.0) == pytest.approx(-0.5)  # max(-0.5 / 1, -1200 / 2200): re-lock
    assert ct.switch_indicator(0.5, 2300.0, 1.0) == pytest.approx(100 / 2200)  # slow enough, too much torque
    assert ClutchTransmission({**params, "clutch": {**params["clutch"], "model": "tanh"}}).switch_indicator(
        5.0, 3000.0, 1.0
    ) == pytest.approx(1.0)


def test_switch_indicator_is_negative_exactly_where_update_mode_switches(params):
    """The invariant the masters rely on, over random states: a transition of update_mode (break-away,
    arming, re-lock) happens where the indicator is below zero, and none where it is above."""
    rng = random.Random(7)
    for _ in range(2000):
        locked, armed = rng.choice([(True, False), (False, False), (False, True)])
        slip, tau47, gamma = rng.uniform(-4, 4), rng.uniform(-3000, 3000), rng.uniform(0.1, 1.0)
        ct = ClutchTransmission(params, gear=9, locked=locked)
        ct.locked, ct.armed = locked, armed
        g = ct.switch_indicator(slip, tau47, gamma)
        before = (ct.locked, ct.armed)
        ct.update_mode(100.0 + slip, 100.0, tau47, gamma)
        assert ((ct.locked, ct.armed) != before) == (g < 0), (locked, armed, slip, tau47, gamma, g)
