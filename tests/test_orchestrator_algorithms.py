"""Master algorithms against analytic solutions and exact discrete recursions of the example FMUs.

The example models (components/examples.py) integrate with classical Runge-Kutta 4 in ceil(h / max_step)
equal sub-steps with their inputs held, so what a master feeds them determines the numbers exactly: each
test rebuilds that recursion in numpy and compares to round-off, then checks the co-simulation error
against the continuous solution (first order in h for both Jacobi and Gauss-Seidel: it halves when h does).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import expm

from orchestrator.algorithms import GaussSeidel, Jacobi, algebraic_loops, gauss_seidel_order
from orchestrator.errors import AlgebraicLoopError, OrchestratorError, StructureError
from orchestrator.observers import CsvRecorder, MemoryRecorder
from orchestrator.simulation import Simulation
from orchestrator.structure import Component, Connection, Event, build_structure, describe


@pytest.fixture(scope="session")
def fmus(example_fmus):
    return example_fmus


def run(structure, h, stop, algorithm="jacobi", interval=1, start=0.0):
    rec = MemoryRecorder(interval=interval)
    with Simulation(structure, h, algorithm, [rec]) as sim:
        result = sim.run(stop, start_time=start)
    return rec, result


def rk4_factor(z: float, m: int) -> float:
    """Amplification of m RK4 steps of y' = lambda y with lambda dt = z."""
    return (1 + z + z * z / 2 + z**3 / 6 + z**4 / 24) ** m


def substeps(h: float, max_step: float) -> int:
    return max(1, math.ceil(h / max_step - 1e-9))  # the rule of ComponentModel.integrate


# ------------------------------------------------------------------------------------------------------
# two integrators in a feedback loop: x1' = -x2, x2' = x1 (a harmonic oscillator, x1 = cos t, x2 = sin t)


def oscillator(fmus):
    return build_structure(
        [
            Component("I1", fmus["example_integrator"], parameters={"initial.x": 1.0}),
            Component("G", fmus["example_gain"], parameters={"k": -1.0}),
            Component("I2", fmus["example_integrator"]),
        ],
        [
            Connection(("I2", "y"), ("G", "u")),
            Connection(("G", "y"), ("I1", "u")),
            Connection(("I1", "y"), ("I2", "u")),
        ],
    )


def oscillator_recursion(h: float, n: int, gauss_seidel: bool) -> np.ndarray:
    x = np.array([1.0, 0.0])
    out = [x.copy()]
    for _ in range(n):
        x1 = x[0] - h * x[1]  # I1 integrates the gain's output of t_n exactly (input held, RK4 exact)
        x2 = x[1] + h * (x1 if gauss_seidel else x[0])  # GS: I2 sees I1 already at t_{n+1}
        x = np.array([x1, x2])
        out.append(x.copy())
    return np.array(out)


@pytest.mark.parametrize("algorithm", ["jacobi", "gauss-seidel"])
def test_oscillator_matches_discrete_recursion_and_converges_first_order(fmus, algorithm):
    structure = oscillator(fmus)
    errors = []
    for h in (0.02, 0.01, 0.005):
        rec, result = run(structure, h, 1.0, algorithm)
        n = round(1.0 / h)
        ref = oscillator_recursion(h, n, algorithm == "gauss-seidel")
        np.testing.assert_allclose(rec["I1.y"], ref[:, 0], rtol=0, atol=1e-13)
        np.testing.assert_allclose(rec["I2.y"], ref[:, 1], rtol=0, atol=1e-13)
        np.testing.assert_allclose(rec["G.y"], -ref[:, 1], rtol=0, atol=1e-13)  # feedthrough at the same instant
        errors.append(math.hypot(rec["I1.y"][-1] - math.cos(1.0), rec["I2.y"][-1] - math.sin(1.0)))
    ratios = [errors[0] / errors[1], errors[1] / errors[2]]
    assert all(1.8 < r < 2.2 for r in ratios), (errors, ratios)
    if algorithm == "gauss-seidel":
        assert result.order == ("I1", "I2", "G")


def test_jacobi_and_gauss_seidel_differ_as_explicit_and_symplectic_euler(fmus):
    structure = oscillator(fmus)
    h, n = 0.1, 50
    jac, _ = run(structure, h, n * h, "jacobi")
    gs, _ = run(structure, h, n * h, "gauss-seidel")
    r_jac = np.hypot(jac["I1.y"], jac["I2.y"])
    r_gs = np.hypot(gs["I1.y"], gs["I2.y"])
    # explicit Euler multiplies the radius by sqrt(1 + h^2) per step; symplectic Euler keeps it bounded
    assert r_jac[-1] == pytest.approx((1 + h * h) ** (n / 2), rel=1e-12)
    assert np.all(np.abs(r_gs - 1) < h)


