"""The ComponentModel contract (components/models.py) without FMI: parameter flattening, parameters set after
initialization, RK4 sub-stepping against a hand-coded RK4, variable communication steps, state capture,
and the sampled controllers' integer sample counting."""

from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from components import models
from components.controllers import Follower, LeaderDriver
from components.errors import InputRangeError, ParameterError
from components.integrators import _inverse5, gauss_jordan, inverse, ros2_stages
from components.models import BodyModel
from components.parameters import load_parameters

MODEL_CLASSES = (
    models.EngineModel,
    models.ClutchTransmissionModel,
    models.SteeringModel,
    models.BodyModel,
    models.LeaderDriverModel,
    models.FollowerModel,
)

# components/parameters.toml [engine], written out (test_engine.py checks them against the file)
RPM = 2.0 * math.pi / 60.0
P_MAX, OMEGA_0, OMEGA_GOV = 424.4e3, 1865.0 * RPM, 2300.0 * RPM
A_POLY, B_POLY, C_POLY, CHI, J_E, ZETA_E = 0.6526, 1.6948, 1.3474, 10.0, 15.0, 1.0


def hand_torque(w, throttle):
    n = w / OMEGA_0
    poly = (A_POLY * n + B_POLY * n**2 - C_POLY * n**3) / n
    return max(0.0, throttle * math.tanh(max(0.0, OMEGA_GOV - w) / CHI) * P_MAX / OMEGA_0 * poly)


def hand_rk4(w, h, substeps, throttle, tau_c, tau_p, J=J_E):
    """Classical RK4 of J w' = tau_e(w) - zeta_e w - tau_c - tau_p in ``substeps`` equal steps."""

    def f(v):
        return (hand_torque(v, throttle) - ZETA_E * v - tau_c - tau_p) / J

    dt = h / substeps
    for _ in range(substeps):
        k1 = f(w)
        k2 = f(w + 0.5 * dt * k1)
        k3 = f(w + 0.5 * dt * k2)
        k4 = f(w + dt * k3)
        w = w + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return w


def engine(max_step=None, speed=200.0, throttle=0.8, tau_c=1400.0, tau_p=60.0):
    m = models.EngineModel()
    m.set_parameter("initial.speed", speed)
    if max_step is not None:
        m.set_parameter("integrator.max_step", max_step)
    m.initialize(0.0)
    for n, v in (("throttle", throttle), ("clutch_torque", tau_c), ("pump_torque", tau_p), ("clutch_locked", False)):
        m.set_input(n, v)
    return m


def count_derivative_calls(m):
    """Every evaluation of the model's derivatives, a step's first stage (``_first_stage``) included."""
    from components.integrators import Integrators

    calls = []
    for name in ("_derivatives", "_first_stage"):
        if name == "_first_stage" and type(m)._first_stage is Integrators._first_stage:
            continue  # the default calls _derivatives, counted already
        original = getattr(m, name)

        def counted(x, dx, original=original):
            calls.append(1)
            original(x, dx)

        setattr(m, name, counted)
    return calls


# ------------------------------------------------------------------------------------------------------
# parameters


@pytest.mark.parametrize("cls", MODEL_CLASSES, ids=lambda c: c.__name__)
def test_flatten_unflatten_round_trip(cls):
    p = load_parameters()
    m = cls()
    keys = models.used_parameters(m._build_physics, p)
    flat = models.flatten(p, keys)
    back = models.unflatten(flat, p)
    assert back == p and back is not p
    # the model's own parameter values (file keys plus initial.*/integrator.*/driver.*) map back too
    assert models.unflatten(m.parameter_values, p) == p
    assert {n for n in m.parameter_values if n.split(".")[0] not in ("initial", "integrator", "driver")} == set(flat)


