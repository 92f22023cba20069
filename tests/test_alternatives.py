"""The alternative component models (components/alternatives.py): physics against independent numbers, their
FMUs, and each of them running in the paper's section-4 scenario.

* table engine: torque at the table's speeds = table x throttle x governor taper (by hand), monotone between
  the nodes, the interpolation against scipy's PchipInterpolator, the shaft against solve_ivp, speeds in rpm
  at the FMU interface (converted on the connections, checked numerically at the clutch and steering inputs);
* tanh clutch: torque, input speed, shift deviation by hand, no stick state; in the scenario the engine's
  angular momentum balance closes across the FMUs; at 1 ms the coupling limit-cycles (documented);
* rigid follower: slot point and commands by hand in a simple geometry, the yaw feed-forward; in the scenario
  (`traverse compare-followers`) it copies the leader's drawbar oscillation where the paper's follower does not.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest
from fmpy.validation import validate_fmu
from scipy.integrate import solve_ivp
from scipy.interpolate import PchipInterpolator

from components.alternatives import MonotoneCubic, TableEngine, TableEngineModel, TanhClutchTransmissionModel
from components.errors import ParameterError
from components.fmu.build import ALTERNATIVE_FMUS
from components.rigid_follower import RigidFollowerModel, RigidFormationFollower
from orchestrator.api import prepare_system
from orchestrator.cli import main
from orchestrator.observers import MemoryRecorder, Observer
from orchestrator.plots import read_results
from orchestrator.simulation import Simulation

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "scenarios" / "leader_follower.toml"

# values of components/parameters.toml used by the hand calculations (checked against the file first)
RPM = 2.0 * math.pi / 60.0
TABLE_RPM = [1300, 1400, 1500, 1600, 1700, 1800, 1900, 2000, 2100, 2200, 2300]
TABLE_NM = [2530, 2530, 2512, 2468, 2364, 2244, 2128, 1960, 1781, 1547, 1335]
OMEGA_GOV, CHI, J_E, ZETA_E = 2300.0 * RPM, 10.0, 15.0, 1.0
TAU_FD, LAMBDA, G_FD, DELTA_T = 1800.0, 1.0, 27.35316, 0.25
G9, G10, G12, G13 = 2.16166, 1.92000, 1.51200, 1.26984


def test_parameter_file_has_the_values_of_the_hand_calculations(params):
    e, c, t = params["engine"], params["clutch"], params["transmission"]
    assert e["torque_table_rpm"] == TABLE_RPM and e["torque_table_Nm"] == TABLE_NM
    assert (e["Omega_gov_rpm"] * RPM, e["chi"], e["J_e"], e["zeta_e"]) == (OMEGA_GOV, CHI, J_E, ZETA_E)
    assert (c["tau_f_max_d"], c["lambda"], t["g_FD"], t["delta_t"]) == (TAU_FD, LAMBDA, G_FD, DELTA_T)
    assert [t["gear_ratios"][i - 1] for i in (9, 10, 12, 13)] == [G9, G10, G12, G13]


# ------------------------------------------------------------------------------------------------------
# table engine


def _taper(omega):
    return math.tanh(max(0.0, OMEGA_GOV - omega) / CHI)


def test_table_engine_torque_at_the_table_speeds_is_table_times_throttle_times_taper(params):
    e = TableEngine(params)
    for rpm, nm in zip(TABLE_RPM, TABLE_NM):
        for throttle in (1.0, 0.9, 0.37):
            assert e.torque(rpm * RPM, throttle) == pytest.approx(throttle * nm * _taper(rpm * RPM), rel=1e-12)
    # at 1800 rpm by hand: tanh((2300 - 1800) rpm / 10 rad/s) = tanh(5.23599) = 1 - 2 exp(-10.472) = 0.99994336
    assert e.torque(1800 * RPM, 0.9) == pytest.approx(0.9 * 2244 * 0.99994336, rel=1e-8)
    assert e.torque(2300 * RPM, 1.0) == 0.0 and e.torque(2400 * RPM, 1.0) == 0.0  # governor cut-off
    # the table is held beyond its ends (no extrapolation of the end cubics)
    assert e.full_load_torque(1000 * RPM) == 2530 and e.full_load_torque(2500 * RPM) == 1335


def test_table_interpolation_is_monotone_between_nodes(params):
    f = TableEngine(params).full_load
    for (x0, y0), (x1, y1) in zip(zip(TABLE_RPM, TABLE_NM), zip(TABLE_RPM[1:], TABLE_NM[1:])):
        v = np.array([f(x) for x in np.linspace(x0, x1, 401)])
        assert v.min() >= min(y0, y1) - 1e-9 and v.max() <= max(y0, y1) + 1e-9, (x0, x1)
        steps = np.diff(v) * np.sign(y1 - y0)
        assert np.all(steps >= -1e-9), (x0, x1)  # never against the data's direction
        if y0 == y1:
            assert np.max(np.abs(v - y0)) < 1e-9  # the flat 1300-1400 rpm piece stays flat


def test_interpolation_matches_scipy_pchip(params):
    x = np.linspace(1300, 2300, 5001)
    ref = PchipInterpolator(TABLE_RPM, TABLE_NM)(x)
    mine = MonotoneCubic(TABLE_RPM, TABLE_NM)
    assert np.max(np.abs([mine(v) - r for v, r in zip(x, ref)])) < 1e-9
    # data with extrema, flat pieces, uneven spacing, and the two-node case
    rng = np.random.default_rng(7)
    cases = [(np.cumsum(rng.uniform(0.1, 3.0, 9)), rng.normal(size=9)) for _ in range(5)]
    cases += [([0.0, 1.0, 2.0, 3.0, 4.0], [0.0, 1.0, 1.0, 0.5, 3.0]), ([0.0, 2.0], [1.0, -3.0])]
    for xs, ys in cases:
        t = np.linspace(xs[0], xs[-1], 777)
        f = MonotoneCubic(xs, ys)
        assert np.max(np.abs([f(v) for v in t] - PchipInterpolator(xs, ys)(t))) < 1e-12


@pytest.mark.parametrize(
    "xs, ys, words",
    [
        ([1300, 1300, 1400], [1, 2, 3], "strictly increasing"),
        ([1300], [2530], "at least two"),
        ([1300, 1400], [2530], "equal count"),
        ([1300, float("nan")], [1, 2], "finite"),
    ],
)
def test_bad_tables_are_parameter_errors(xs, ys, words):
    with pytest.raises(ParameterError, match=words):
        MonotoneCubic(xs, ys, "engine.torque_table_rpm")


def test_negative_table_torque_names_the_key(params):
    params["engine"]["torque_table_Nm"][3] = -5.0
    with pytest.raises(ParameterError, match="engine.torque_table_Nm"):
        TableEngine(params)


def test_table_engine_shaft_against_solve_ivp():
    m = TableEngineModel()
    m.set_parameter("initial.speed", 2000.0)  # rpm at the interface
    m.initialize(0.0)
    for name, value in (("clutch_locked", False), ("throttle", 0.8), ("clutch_torque", 900.0), ("pump_torque", 30.0)):
        m.set_input(name, value)
    full = PchipInterpolator(TABLE_RPM, TABLE_NM)

    def rhs(_, w):
        return [(0.8 * float(full(w[0] / RPM)) * _taper(w[0]) - ZETA_E * w[0] - 930.0) / J_E]

    sol = solve_ivp(rhs, (0.0, 2.0), [2000.0 * RPM], rtol=1e-11, atol=1e-11, dense_output=True)
    for k in range(200):
        m.do_step(k * 0.01, 0.01)
        if (k + 1) % 50 == 0:
            t = (k + 1) * 0.01
            assert m.outputs()["speed"] * RPM == pytest.approx(sol.sol(t)[0], abs=1e-7)
    w = m.outputs()["speed"] * RPM
    assert m.outputs()["torque"] == pytest.approx(0.8 * float(full(w / RPM)) * _taper(w), rel=1e-10)
    assert sol.sol(2.0)[0] > 2000.0 * RPM + 5.0  # it did accelerate: the check is not of a resting shaft


def test_table_engine_speaks_rpm_at_its_interface():
    m = TableEngineModel()
    m.initialize(0.0)
    m.set_input("clutch_locked", True)
    m.set_input("transmission_input_speed", 1950.0)  # rpm
    m.set_input("throttle", 1.0)
    out = m.outputs()
    full = float(PchipInterpolator(TABLE_RPM, TABLE_NM)(1950.0))
    assert out["speed"] == out["speed_rpm"] == pytest.approx(1950.0, rel=1e-15)
    assert out["full_load_torque"] == pytest.approx(full, rel=1e-12)
    assert out["power"] == pytest.approx(out["torque"] * 1950.0 * RPM, rel=1e-12)
    m.do_step(0.0, 0.01)  # locked: the state follows the shaft, in rad/s inside
    assert m.states[0] == pytest.approx(1950.0 * RPM, rel=1e-15)
    units = {v.name: v.unit for v in m.variables}
    assert units["speed"] == units["transmission_input_speed"] == units["initial.speed"] == "rpm"


# ------------------------------------------------------------------------------------------------------
# tanh clutch


def _clutch(gear=12):
    m = TanhClutchTransmissionModel()
    m.set_parameter("initial.gear", gear)
    m.initialize(0.0)
    return m


def test_tanh_clutch_torque_and_speeds_by_hand():
    m = _clutch(12)
    w_in = 1.512 * 0.5 * 27.35316 * (4.4 + 4.6)  # 186.1109 rad/s
    for name, value in (
        ("sprocket_speed_left", 4.4),
        ("sprocket_speed_right", 4.6),
        ("engine_speed", w_in + 0.7),
        ("clutch_command", 0.8),
        ("gear_command", 12),
    ):
        m.set_input(name, value)
    out = m.outputs()
    tau = 0.8 * 1800.0 * 0.6043677771171636  # tanh(0.7) = 0.60437
    assert out["input_speed"] == pytest.approx(w_in, rel=1e-14)
    assert out["slip_speed"] == pytest.approx(0.7, rel=1e-9)
    assert out["clutch_torque"] == pytest.approx(tau, rel=1e-12)  # 870.29 N m
    assert out["output_torque"] == pytest.approx(1.512 * tau, rel=1e-12)
    assert out["locked"] is False and out["gear"] == 12
    m.set_input("engine_speed", w_in - 3.0)  # engine slower than the shaft: the clutch brakes the shaft
    assert m.outputs()["clutch_torque"] == pytest.approx(-0.8 * 1800.0 * math.tanh(3.0), rel=1e-12)


def test_tanh_clutch_shift_deviation_by_hand():
    m = _clutch(9)
    m.set_input("sprocket_speed_left", 3.5)
    m.set_input("sprocket_speed_right", 3.5)
    w9 = 2.16166 * 0.5 * 27.35316 * 7.0
    m.set_input("engine_speed", w9 + 0.5)
    tau9 = 1800.0 * math.tanh(0.5)
    m.set_input("gear_command", 10)
    m.do_step(0.0, 0.02)  # the shift happens at the start of the step with the torque of that instant
    d = (2.16166 - 1.92000) * tau9 * math.exp(-0.02 / 0.25)
    w10 = 1.92 * 0.5 * 27.35316 * 7.0
    tau10 = 1800.0 * math.tanh(w9 + 0.5 - w10)
    out = m.outputs()
    assert out["gear"] == 10 and out["input_speed"] == pytest.approx(w10, rel=1e-14)
    assert out["output_torque"] == pytest.approx(1.92 * tau10 + d, rel=1e-12)
    m.do_step(0.02, 0.5)
    assert m.outputs()["output_torque"] == pytest.approx(1.92 * tau10 + d * math.exp(-0.5 / 0.25), rel=1e-12)


def test_tanh_clutch_has_no_stick_state():
    m = TanhClutchTransmissionModel()
    names = {v.name for v in m.variables}
    assert "initial.locked" not in names and "lock_torque" not in names
    assert not any(n.startswith("clutch.tau_f_max_s") or n.startswith("clutch.lock_slip") for n in names)
    m.initialize(0.0)
    m.set_input("engine_speed", 0.0)  # a locked clutch would carry any torque here; this one slips
    assert m.outputs()["locked"] is False


# ------------------------------------------------------------------------------------------------------
# rigid-formation follower


B0_THETA, B1_THETA = 2.0 + 0.05 * 0.1 / 2, -2.0 + 0.05 * 0.1 / 2  # Tustin, Kp 2, Ki 0.05, Ts 0.1
B0_V, B1_V = 5.0 + 1.0 * 0.1 / 2, -5.0 + 1.0 * 0.1 / 2  # Kp_v 5, Ki_v 1


def test_rigid_follower_reference_point_and_commands_by_hand(params):
    f = RigidFormationFollower(params)  # D_long 50 m, D_lat -1 m, k_x 0.1 1/s
    # leader at (100, 50) heading north: the slot is 50 m south and 1 m east (to its right) = (101, 0)
    out = f.update(0.0, 103.0, -4.0, math.radians(80.0), 4.39, 100.0, 50.0, math.pi / 2, 4.0, 0.9, 11)
    assert f.reference_point == pytest.approx((101.0, 0.0), abs=1e-12)
    assert f.longitudinal_error == pytest.approx(-4.0, abs=1e-12)  # 4 m behind the slot (too far)
    assert f.lateral_error == pytest.approx(-2.0, abs=1e-12)  # 2 m right of it (east of a northbound slot)
    # no yaw rate yet: V_d = v_L i_L - k_x e = (0, 4) - 0.1 (2, -4) = (-0.2, 4.4)
    theta_ref = math.atan2(4.4, -0.2)  # 92.60 deg
    e1 = math.degrees(theta_ref) - 80.0
    v_e1 = math.hypot(0.2, 4.4) - 4.39
    assert f.v_ref == pytest.approx(math.hypot(0.2, 4.4), rel=1e-14)
    assert out.steering_angle_deg == pytest.approx(B0_THETA * e1, rel=1e-12)  # 25.2 deg, to the left
    assert out.throttle == pytest.approx(0.9 + B0_V * v_e1, rel=1e-12)  # 0.9734
    assert (out.gear_command, out.clutch_command) == (11, 1.0)

    # next sample: the leader has yawed 0.01 rad to the right; the slot, 50 m behind, swings to its left
    h = math.pi / 2 - 0.01
    lx, ly = 100.0, 50.4
    i_l, j_l = np.array([math.cos(h), math.sin(h)]), np.array([-math.sin(h), math.cos(h)])
    p_ref = np.array([lx, ly]) - 50.0 * i_l - 1.0 * j_l
    r = p_ref - np.array([lx, ly])
    omega = -0.01 / 0.1
    v_slot = 4.0 * i_l + omega * np.array([-r[1], r[0]])  # rigid body: v_P = v_L + omega k x r
    v_d = v_slot - 0.1 * (np.array([103.0, -3.56]) - p_ref)
    e2 = math.degrees(math.atan2(v_d[1], v_d[0])) - 80.0
    speed2 = float(np.hypot(*v_d)) - 0.012  # 6.4 m/s asked for: a follower nearly that fast keeps the
    v_e2 = 0.012  # throttle inside its limits, so the PI sum can be checked
    out2 = f.update(0.1, 103.0, -3.56, math.radians(80.0), speed2, lx, ly, h, 4.0, 0.9, 11)
    assert f.leader_yaw_rate == pytest.approx(omega, rel=1e-9)
    assert f.reference_point == pytest.approx(tuple(p_ref), abs=1e-12)
    assert out2.steering_angle_deg == pytest.approx(B0_THETA * e1 + B0_THETA * e2 + B1_THETA * e1, rel=1e-9)
    assert out2.throttle == pytest.approx(0.9 + B0_V * v_e1 + B0_V * v_e2 + B1_V * v_e1, rel=1e-9)
    out3 = f.update(0.2, 103.0, -3.1, math.radians(80.0), 2.0, lx, ly + 0.4, h, 4.0, 0.9, 11)
    assert out3.throttle == 1.0  # 2 m/s too slow: saturated at the throttle limit
    assert v_d[0] < -4.0  # the slot runs west (the leader's left) at 5 m/s: the follower is sent that way


def test_rigid_follower_starts_on_its_slot_in_the_paper_case(params):
    f = RigidFormationFollower(params)
    out = f.update(0.0, 70.0, 209.0, 0.0, 3.0, 120.0, 210.0, 0.0, 3.0, 0.9, 9)
    assert f.reference_point == pytest.approx((70.0, 209.0), abs=1e-12)
    assert (f.longitudinal_error, f.lateral_error, f.theta_ref) == (0.0, 0.0, 0.0)
    assert out.steering_angle_deg == 0.0 and out.throttle == pytest.approx(0.9, abs=1e-15)


def test_rigid_follower_model_gives_the_steering_angle_in_rad():
    m = RigidFollowerModel()
    m.initialize(0.0)
    values = dict(
        x=103.0,
        y=-4.0,
        heading=math.radians(80.0),
        speed=4.39,
        leader_x=100.0,
        leader_y=50.0,
        leader_heading=math.pi / 2,
        leader_speed=4.0,
        leader_throttle=0.9,
        leader_gear=11,
    )
    for n, v in values.items():
        m.set_input(n, v)
    m.do_step(0.0, 0.1)
    e1 = math.degrees(math.atan2(4.4, -0.2)) - 80.0
    assert m.outputs()["steering_angle"] == pytest.approx(math.radians(B0_THETA * e1), rel=1e-12)
    assert {v.name: v.unit for v in m.OUTPUTS}["steering_angle"] == "rad"


@pytest.mark.parametrize(
    "cls, inputs",
    [
        (TableEngineModel, dict(throttle=0.7, clutch_torque=800.0, pump_torque=20.0, clutch_locked=False)),
        (
            TanhClutchTransmissionModel,
            dict(engine_speed=190.0, sprocket_speed_left=3.0, sprocket_speed_right=3.1, gear_command=10),
        ),
        (
            RigidFollowerModel,
            dict(
                x=70.0,
                y=208.0,
                heading=0.05,
                speed=3.0,
                leader_x=121.0,
                leader_y=210.0,
                leader_heading=-0.02,
                leader_speed=3.2,
                leader_throttle=0.9,
                leader_gear=10,
            ),
        ),
    ],
)
def test_model_state_round_trips(cls, inputs):
    a = cls()
    a.initialize(0.0)
    for n, v in inputs.items():
        a.set_input(n, v)
    for k in range(7):
        a.do_step(k * 0.05, 0.05)
    state = a.get_state()
    b = cls()
    b.set_state(state)
    for k in range(7, 15):
        a.set_input(next(iter(inputs)), list(inputs.values())[0] * 1.01)
        b.set_input(next(iter(inputs)), list(inputs.values())[0] * 1.01)
        a.do_step(k * 0.05, 0.05)
        b.do_step(k * 0.05, 0.05)
        assert a.outputs() == b.outputs()


def _nudge(value):
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return value + 1
    return value + 0.1 + 0.01 * abs(value)


def _affected(cls, inputs, parameters, steps):
    """Per input, the outputs that change when only that input changes (at a communication point after
    ``steps`` steps; before the first step if 0)."""

    def fresh():
        m = cls()
        for n, v in parameters.items():
            m.set_parameter(n, v)
        m.initialize(0.0)
        for n, v in inputs.items():
            m.set_input(n, v)
        for k in range(steps):
            m.do_step(k * 0.1, 0.1)
        return m

    base = fresh().outputs()
    out = {}
    for name, value in inputs.items():
        m = fresh()
        m.set_input(name, _nudge(value))
        now = m.outputs()
        out[name] = {o for o in base if now[o] != base[o]}
    return out


DEPENDENCY_CASES = [
    (
        TableEngineModel,
        {"initial.speed": 2100.0},
        [
            dict(
                throttle=0.7, clutch_torque=800.0, pump_torque=20.0, clutch_locked=True, transmission_input_speed=2050.0
            ),
            dict(
                throttle=0.7,
                clutch_torque=800.0,
                pump_torque=20.0,
                clutch_locked=False,
                transmission_input_speed=2050.0,
            ),
        ],
    ),
    (
        TanhClutchTransmissionModel,
        {"initial.gear": 10},
        [
            dict(
                engine_speed=200.0,
                gear_command=10,
                clutch_command=0.9,
                sprocket_speed_left=3.8,
                sprocket_speed_right=3.7,
            )
        ],
    ),
    (
        RigidFollowerModel,
        {},
        [
            dict(
                x=70.5,
                y=208.7,
                heading=0.03,
                speed=3.0,
                leader_x=120.0,
                leader_y=210.0,
                leader_heading=0.01,
                leader_speed=3.05,
                leader_throttle=0.9,
                leader_gear=10,
            )
        ],
    ),
]


@pytest.mark.parametrize("cls, parameters, bases", DEPENDENCY_CASES, ids=lambda c: getattr(c, "__name__", ""))
def test_declared_direct_dependencies_are_the_measured_ones(cls, parameters, bases):
    """The master orders its exchange by these: an undeclared feedthrough would read a stale value."""
    for steps, attr in ((0, "initial"), (3, "depends")):
        seen: dict[str, set[str]] = {o.name: set() for o in cls.OUTPUTS}
        for inputs in bases:
            for name, outs in _affected(cls, inputs, parameters, steps).items():
                for o in outs:
                    seen[o].add(name)
        for o in cls.OUTPUTS:
            declared = o.depends if attr == "depends" or o.initial_depends is None else o.initial_depends
            assert seen[o.name] == set(declared), (cls.__name__, attr, o.name)


@pytest.fixture(scope="module")
def alt_fmu_dir(project_fmu_dir):
    return project_fmu_dir


@pytest.mark.parametrize("spec", ALTERNATIVE_FMUS, ids=lambda s: s.key)
def test_alternative_fmus_pass_fmpy_validation(alt_fmu_dir, spec):
    assert validate_fmu(str(spec.path(alt_fmu_dir))) == []


# ------------------------------------------------------------------------------------------------------
# in the paper scenario: the leader with the table engine, the follower with the tanh clutch


class _InputProbe(Observer):
    """Reads connected inputs straight from the instances (observers see outputs only)."""

    def __init__(self, every: int):
        self.every, self.sim, self.rows = every, None, []

    def on_step(self, n, t):
        if n % self.every:
            return
        inst = dict(zip(self.sim.algorithm.names, self.sim.algorithm.instances))
        self.rows.append(
            (
                t,
                inst["leader.engine"].get(["speed", "transmission_input_speed"]),
                inst["leader.clutch_transmission"].get(["engine_speed", "input_speed"]),
                inst["leader.steering"].get(["engine_speed"])[0],
            )
        )


TANH_STEP = 2.5e-4


@pytest.fixture(scope="module")
def alt_run():
    _, structure = prepare_system(
        PAPER,
        step=TANH_STEP,
        overrides={
            "vehicles.leader.fmus.engine": "engine_table",
            "vehicles.follower.fmus.clutch_transmission": "clutch_tanh",
        },
    )
    names = [
        "leader.engine.speed",
        "leader.engine.torque",
        "leader.controller.throttle",
        "leader.body.speed",
        "leader.clutch_transmission.locked",
        "follower.engine.speed",
        "follower.engine.torque",
        "follower.steering.pump_torque",
        "follower.clutch_transmission.clutch_torque",
        "follower.clutch_transmission.slip_speed",
        "follower.clutch_transmission.locked",
        "follower.clutch_transmission.input_speed",
        "follower.body.speed",
        "follower.controller.clutch_command",
        "follower.controller.throttle",
    ]
    mem = MemoryRecorder(names, interval=1)
    probe = _InputProbe(40)
    sim = Simulation(structure, TANH_STEP, "jacobi", [mem, probe])
    probe.sim = sim
    with sim:
        sim.run(1.0)
    return mem, probe


@pytest.mark.slow
def test_table_engine_drives_the_leader_with_the_table_torque(alt_run):
    mem, _ = alt_run
    rpm, tau = mem["leader.engine.speed"], mem["leader.engine.torque"]
    throttle = mem["leader.controller.throttle"]
    full = PchipInterpolator(TABLE_RPM, TABLE_NM)(rpm)
    taper = np.tanh(np.maximum(0.0, OMEGA_GOV - rpm * RPM) / CHI)
    assert np.allclose(tau, throttle * full * taper, rtol=1e-10, atol=0.0)
    assert np.all(mem["leader.clutch_transmission.locked"] == 1)  # the paper's clutch stays locked
    # it starts from the paper engine's trim (2201.7 rpm, 3.02 m/s) and settles where the table's torque
    # balances the load: a little lower, since the table gives 8 % less torque there than the polynomial
    assert rpm[0] == pytest.approx(2201.70, abs=0.01)
    assert 2150.0 < rpm[-1] < rpm[0] and 2.9 < mem["leader.body.speed"][-1] < 3.02


@pytest.mark.slow
def test_rpm_output_arrives_in_rad_s_at_the_clutch_and_the_steering(alt_run):
    _, probe = alt_run
    assert len(probe.rows) == 101
    for t, (speed_rpm, w_in_rpm), (clutch_w_e, clutch_w_in), steering_w_e in probe.rows:
        assert clutch_w_e == pytest.approx(speed_rpm * math.pi / 30.0, rel=1e-13), t
        assert steering_w_e == pytest.approx(speed_rpm * math.pi / 30.0, rel=1e-13), t
        assert w_in_rpm == pytest.approx(clutch_w_in * 30.0 / math.pi, rel=1e-13), t  # and back in rpm
        assert 2100.0 < speed_rpm < 2300.0 and 220.0 < clutch_w_e < 241.0


@pytest.mark.slow
def test_tanh_clutch_slips_throughout_and_the_engine_balance_closes(alt_run):
    mem, _ = alt_run
    t = mem.time
    slip, tau_c = mem["follower.clutch_transmission.slip_speed"], mem["follower.clutch_transmission.clutch_torque"]
    assert np.all(mem["follower.clutch_transmission.locked"] == 0)
    assert np.allclose(
        tau_c, mem["follower.controller.clutch_command"] * TAU_FD * np.tanh(slip / LAMBDA), rtol=1e-12, atol=1e-9
    )
    # the engine shaft (eq. 40) across three FMUs, J_e dw/dt = tau_e - zeta_e w - tau_c - tau_pump, over each
    # step: the clutch and pump torques held from its start (zero-order hold), the engine's own terms by the
    # trapezoid rule; steps that start with a new throttle command (held value != recorded value) are left out
    w = mem["follower.engine.speed"]
    own = (mem["follower.engine.torque"] - ZETA_E * w) / J_E
    held = (tau_c + mem["follower.steering.pump_torque"]) / J_E
    step_rate = np.diff(w) / np.diff(t)
    balance = 0.5 * (own[:-1] + own[1:]) - held[:-1]
    same = np.diff(mem["follower.controller.throttle"]) == 0
    assert (~same).sum() <= 10
    assert np.max(np.abs(step_rate - balance)[same]) < 1e-4  # rad/s^2, against rates up to 60 rad/s^2
    assert np.max(np.abs(step_rate)) > 30.0
    # quasi-steady after the break-away: the slip carries the load at about 0.77 rad/s, the tractor keeps going
    assert 0.6 < slip[-1] < 0.9 and abs(step_rate[-1]) < 0.5 and mem["follower.body.speed"][-1] > 2.9
    # smooth at this step: no step-to-step flip of the clutch torque
    assert np.max(np.abs(np.diff(tau_c[t > 0.05]))) < 5.0


@pytest.mark.slow
def test_tanh_clutch_at_a_1_ms_step_limit_cycles():
    """The documented reason for the smaller step: explicit coupling of a 0.2 ms pole at 1 ms."""
    _, structure = prepare_system(PAPER, overrides={"vehicles.follower.fmus.clutch_transmission": "clutch_tanh"})
    mem = MemoryRecorder(["follower.clutch_transmission.clutch_torque"], interval=1)
    with Simulation(structure, 1e-3, "jacobi", [mem]) as sim:
        sim.run(0.05)
    flips = np.diff(mem["follower.clutch_transmission.clutch_torque"][20:])
    # nearly period 2, +-1000 N m: the torque jumps back and forth from step to step
    assert np.median(np.abs(flips)) > 500.0 and np.mean(flips[1:] * flips[:-1] < 0) > 0.8


# ------------------------------------------------------------------------------------------------------
# `traverse compare-followers`: the rigid follower in the paper scenario, beside the paper's follower

COMPARE_STOP = 23.0


@pytest.fixture(scope="module")
def compare_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("compare")
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(["compare-followers", "--out", str(out), "--stop", str(COMPARE_STOP), "-q"])
    return code, out, buf.getvalue()


def _slot_error(col, follower):
    """Follower position minus its slot (50 m behind, 1 m right of the leader), in the leader frame."""
    h = col["leader.body.heading"]
    rot = np.stack([np.stack([np.cos(h), np.sin(h)], -1), np.stack([-np.sin(h), np.cos(h)], -1)], 1)  # rows i_L, j_L
    lead = np.stack([col["leader.body.x"], col["leader.body.y"]], -1)
    slot = lead + np.einsum("nij,i->nj", rot, np.array([-50.0, -1.0]))
    rel = np.stack([col[f"{follower}.body.x"], col[f"{follower}.body.y"]], -1) - slot
    return np.einsum("nij,nj->ni", rot, rel)


@pytest.mark.slow
def test_compare_command_writes_the_figure_and_the_numbers(compare_run):
    code, out, text = compare_run
    assert code == 0
    assert (out / "followers.png").stat().st_size > 30_000
    col = read_results(out / "results.csv")
    assert col["time"][-1] == COMPARE_STOP
    with open(out / "followers.csv") as fh:
        rows = {r["vehicle"]: r for r in csv.DictReader(fh)}
    assert set(rows) == {"leader", "follower_flexible", "follower_rigid"}
    assert rows["follower_rigid"]["fmu"] == "follower_rigid" and rows["follower_flexible"]["fmu"] == "follower"
    late = col["time"] >= 20.0
    for v in rows:
        assert float(rows[v]["max_drawbar_deg_after"]) == pytest.approx(
            np.degrees(np.max(np.abs(col[f"{v}.body.drawbar_angle"][late]))), rel=1e-12
        )
    for v in ("follower_flexible", "follower_rigid"):
        err = np.linalg.norm(_slot_error(col, v), axis=1)
        assert float(rows[v]["error_rms"]) == pytest.approx(np.sqrt(np.mean(err**2)), rel=1e-9)
        assert float(rows[v]["error_max"]) == pytest.approx(err.max(), rel=1e-9)
    assert "follower_rigid" in text and "formation error RMS [m]" in text  # the table is printed too
    assert (out / "followers.md").read_text().count("\n") == 5


@pytest.mark.slow
def test_rigid_follower_copies_the_leaders_oscillation_where_the_flexible_one_does_not(compare_run):
    _, out, _ = compare_run
    with open(out / "followers.csv") as fh:
        rows = {r["vehicle"]: r for r in csv.DictReader(fh)}
    phi = {v: float(r["max_drawbar_deg_after"]) for v, r in rows.items()}
    # the paper's claim, measured: the leader's turn swings its drawbar by degrees; the rigid follower, whose
    # slot 50 m behind swings sideways with every leader yaw, swings its own more; the flexible one hardly
    assert phi["leader"] > 2.0
    assert phi["follower_rigid"] > 1.5 * phi["leader"]
    assert phi["follower_flexible"] < 0.25 * phi["leader"]
    # the rigid one does keep closer to its slot: that is what it trades the payload's calm for
    assert float(rows["follower_rigid"]["error_max"]) < float(rows["follower_flexible"]["error_max"])