# ------------------------------------------------------------------------------------------------------
# two chained first-order lags: A: y_a' = 1 - y_a (u = 1 by start value), B: T_b y_b' = K y_a - y_b


LAG_A, LAG_B, K_B = 1.0, 0.5, 2.0


def lag_chain(fmus):
    comps = [
        Component("A", fmus["example_lag"], parameters={"T": LAG_A}, start_values={"u": 1.0}),
        Component("B", fmus["example_lag"], parameters={"T": LAG_B, "K": K_B}),
    ]
    return build_structure(comps, [Connection(("A", "y"), ("B", "u"))])


def lag_chain_exact(t):
    ya = 1 - math.exp(-t / LAG_A)
    yb = K_B * (1 - (LAG_A * math.exp(-t / LAG_A) - LAG_B * math.exp(-t / LAG_B)) / (LAG_A - LAG_B))
    return ya, yb


def lag_chain_recursion(h, n, gauss_seidel):
    m = substeps(h, 1e-2)
    fa, fb = rk4_factor(-h / m / LAG_A, m), rk4_factor(-h / m / LAG_B, m)
    ya, yb = 0.0, 0.0
    out = [(ya, yb)]
    for _ in range(n):
        ya_new = 1.0 + (ya - 1.0) * fa
        ub = ya_new if gauss_seidel else ya
        yb = K_B * ub + (yb - K_B * ub) * fb
        ya = ya_new
        out.append((ya, yb))
    return np.array(out)


@pytest.mark.parametrize("algorithm", ["jacobi", "gauss-seidel"])
def test_lag_chain_recursion_and_first_order_error(fmus, algorithm):
    structure = lag_chain(fmus)  # no output depends directly on an input: GS keeps the order A, B
    errors = []
    for h in (0.04, 0.02, 0.01):
        rec, _ = run(structure, h, 1.0, algorithm)
        ref = lag_chain_recursion(h, round(1.0 / h), algorithm == "gauss-seidel")
        np.testing.assert_allclose(rec["A.y"], ref[:, 0], rtol=0, atol=1e-13)
        np.testing.assert_allclose(rec["B.y"], ref[:, 1], rtol=0, atol=1e-13)
        errors.append(abs(rec["B.y"][-1] - lag_chain_exact(1.0)[1]))
    assert 1.8 < errors[0] / errors[1] < 2.2 and 1.8 < errors[1] / errors[2] < 2.2, errors


# ------------------------------------------------------------------------------------------------------
# two masses on springs to ground, coupled by a spring-damper (force/displacement coupling)


M1, C1, M2, C2, CC, DC = 1.0, 10.0, 2.0, 20.0, 50.0, 0.5


def two_masses(fmus):
    return build_structure(
        [
            Component("m1", fmus["example_mass"], parameters={"m": M1, "c": C1, "initial.x": 0.1}),
            Component("spring", fmus["example_coupling"], parameters={"c": CC, "d": DC}),
            Component("m2", fmus["example_mass"], parameters={"m": M2, "c": C2}),
        ],
        [
            Connection(("m1", "x"), ("spring", "x1")),
            Connection(("m1", "v"), ("spring", "v1")),
            Connection(("m2", "x"), ("spring", "x2")),
            Connection(("m2", "v"), ("spring", "v2")),
            Connection(("spring", "F1"), ("m1", "F")),
            Connection(("spring", "F2"), ("m2", "F")),
        ],
    )


def two_masses_exact(t):
    A = np.array(
        [
            [0, 1, 0, 0],
            [-(C1 + CC) / M1, -DC / M1, CC / M1, DC / M1],
            [0, 0, 0, 1],
            [CC / M2, DC / M2, -(C2 + CC) / M2, -DC / M2],
        ]
    )
    return expm(A * t) @ np.array([0.1, 0.0, 0.0, 0.0])


@pytest.mark.parametrize("algorithm", ["jacobi", "gauss-seidel"])
def test_coupled_masses_converge_first_order(fmus, algorithm):
    structure = two_masses(fmus)
    if algorithm == "gauss-seidel":
        # m1.a and m2.a depend on their force inputs, so the three form one FMU group: structure order
        assert gauss_seidel_order(structure) == ("m1", "spring", "m2")
    errors = []
    for h in (0.004, 0.002, 0.001):
        rec, _ = run(structure, h, 0.5, algorithm)
        exact = two_masses_exact(0.5)
        got = np.array([rec["m1.x"][-1], rec["m1.v"][-1], rec["m2.x"][-1], rec["m2.v"][-1]])
        errors.append(np.linalg.norm(got - exact))
    assert 1.8 < errors[0] / errors[1] < 2.2 and 1.8 < errors[1] / errors[2] < 2.2, errors


