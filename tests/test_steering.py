"""Hydraulic differential steering (components/steering.py): eqs. 56-64 by hand.

Values of components/parameters.toml [steering] used by hand: D_M = 105e-6 m^3/rad, D_P,max = 120e-6 m^3/rad,
V_h = 6.6e-3 m^3, beta = 2.79e9 Pa, g_P = 1, g_ST = 160, alpha_max = 170 deg, steer_torque_factor = 0.5;
g_FD = 27.35316; J_S = 300 kg m^2 (driver inertia, [body]).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from components.errors import InputRangeError
from components.parameters import load_parameters
from components.steering import Steering

D_M, D_P_MAX, V_H, BETA, G_P, G_ST = 105e-6, 120e-6, 6.6e-3, 2.79e9, 1.0, 160.0
G_FD, J_S = 27.35316, 300.0


@pytest.fixture()
def steering(params):
    return Steering(params)


def test_parameter_file_matches_the_values_of_this_test(params):
    s = params["steering"]
    assert (s["D_M"], s["D_P_max"], s["V_h"], s["beta"], s["g_P"], s["g_ST"]) == (D_M, D_P_MAX, V_H, BETA, G_P, G_ST)
    assert s["alpha_max_deg"] == 170.0 and s["steer_torque_factor"] == 0.5
    assert params["transmission"]["g_FD"] == G_FD and params["body"]["J_S"] == J_S


@pytest.mark.parametrize(
    "alpha,hand",
    [
        (0.0, 0.0),
        (85.0, 60e-6),
        (-42.5, -30e-6),
        (170.0, 120e-6),
        (-170.0, -120e-6),
        (171.0, 120e-6),
        (400.0, 120e-6),
        (-1000.0, -120e-6),
        (math.inf, 120e-6),
    ],
)
def test_pump_displacement_is_linear_and_saturates_at_170_deg(steering, alpha, hand):
    assert steering.pump_displacement(alpha) == pytest.approx(hand, rel=1e-12, abs=1e-20)


def test_nan_steering_angle_is_an_error_naming_the_input(steering):
    with pytest.raises(InputRangeError, match="steering_angle"):
        steering.pump_displacement(float("nan"))


def test_pressure_build_up_rate_with_locked_drivers(steering):
    # Drivers at equal speed (no relative motion of the steer motor): only the pump flow enters the hose.
    # dP/dt = beta / V_h D_P g_P omega_e = 2.79e9 / 6.6e-3 * 60e-6 * 1 * 220 = 5.580e9 Pa/s
    D_P = steering.pump_displacement(85.0)
    hand = BETA / V_H * 60e-6 * G_P * 220.0
    assert hand == pytest.approx(5.580e9, rel=1e-3)
    for w in (0.0, 3.9):
        assert steering.pressure_rate(D_P, 220.0, w, w) == pytest.approx(hand, rel=1e-12)
    # Integrated with the drivers held: P grows linearly, 10 MPa in 1.79 ms.
    sol = solve_ivp(lambda t, P: [steering.pressure_rate(D_P, 220.0, 0.0, 0.0)], (0.0, 1e-3), [0.0], rtol=1e-10)
    assert sol.y[0, -1] == pytest.approx(hand * 1e-3, rel=1e-9)


def test_flow_balance_is_the_steady_state(steering):
    # dP/dt = 0 where the pump flow equals the motor flow: omega_R - omega_L = D_P g_P omega_e / (D_M g_ST)
    # = 60e-6 * 220 / (105e-6 * 160) = 0.785714 rad/s: hydrostatic steering commands a speed difference.
    D_P = steering.pump_displacement(85.0)
    dw = 60e-6 * G_P * 220.0 / (D_M * G_ST)
    assert dw == pytest.approx(0.785714, rel=1e-6)
    w_L = 3.5
    assert abs(steering.pressure_rate(D_P, 220.0, w_L, w_L + dw)) < 1e-6 * BETA / V_H * 60e-6 * 220.0
    # Faster motor than the balance speed -> pressure falls; slower -> rises.
    assert steering.pressure_rate(D_P, 220.0, w_L, w_L + 1.1 * dw) < 0.0
    assert steering.pressure_rate(D_P, 220.0, w_L, w_L + 0.9 * dw) > 0.0
    # At the balance point the hydraulics are lossless: pump power = motor power (both D P omega).
    P = 4.0e6
    pump_power = steering.pump_torque(D_P, P) * 220.0
    motor_power = D_M * P * G_ST * dw
    assert pump_power == pytest.approx(motor_power, rel=1e-12)


def test_pump_torque_reflected_to_the_engine(steering):
    # g_P tau_P = g_P D_P P_h = 1 * 60e-6 * 5e6 = 300 N m
    assert steering.pump_torque(steering.pump_displacement(85.0), 5.0e6) == pytest.approx(300.0, rel=1e-12)
    assert steering.pump_torque(steering.pump_displacement(-85.0), 5.0e6) == pytest.approx(-300.0, rel=1e-12)


def test_sprocket_torques_of_eqs_63_64(steering):
    # common = 1/2 g_FD tau_out = 0.5 * 27.35316 * 4000 = 54706.32 N m
    # steer  = 1/2 g_ST tau_M = 0.5 * 160 * 105e-6 * 5e6 = 42000 N m
    tau_L, tau_R = steering.sprocket_torques(4000.0, 5.0e6)
    assert tau_L == pytest.approx(54706.32 - 42000.0, rel=1e-12)
    assert tau_R == pytest.approx(54706.32 + 42000.0, rel=1e-12)
    # The steer torque is redistributed: the sum is the undisturbed drive torque, independent of P_h.
    for P in (-3e6, 0.0, 1e7):
        tl, tr = steering.sprocket_torques(4000.0, P)
        assert tl + tr == pytest.approx(G_FD * 4000.0, rel=1e-12)
    # Positive pressure adds torque to the right driver (turns left).
    tl, tr = steering.sprocket_torques(0.0, 2e6)
    assert tr > 0.0 > tl and tr == -tl


@pytest.mark.parametrize("factor,ratio", [(0.5, 0.5), (1.0, 1.0)])
def test_delivered_over_absorbed_steer_power(factor, ratio):
    # paper-notes item 17: the motor absorbs tau_M omega_M = D_M P g_ST (omega_R - omega_L); eqs. 63-64 deliver
    # (tau_R - common) omega_R + (tau_L - common) omega_L = factor g_ST D_M P (omega_R - omega_L), i.e. half.
    steering = Steering(load_parameters(overrides={"steering.steer_torque_factor": factor}))
    for P, w_L, w_R, tau_out in [(5e6, 3.2, 4.0, 3000.0), (-2e6, 4.1, 3.0, 0.0), (8e6, -0.5, 0.7, 1500.0)]:
        tl, tr = steering.sprocket_torques(tau_out, P)
        common = 0.5 * G_FD * tau_out
        delivered = (tr - common) * w_R + (tl - common) * w_L
        absorbed = D_M * P * G_ST * (w_R - w_L)
        assert delivered / absorbed == pytest.approx(ratio, rel=1e-12)


def test_hose_driver_mode_is_about_100_hz(steering):
    # Linearise P_h, omega_L, omega_R of steering + two free drivers (J_S omega' = tau, no terrain): the
    # differential mode has omega_n^2 = beta / V_h * 2 f (D_M g_ST)^2 / J_S with f = 0.5:
    # = 4.2273e11 * (0.0168)^2 / 300 = 3.977e5 -> 630.6 rad/s = 100.4 Hz (paper-notes "Numerics").
    def f(x):
        P, w_L, w_R = x
        tl, tr = steering.sprocket_torques(0.0, P)
        return np.array([steering.pressure_rate(0.0, 0.0, w_L, w_R), tl / J_S, tr / J_S])

    x0 = np.array([0.0, 3.0, 3.0])
    h = np.array([1e3, 1e-4, 1e-4])
    jac = np.column_stack([(f(x0 + h[k] * e) - f(x0 - h[k] * e)) / (2 * h[k]) for k, e in enumerate(np.eye(3))])
    eig = np.linalg.eigvals(jac)
    omega_n = math.sqrt(BETA / V_H * 2 * 0.5 * (D_M * G_ST) ** 2 / J_S)
    assert omega_n / (2 * math.pi) == pytest.approx(100.4, abs=0.1)
    assert max(abs(eig.imag)) == pytest.approx(omega_n, rel=1e-6)
    assert np.all(np.abs(eig.real) < 1e-6 * omega_n)  # undamped without the terrain


def test_the_steering_model_steps_its_pressure_exactly_in_one_step(params):
    # With the inputs held, dP_h/dt (eq. 60) does not depend on P_h: a 20 ms communication step is one
    # exact step, P_h(h) = P_h(0) + h beta / V_h (D_P g_P omega_e - D_M g_ST (omega_R - omega_L)).
    from components.models import SteeringModel

    m = SteeringModel(params)
    m.parameter_values["initial.pressure"] = 1.0e6
    m.initialize(0.0)
    for name, value in (
        ("steering_angle", 34.0),
        ("engine_speed", 220.0),
        ("sprocket_speed_left", 5.2),
        ("sprocket_speed_right", 5.3),
    ):
        m.set_input(name, value)
    m.do_step(0.0, 0.02)
    rate = BETA / V_H * (34.0 / 170.0 * D_P_MAX * G_P * 220.0 - D_M * G_ST * (5.3 - 5.2))
    assert m.outputs()["pressure"] == pytest.approx(1.0e6 + 0.02 * rate, rel=1e-12)