def test_list_parameters_are_one_based_and_written_back_in_place():
    p = load_parameters()
    flat = models.flatten(p, [("transmission", "gear_ratios"), ("engine", "J_e")])
    ratios = p["transmission"]["gear_ratios"]
    assert [flat[f"transmission.gear_ratios[{i}]"] for i in range(1, 17)] == ratios
    assert flat["engine.J_e"] == 15.0 and len(flat) == 17
    flat["transmission.gear_ratios[3]"] = 5.5
    flat["initial.speed"] = 1.0  # not a file section: ignored
    back = models.unflatten(flat, p)
    assert back["transmission"]["gear_ratios"] == ratios[:2] + [5.5] + ratios[3:]
    assert p["transmission"]["gear_ratios"][2] == ratios[2] and "initial" not in back  # base untouched


_leaf = st.one_of(st.none(), st.booleans(), st.integers(), st.floats(allow_nan=False), st.text(max_size=4))
_nested = st.recursive(
    _leaf,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4),
        st.tuples(inner, inner),
        st.dictionaries(st.text(max_size=4), inner, max_size=4),
        st.builds(np.array, st.lists(st.floats(allow_nan=False), max_size=3)),
    ),
    max_leaves=20,
)


def _containers(value):
    """Every mutable container inside ``value`` (dicts, lists, arrays), itself included."""
    if isinstance(value, dict):
        yield value
        for v in value.values():
            yield from _containers(v)
    elif isinstance(value, (list, tuple)):
        if isinstance(value, list):
            yield value
        for v in value:
            yield from _containers(v)
    elif isinstance(value, np.ndarray):
        yield value


@settings(max_examples=80, deadline=None)
@given(_nested)
def test_the_parameters_copy_is_deepcopys_and_shares_no_container(value):
    from components.parameters import plain_copy

    copied, deep = plain_copy(value), copy.deepcopy(value)
    assert repr(copied) == repr(deep)  # the same types and values, arrays included
    assert not {id(c) for c in _containers(copied)} & {id(c) for c in _containers(value)}


def test_unknown_parameter_is_rejected():
    with pytest.raises(ParameterError, match="no parameter 'engine.J_x'"):
        models.EngineModel().set_parameter("engine.J_x", 1.0)


def test_parameter_after_initialization_rebuilds_the_engine_and_keeps_its_state():
    m = engine()
    for k in range(10):
        m.do_step(k * 1e-3, 1e-3)
    w, t = m.states[0], m.time
    m.set_parameter("engine.J_e", 30.0)
    assert m.engine.J_e == 30.0 and m.states[0] == w and m.time == t and m.initialized
    m.do_step(t, 1e-3)
    assert m.states[0] == pytest.approx(hand_rk4(w, 1e-3, 1, 0.8, 1400.0, 60.0, J=30.0), rel=1e-14)


def test_parameter_after_initialization_keeps_the_clutch_modes_and_shift_deviation():
    m = models.ClutchTransmissionModel()
    m.initialize(0.0)
    w_in = 2.16166 * 27.35316
    for n, v in (
        ("engine_speed", w_in + 5.0),
        ("engine_torque", 5000.0),
        ("sprocket_speed_left", 1.0),
        ("sprocket_speed_right", 1.0),
    ):
        m.set_input(n, v)
    m.do_step(0.0, 1e-3)  # unlocks
    m.set_input("gear_command", 10)
    m.do_step(1e-3, 1e-3)  # shifts, and arms (slip 5 > 2)
    state, d = m.ct.get_state(), m.d
    assert state == {"gear": 10, "locked": False, "armed": True} and d != 0.0
    m.set_parameter("clutch.tau_f_max_s", 2500.0)
    assert m.ct.tau_fs_max == 2500.0 and m.ct.get_state() == state and m.d == d


@pytest.mark.parametrize(
    "cls,name,value,attr",
    [
        (models.SteeringModel, "steering.V_h", 7.0e-3, lambda m: m.steering.V_h),
        (models.BodyModel, "body.m_T", 26000.0, lambda m: m.body.m_T),
    ],
    ids=["steering", "body"],
)
def test_parameter_after_initialization_keeps_continuous_states(cls, name, value, attr):
    m = cls()
    m.initialize(0.0)
    m.set_input(cls.INPUTS[0].name, 40.0 if cls is models.SteeringModel else 20000.0)
    for k in range(20):
        m.do_step(k * 1e-3, 1e-3)
    x = list(m.states)
    assert any(x)
    m.set_parameter(name, value)
    assert attr(m) == value and m.states == x