# ------------------------------------------------------------------------------------------------------
# ordering


def reversed_chain(fmus):
    """R -> G1 -> G2 -> G3, every gain a direct feedthrough, declared in reverse."""
    comps = [
        Component("G3", fmus["example_gain"], parameters={"k": 5.0}),
        Component("G2", fmus["example_gain"], parameters={"k": 3.0}),
        Component("G1", fmus["example_gain"], parameters={"k": 2.0}),
        Component("R", fmus["example_ramp"], parameters={"slope": 1.0}),
    ]
    conns = [
        Connection(("G2", "y"), ("G3", "u")),
        Connection(("G1", "y"), ("G2", "u")),
        Connection(("R", "y"), ("G1", "u")),
    ]
    return build_structure(comps, conns)


def test_gauss_seidel_order_follows_dependencies_not_declaration(fmus):
    structure = reversed_chain(fmus)
    assert gauss_seidel_order(structure) == ("R", "G1", "G2", "G3")
    rec, result = run(structure, 0.1, 1.0, "gauss-seidel")
    assert result.order == ("R", "G1", "G2", "G3")
    np.testing.assert_allclose(rec["G3.y"], 30.0 * rec.time, rtol=1e-15, atol=0)


def test_jacobi_exchange_orders_feedthrough_at_the_same_instant(fmus):
    structure = reversed_chain(fmus)
    rec, _ = run(structure, 0.1, 1.0, "jacobi")
    # without dependency ordering G3 would lag the ramp by up to three communication steps
    np.testing.assert_allclose(rec["G3.y"], 30.0 * rec.time, rtol=1e-15, atol=0)


def test_exchange_is_one_batched_get_and_one_set_per_fmu(fmus):
    structure = reversed_chain(fmus)
    with Simulation(structure, 0.1) as sim:
        sim.run(0.2)
        schedule = sim.algorithm.exchange_schedule()
    assert [(c, d) for c, d, _, _ in schedule] == [
        ("R", "get"),
        ("G1", "set"),
        ("G1", "get"),
        ("G2", "set"),
        ("G2", "get"),
        ("G3", "set"),
    ]  # G3's output feeds nothing and declares no range: it is read when an observer reads it


def test_exchange_between_fmus_feeding_each_other_splits_only_the_reads_it_must(fmus):
    # m1.a depends on m1.F, which comes from the spring, which needs m1.x: m1 is read twice (x, v first)
    with Simulation(two_masses(fmus), 0.01) as sim:
        sim.run(0.02)
        schedule = sim.algorithm.exchange_schedule()
    calls = [(c, d, names) for c, d, _, names in schedule]
    assert calls[:4] == [
        ("m1", "get", ["x", "v"]),
        ("m2", "get", ["x", "v"]),
        ("spring", "set", ["x1", "v1", "x2", "v2"]),
        ("spring", "get", ["F1", "F2"]),
    ]
    assert sorted(calls[4:]) == [("m1", "get", ["a"]), ("m1", "set", ["F"]), ("m2", "get", ["a"]), ("m2", "set", ["F"])]
    assert calls.index(("m1", "set", ["F"])) < calls.index(("m1", "get", ["a"]))


def test_algebraic_loop_is_reported_with_its_variables(fmus):
    structure = build_structure(
        [Component("G1", fmus["example_gain"]), Component("G2", fmus["example_gain"])],
        [Connection(("G1", "y"), ("G2", "u")), Connection(("G2", "y"), ("G1", "u"))],
    )
    assert algebraic_loops(structure) == [["G1.u", "G1.y", "G2.u", "G2.y", "G1.u"]]
    with Simulation(structure, 0.1) as sim:
        with pytest.raises(AlgebraicLoopError) as err:
            sim.run(1.0)
        assert not sim._instances  # freed although the run never started
    assert err.value.variables == ["G1.u", "G1.y", "G2.u", "G2.y", "G1.u"]
    assert "G1.u -> G1.y -> G2.u -> G2.y -> G1.u" in str(err.value)


def test_loop_through_a_state_is_no_algebraic_loop(fmus):
    structure = oscillator(fmus)
    assert algebraic_loops(structure) == []


# ------------------------------------------------------------------------------------------------------
# multi-rate