def _leader_inputs(m, k):
    for n, v in (("x", 120.0 + 0.003 * k), ("y", 200.0 + 0.001 * k), ("heading", 1e-4 * k), ("speed", 3.0)):
        m.set_input(n, v)


def _follower_inputs(m, k):
    for n, v in (
        ("x", 70.0 + 0.3 * k),
        ("y", 205.0),
        ("heading", 0.02),
        ("speed", 3.0),
        ("leader_x", 120.0 + 0.31 * k),
        ("leader_y", 210.0),
        ("leader_heading", 0.01),
        ("leader_speed", 3.1),
        ("leader_throttle", 0.9),
        ("leader_gear", 9),
    ):
        m.set_input(n, v)


@pytest.mark.parametrize(
    "cls,set_inputs",
    [(models.LeaderDriverModel, _leader_inputs), (models.FollowerModel, _follower_inputs)],
    ids=["leader", "follower"],
)
def test_parameter_after_initialization_keeps_the_controller_memory(cls, set_inputs):
    m = cls()
    m.initialize(0.0)
    for k in range(25):
        set_inputs(m, k)
        m.do_step(k * 0.1, 0.1)
    ctl_state, k_next, held = copy.deepcopy(m.ctl.get_state()), m.k_next, dict(m.held)
    assert ctl_state["heading_pi"]["u_prev"] != 0.0
    m.set_parameter("control.Kp_theta", 3.0)
    assert m.ctl.heading_pi.Kp == 3.0
    assert m.ctl.get_state() == ctl_state and m.k_next == k_next == 25 and m.held == held
    # the next sample continues the old memory with the new gain
    params = load_parameters()
    params["control"]["Kp_theta"] = 3.0
    ref = LeaderDriver(params) if cls is models.LeaderDriverModel else Follower(params)
    ref.set_state(ctl_state)
    set_inputs(m, 25)
    m.do_step(2.5, 0.1)
    args = [getattr(m, v.name) for v in cls.INPUTS]
    assert m.outputs()["steering_angle"] == ref.update(2.5, *args).steering_angle_deg


# ------------------------------------------------------------------------------------------------------
# sub-stepping, variable steps


@pytest.mark.parametrize(
    "max_step,h,substeps",
    [
        (2.5e-4, 1e-3, 4),
        (3e-4, 1e-3, 4),
        (1e-3, 1e-3, 1),
        (1e-3, 2.5e-3, 3),
        (1e-3, 3e-3, 3),
        (1e-3, 1e-4, 1),
    ],
)
def test_rk4_substeps_are_ceil_h_over_max_step(max_step, h, substeps):
    m = engine(max_step)
    calls = count_derivative_calls(m)
    w0 = m.states[0]
    m.do_step(0.0, h)
    assert len(calls) == 4 * substeps
    assert m.states[0] == pytest.approx(hand_rk4(w0, h, substeps, 0.8, 1400.0, 60.0), rel=1e-14, abs=1e-12)


def test_variable_communication_steps_and_zero_step():
    hs = [1e-3, 2.5e-3, 4e-4, 1e-2, 7e-4, 0.0, 3e-3]
    m = engine(1e-3)
    w, t = m.states[0], 0.0
    for h in hs:
        m.do_step(t, h)
        w = hand_rk4(w, h, max(1, math.ceil(h / 1e-3 - 1e-9)), 0.8, 1400.0, 60.0) if h else w
        t += h
        assert m.states[0] == pytest.approx(w, rel=1e-13) and m.time == t
    for bad in (-1e-3, float("nan"), float("inf")):
        with pytest.raises(InputRangeError, match="communication step"):
            m.do_step(t, bad)