def multirate(fmus):
    """A fast ramp (y = t) feeding a slow integrator (every 4 steps) feeding a fast gain (k = 2)."""
    return build_structure(
        [
            Component("R", fmus["example_ramp"]),
            Component("I", fmus["example_integrator"], step_multiple=4),
            Component("G", fmus["example_gain"], parameters={"k": 2.0}),
        ],
        [Connection(("R", "y"), ("I", "u")), Connection(("I", "y"), ("G", "u"))],
    )


@pytest.mark.parametrize("algorithm", ["jacobi", "gauss-seidel"])
def test_multirate_holds_inputs_and_publishes_a_staircase(fmus, algorithm):
    h, k = 0.1, 4
    rec, result = run(multirate(fmus), h, 2.0, algorithm)
    n = np.arange(21)
    # the slow integrator takes u = t at the start of each of its steps and holds it for k h; under
    # Gauss-Seidel the ramp has already stepped, so u = t + h: x(t_{4m}) = sum_{j<m} (k h) (4 j + lead) h
    lead = 1 if algorithm == "gauss-seidel" else 0
    m = n // k
    x_published = (k * h) * h * (k * m * (m - 1) / 2 + lead * m)
    np.testing.assert_allclose(rec["I.y"], x_published, rtol=0, atol=1e-13)
    # the fast gain sees the slow output of the last slow communication point, never the future value
    np.testing.assert_allclose(rec["G.y"], 2.0 * x_published, rtol=0, atol=1e-13)
    assert result.profile.do_step_calls == {"R": 20, "I": 5, "G": 20}


def test_multirate_last_step_is_shortened_to_end_at_the_stop(fmus):
    rec, result = run(multirate(fmus), 0.1, 1.8)  # the slow integrator's last step starts at 1.6
    assert rec.time[-1] == 1.8
    x16 = 0.16 * 4 * 3 / 2  # m = 4
    assert rec["I.y"][-2] == pytest.approx(x16, abs=1e-13)  # held at t = 1.7
    assert rec["I.y"][-1] == pytest.approx(x16 + 0.2 * 1.6, abs=1e-13)  # read at the stop, after 0.2 s
    assert result.profile.do_step_calls["I"] == 5


# ------------------------------------------------------------------------------------------------------
# time, units, events


def test_integer_time_lands_exactly_on_the_stop(fmus, tmp_path):
    structure = build_structure([Component("R", fmus["example_ramp"])])
    csv = tmp_path / "ramp.csv"
    rec = MemoryRecorder()
    with Simulation(structure, 0.1, observers=[rec, CsvRecorder(csv)]) as sim:
        result = sim.run(1.0)
    assert len(rec) == 11 and rec.time[-1] == 1.0 and result.stop_time == 1.0
    # no accumulated 0.30000000000000004
    assert list(rec.time) == [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0]
    lines = csv.read_text().splitlines()
    assert len(lines) == 12 and lines[-1].startswith("1.0,")
    with Simulation(structure, 0.1) as sim:
        with pytest.raises(OrchestratorError, match="whole number of base steps"):
            sim.run(1.05)


def test_recording_interval_decimates_and_keeps_the_end(fmus):
    structure = build_structure([Component("R", fmus["example_ramp"])])
    rec, _ = run(structure, 0.1, 1.0, interval=3)
    assert list(rec.time) == [0.0, 0.3, 0.6, 0.9, 1.0]


def test_unit_conversion_rpm_to_rad_per_s(fmus):
    structure = build_structure(
        [
            Component("src", fmus["example_rpm_source"], parameters={"value": 60.0}),
            Component("shaft", fmus["example_shaft"]),
        ],
        [Connection(("src", "speed"), ("shaft", "speed"))],
    )
    gain, offset = structure.conversions[("shaft", "speed")]
    assert gain == pytest.approx(2 * math.pi / 60, rel=1e-15) and offset == 0.0
    assert "[rpm -> rad/s]" in describe(structure)
    rec, _ = run(structure, 0.1, 1.0)
    np.testing.assert_allclose(rec["src.speed"], 60.0)
    np.testing.assert_allclose(rec["shaft.speed_seen"], 2 * math.pi, rtol=1e-15)
    assert rec["shaft.angle"][-1] == pytest.approx(2 * math.pi, rel=1e-13)


def test_events_set_inputs_and_tunable_parameters_on_the_grid(fmus):
    structure = build_structure(
        [
            Component("S", fmus["example_switch"], start_values={"a": 4.0, "b": -1.0}),
            Component("G", fmus["example_gain"], parameters={"k": 1.0}),
        ],
        [Connection(("S", "y"), ("G", "u"))],
        [Event(0.5, ("S", "on"), True), Event(0.8, ("G", "k"), 10.0)],
    )
    rec, _ = run(structure, 0.1, 1.0)
    t = rec.time
    expected_s = np.where(t >= 0.5 - 1e-12, 4.0, -1.0)
    np.testing.assert_array_equal(rec["S.y"], expected_s)
    np.testing.assert_array_equal(rec["G.y"], np.where(t >= 0.8 - 1e-12, 10.0, 1.0) * expected_s)
    assert list(rec["S.count"]) == [0] * 6 + [1, 2, 3, 4, 5]  # steps taken while on: from 0.5 on


def test_event_off_the_grid_is_an_error(fmus):
    structure = build_structure(
        [Component("S", fmus["example_switch"])],
        events=[Event(0.55, ("S", "on"), True, location="scenario.toml: events[0]")],
    )
    with Simulation(structure, 0.1) as sim:
        with pytest.raises(StructureError) as err:
            sim.run(1.0)
    assert "scenario.toml: events[0]: t = 0.55 s is not on the communication grid" in err.value.problems[0]
    assert "nearest 0.5 s and 0.6 s" in err.value.problems[0]


def test_dotted_instance_names_and_string_references(fmus):
    # vehicles name their instances "<vehicle>.<slot>": references split at the longest instance name
    structure = build_structure(
        [
            Component("leader.ramp", fmus["example_ramp"]),
            Component("leader.gain", fmus["example_gain"]),
            Component("leader", fmus["example_gain"], parameters={"k": -1.0}),
        ],
        [Connection("leader.ramp.y", "leader.gain.u"), Connection(("leader.gain", "y"), "leader.u")],
        [Event(0.5, "leader.gain.k", 4.0)],
    )
    assert list(structure.connections) == [("leader.gain", "u"), ("leader", "u")]
    assert structure.connections[("leader", "u")].source == ("leader.gain", "y")
    assert structure.events[0].target == ("leader.gain", "k")
    rec, _ = run(structure, 0.25, 1.0)
    k = np.where(rec.time >= 0.5, 4.0, 1.0)
    np.testing.assert_array_equal(rec["leader.gain.y"], k * rec.time)
    np.testing.assert_array_equal(rec["leader.y"], -k * rec.time)
    with pytest.raises(
        StructureError,
        match=r"source 'leadr.ramp.y': names no component \(did you mean "
        r"'leader.ramp'\?\)",
    ):
        build_structure(
            [Component("leader.ramp", fmus["example_ramp"]), Component("g", fmus["example_gain"])],
            [Connection("leadr.ramp.y", "g.u")],
        )


def test_start_time_other_than_zero(fmus):
    structure = build_structure([Component("R", fmus["example_ramp"])])
    rec, result = run(structure, 0.25, 3.0, start=2.0)
    assert list(rec.time) == [2.0, 2.25, 2.5, 2.75, 3.0]
    np.testing.assert_array_equal(rec["R.y"], rec.time)
    assert result.profile.simulated == 1.0


def test_a_simulation_runs_twice_from_scratch(fmus):
    structure = oscillator(fmus)
    first, second = MemoryRecorder(), MemoryRecorder()
    with Simulation(structure, 0.1, observers=[first]) as sim:
        sim.run(1.0)
        sim.observers = (second,)
        sim.run(1.0)
    np.testing.assert_array_equal(first["I1.y"], second["I1.y"])


def test_algorithm_state_machine_is_enforced():
    alg = Jacobi()
    with pytest.raises(OrchestratorError, match="call setup first"):
        alg.initialize()
    with pytest.raises(OrchestratorError, match="expected step"):
        alg.do_step(0)
    with pytest.raises(OrchestratorError, match="not running"):
        GaussSeidel().terminate()


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.integers(min_value=1, max_value=6), min_size=1, max_size=5),
    st.lists(st.tuples(st.integers(0, 4), st.integers(0, 5)), max_size=40),
)
def test_a_recorders_reader_reads_what_a_subscript_per_value_reads(sizes, picks):
    """The recorders' reader takes runs of neighbours in one buffer as slices (plan._slices_reader): the
    same values, in the order asked, whatever the layout (repeats, jumps back, other buffers between)."""
    import ctypes

    from orchestrator.algorithms.plan import _slices_reader

    buffers = [(ctypes.c_double * n)(*(10.0 * b + j for j in range(n))) for b, n in enumerate(sizes)]
    refs = [(buffers[b % len(buffers)], j % sizes[b % len(buffers)], "Real") for b, j in picks]
    # and one layout that is all runs: every buffer whole, in order
    whole = [(buf, j, "Real") for buf in buffers for j in range(len(buf))]
    for layout in (refs, whole):
        assert _slices_reader(layout)() == [values[j] for values, j, _ in layout]