def test_locked_engine_follows_the_shaft_without_integrating():
    m = engine()
    m.set_input("clutch_locked", True)
    m.set_input("transmission_input_speed", 210.0)
    calls = count_derivative_calls(m)
    assert m.outputs()["speed"] == 210.0 and m.outputs()["speed_rpm"] == 210.0 / RPM
    m.do_step(0.0, 1e-3)
    assert m.states[0] == 210.0 and not calls
    assert m.outputs()["torque"] == pytest.approx(hand_torque(210.0, 0.8), rel=1e-13)


def _body_at_trim(method: str, max_step: float):
    from components.body import STATE_NAMES
    from components.tractor import N_BODY, trim

    params = load_parameters()
    x0 = trim(params, gear=9, throttle=0.8)[:N_BODY]
    m = BodyModel(params)
    for name, v in zip(STATE_NAMES, x0):
        m.parameter_values[f"initial.{name}"] = float(v)
    m.parameter_values["integrator.method"] = method
    m.parameter_values["integrator.max_step"] = max_step
    m.initialize(0.0)
    return m, x0


def _drive_body(m, torques, stop: float, h: float):
    for k in range(round(stop / h)):
        left, right = torques(k * h)
        m.set_input("sprocket_torque_left", left)
        m.set_input("sprocket_torque_right", right)
        m.do_step(k * h, h)
    return np.array(m.states)


def test_ros2_body_is_second_order_and_stable_beyond_the_rk4_limit():
    """The body in a turn (unequal driver torques from 1 s on) against scipy's Radau at rtol 1e-10.

    Its driver modes (-1370 1/s at the trim, -2700 1/s in this turn) bound RK4 to sub-steps below ~1 ms;
    ROS2 with the stiff columns of the Jacobian is stable at 10 and 20 ms and its error falls as h^2."""
    from scipy.integrate import solve_ivp

    m, x0 = _body_at_trim("ros2", 1e-3)
    body = m.body
    t = body.terrain
    tau0 = t.traction(t.slip(x0[10], x0[5])) * body.r + body.zeta * x0[10]  # trim: A.22 in balance

    def torques(time):
        return (1.2 * tau0, 0.5 * tau0) if time >= 1.0 - 1e-12 else (tau0, tau0)

    def rhs(time, x, tl, tr):
        dx = [0.0] * len(x)
        body.forces(list(x))
        body.derivatives(list(x), tl, tr, dx)
        return dx

    stop = 4.0
    first = solve_ivp(rhs, (0.0, 1.0), x0, method="Radau", rtol=1e-10, atol=1e-10, args=torques(0.0))
    ref = solve_ivp(rhs, (1.0, stop), first.y[:, -1], method="Radau", rtol=1e-10, atol=1e-10, args=torques(1.0)).y[
        :, -1
    ]
    errors = {}
    for max_step in (5e-3, 1e-2, 2e-2):
        m, _ = _body_at_trim("ros2", max_step)
        x = _drive_body(m, torques, stop, 0.02)
        errors[max_step] = np.hypot(x[0] - ref[0], x[1] - ref[1])
    assert errors[2e-2] < 5e-3  # m, after 3 s of turning at 20 ms sub-steps
    # order 2 (ratios of 4 when the step halves; the Jacobian kept for 0.1 s moves them to 3.7 and 5.1)
    assert 3.0 < errors[1e-2] / errors[5e-3] < 6.0 and 3.0 < errors[2e-2] / errors[1e-2] < 6.0, errors
    # the explicit method at 5 ms is past its stability limit (h lambda = -13): the driver speeds jump
    # about from sub-step to sub-step, held in bounds only by the traction's saturation
    x = _drive_body(_body_at_trim("rk4", 5e-3)[0], torques, stop, 0.02)
    assert abs(x[10] - ref[10]) > 100 * abs(
        _drive_body(_body_at_trim("ros2", 5e-3)[0], torques, stop, 0.02)[10] - ref[10]
    )


def test_ros2_keeps_a_steady_state_and_reuses_its_jacobian():
    m, x0 = _body_at_trim("ros2", 1e-2)
    body = m.body
    t = body.terrain
    tau0 = t.traction(t.slip(x0[10], x0[5])) * body.r + body.zeta * x0[10]
    calls = count_derivative_calls(m)
    jacobians = []
    columns = m._stiff_columns
    m._stiff_columns = lambda *a: jacobians.append(1) or columns(*a)
    x = _drive_body(m, lambda _: (tau0, tau0), 0.02, 1e-3)  # 20 steps of 1 ms
    # a fixed point of f is one of ROS2 (k1 = k2 = 0): the trim holds to rounding
    assert np.allclose(x[3:], x0[3:], rtol=1e-9, atol=1e-9)
    # per 1 ms step two derivatives, and the Jacobian's columns every 0.1 s: once here (the body makes
    # them without a call of _derivatives per column: tests/test_tractor.py)
    assert m.jacobian_interval == 0.1
    assert len(calls) == 20 * 2 and len(jacobians) == 1


def test_ros2_integrator_method_is_checked():
    m = BodyModel()
    m.parameter_values["integrator.method"] = "euler"
    with pytest.raises(ParameterError, match="integrator.method must be 'rk4' or 'ros2'"):
        m.initialize(0.0)


@pytest.mark.parametrize("cls", MODEL_CLASSES, ids=lambda c: c.__name__)
def test_state_is_json_and_restores_into_a_new_model(cls):
    m = cls()
    m.initialize(0.0)
    h = 0.05 if cls.name == "controller" else 1e-3
    for k in range(40):
        for v in cls.INPUTS:
            if v.type == "Real":
                m.set_input(v.name, (v.start or 0.0) + 0.01 * k + (3.0 if "speed" in v.name else 0.0))
        m.do_step(k * h, h)
    state = json.loads(json.dumps(m.get_state()))
    other = cls()
    other.set_state(state)
    for k in range(40, 60):
        m.do_step(k * h, h)
        other.do_step(k * h, h)
        assert m.outputs() == other.outputs()
    assert json.dumps(m.get_state()) == json.dumps(other.get_state())


@pytest.mark.parametrize("cls", MODEL_CLASSES, ids=lambda c: c.__name__)
def test_a_saved_state_shares_nothing_with_the_model_and_restores_alike_again_and_again(cls):
    """What an iterated master does with a state: save it once, step on, restore it, step on, restore it
    again. The state is kept without a copy of what get_state returns, so stepping must not change it."""
    m = cls()
    m.initialize(0.0)
    h = 0.05 if cls.name == "controller" else 1e-3

    def drive(k0: int, k1: int) -> None:
        for k in range(k0, k1):
            for v in cls.INPUTS:
                if v.type == "Real":
                    m.set_input(v.name, (v.start or 0.0) + 0.01 * k + (3.0 if "speed" in v.name else 0.0))
            m.do_step(k * h, h)

    drive(0, 40)
    state = m.get_state()
    when_saved = json.dumps(state)
    after = []
    for _ in range(3):
        m.set_state(state)
        drive(40, 60)
        assert json.dumps(state) == when_saved  # nothing the model did after the restore reached the state
        after.append(json.dumps(m.get_state()))
    assert after[0] == after[1] == after[2]
    assert after[0] != when_saved  # the model moved: the check above could have failed


# ------------------------------------------------------------------------------------------------------
# sampled controllers: t_k = k Ts with integer k


def test_leader_samples_only_at_multiples_of_ts_with_float_accumulated_time():
    m = models.LeaderDriverModel()
    m.initialize(0.0)
    ref = LeaderDriver(load_parameters())
    h, t, previous, changed = 0.001, 0.0, None, []
    for n in range(1000):
        _leader_inputs(m, n)  # the inputs change at every step
        if n % 100 == 0:
            expected = ref.update(n // 100 * 0.1, m.x, m.y, m.heading, m.speed)
        m.do_step(t, h)
        t += h  # a master's accumulated time: 0.1 is never hit exactly
        out = m.outputs()["steering_angle"]
        if out != previous:
            changed.append(n)
        previous = out
        if n % 100 == 0:
            assert out == expected.steering_angle_deg
    assert changed == list(range(0, 1000, 100))
    assert m.k_next == 10


@pytest.mark.parametrize("h,duration", [(1e-3, 100.0), (5e-4, 60.0)])
def test_samples_stay_on_the_grid_over_a_long_run_with_accumulated_time(h, duration):
    """A master adding h to its time drifts (1e-10 s after 100 s of 1 ms steps): every sample must still be
    taken in the step that starts at k Ts, never one step early."""
    m = models.LeaderDriverModel()
    m.initialize(0.0)
    _leader_inputs(m, 0)
    t, per = 0.0, round(0.1 / h)
    for n in range(round(duration / h)):
        k_before = m.k_next
        m.do_step(t, h)
        t += h
        assert m.k_next - k_before == (1 if n % per == 0 else 0), (n, t)
    assert m.k_next == round(duration / 0.1)


def test_steps_not_dividing_ts_and_steps_holding_several_samples():
    m = models.LeaderDriverModel()
    m.initialize(0.0)
    ref = LeaderDriver(load_parameters())
    t, samples = 0.0, 0
    for n in range(100):  # h = 0.03: a sample in every step that contains some k * 0.1
        _leader_inputs(m, n)
        k_before = m.k_next
        m.do_step(t, 0.03)
        contained = [k for k in range(k_before, k_before + 2) if t - 1e-12 <= k * 0.1 < t + 0.03 - 1e-12]
        assert m.k_next - k_before == len(contained)
        for k in contained:
            assert m.outputs()["steering_angle"] == ref.update(k * 0.1, m.x, m.y, m.heading, m.speed).steering_angle_deg
        samples += len(contained)
        t += 0.03
    assert samples == m.k_next == 30
    # one step of 0.25 s from t = 3.0: samples at 3.0, 3.1, 3.2, all with the inputs of the step's start
    m2 = models.LeaderDriverModel()
    m2.initialize(3.0)
    _leader_inputs(m2, 7)
    ref2 = LeaderDriver(load_parameters())
    m2.do_step(3.0, 0.25)
    assert m2.k_next == 33
    for k in (30, 31, 32):
        out = ref2.update(k * 0.1, m2.x, m2.y, m2.heading, m2.speed)
    assert m2.outputs()["steering_angle"] == out.steering_angle_deg


def test_follower_runs_algorithm_1_every_tenth_sample():
    m = models.FollowerModel()
    m.initialize(0.0)
    t = 0.0
    for n in range(2050):  # samples at 0, 0.1, ..., 2.0 s; Algorithm 1 at 0, 1 and 2 s
        _follower_inputs(m, n // 100)
        m.do_step(t, 1e-3)
        t += 1e-3
    assert m.ctl.k == m.k_next == 21
    assert len(m.ctl.waypoints) == 3


def test_plain_python_inverse_agrees_with_lapack():
    """The ROS2 step's stiff-block inverse (standard library only, for the FMUs) against numpy's LAPACK
    inverse: random matrices over ten decades of scale, ones whose diagonal is zero (pivoting needed), and
    a singular one."""
    rng = np.random.default_rng(7)
    for n in (1, 2, 5, 7):
        for _ in range(200):
            a = np.eye(n) + rng.normal(size=(n, n)) * 10.0 ** rng.uniform(-5, 5)
            want = np.linalg.inv(a)
            got = np.array(inverse(a.tolist()))
            assert np.max(np.abs(got - want)) <= 1e-13 * np.linalg.cond(a) * np.max(np.abs(want)), a
    swap = [[0.0, 2.0, 0.0], [3.0, 0.0, 0.0], [0.0, 0.0, -4.0]]  # the first pivot is zero
    assert np.array(inverse(swap)) @ np.array(swap) == pytest.approx(np.eye(3), abs=1e-15)
    with pytest.raises(ZeroDivisionError, match="singular 2x2"):
        inverse([[1.0, 2.0], [2.0, 4.0]])
    with pytest.raises(ZeroDivisionError, match="singular 5x5"):
        inverse([[1.0, 2.0, 0.0, 0.0, 0.0], [2.0, 4.0, 0.0, 0.0, 0.0]] + np.eye(5)[2:].tolist())


_entries = st.one_of(
    st.sampled_from([0.0, -0.0]),
    st.floats(-1e6, 1e6, allow_nan=False, allow_subnormal=False),
    st.sampled_from([1.0, -1.0, 1370.0, 1e-9, -2.5e-4]),
)


@settings(max_examples=150, deadline=None)
@given(st.lists(st.lists(_entries, min_size=5, max_size=5), min_size=5, max_size=5), st.data())
def test_the_written_out_5x5_inverse_is_the_loop_bit_for_bit(rows, data):
    """_inverse5 (the body's stiff block, generated straight-line code) does the loop's operations in its
    order: the same floats, the same zeros' signs and the same singular matrices. Ties for the pivot, zero
    columns, exact zeros of both signs and the identity added (as W = I - gamma dt J has it) are drawn."""
    if data.draw(st.booleans()):
        rows = [[v + (1.0 if i == j else 0.0) for j, v in enumerate(row)] for i, row in enumerate(rows)]
    try:
        want = gauss_jordan(rows)
    except ZeroDivisionError as exc:
        with pytest.raises(ZeroDivisionError, match=str(exc).replace("(", r"\(").replace(")", r"\)")):
            _inverse5(rows)
        return
    got = _inverse5(rows)
    assert [[v.hex() for v in row] for row in got] == [[v.hex() for v in row] for row in want]


@settings(max_examples=120, deadline=None)
@given(
    st.sampled_from([((5, 6, 7, 10, 11), 12), ((0,), 1), ((1, 3), 4), ((), 3), ((0, 1, 2), 3)]),
    st.data(),
)
def test_the_generated_ros2_stages_are_the_loops_bit_for_bit(shape, data):
    """The ROS2 sub-step's generated halves against the loops they replaced: W^-1 k (each stiff entry the
    inverse's row times the stiff entries, each other entry plus its row times those, every sum taken from
    0.0 left to right as sum() of floats does on CPython 3.11), then the stage state x + dt k1, and the
    second stage's k2 - 2 k1, its solve and the update x + dt (3/2 k1 + 1/2 k2). Signed zeros and huge
    values are drawn."""
    stiff, n = shape
    s = len(stiff)
    value = st.one_of(st.sampled_from([0.0, -0.0, 1.0]), st.floats(-1e200, 1e200, allow_nan=False))
    vector = st.lists(value, min_size=n, max_size=n)
    k1, k2, x = data.draw(vector), data.draw(vector), data.draw(vector)
    dt = data.draw(st.sampled_from([0.02, 0.01, 1e-6, 0.0]))
    minv = [data.draw(st.lists(value, min_size=s, max_size=s)) for _ in range(s)]
    others = [i for i in range(n) if i not in stiff]
    rows = {i: data.draw(st.lists(value, min_size=s, max_size=s)) for i in others}

    def dot(row, b):
        total = 0.0
        for a, v in zip(row, b):
            total = total + a * v
        return total

    def solve(k):
        b = [k[j] for j in stiff]
        ks = [dot(row, b) for row in minv]
        for i in others:
            k[i] += dot(rows[i], ks)
        for j, v in zip(stiff, ks):
            k[j] = v

    want1, want2, want_x = list(k1), list(k2), list(x)
    solve(want1)
    want_xt = [a + dt * b for a, b in zip(want_x, want1)]
    want2 = [b - 2.0 * a for a, b in zip(want1, want2)]
    solve(want2)
    want_x = [a + dt * (1.5 * b + 0.5 * c) for a, b, c in zip(want_x, want1, want2)]

    first, second = ros2_stages(stiff, n)
    coefficients = (*(v for row in minv for v in row), *(v for i in others for v in rows[i]))
    got1, got2, got_x, got_xt = list(k1), list(k2), list(x), [0.0] * n
    first(got1, coefficients, got_x, dt, got_xt)
    assert got_x == x  # the first half leaves the state alone
    second(got1, got2, coefficients, got_x, dt)
    for got, want in ((got1, want1), (got_xt, want_xt), (got2, want2), (got_x, want_x)):
        assert [v.hex() for v in got] == [v.hex() for v in want]
