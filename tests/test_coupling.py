"""The coupling options (input extrapolation, iterated steps) on small example FMUs with known answers.

The example models (components/examples.py) integrate a held input exactly (Integrator: one Runge-Kutta 4
step of a constant) or by RK4 sub-steps, so what the master holds each input at determines the numbers:
the tests rebuild that recursion by hand (or take the closed form of the scheme it must equal) and compare
to round-off, then check the error against the continuous solution at the order the scheme promises.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm

from orchestrator.algorithms import (
    ALGORITHMS,
    IterationError,
    coupling_groups,
    extrapolated_connections,
    sampled_components,
)
from orchestrator.errors import OrchestratorError
from orchestrator.observers import MemoryRecorder
from orchestrator.simulation import Simulation
from orchestrator.structure import Component, Connection, build_structure


@pytest.fixture(scope="session")
def fmus(example_fmus):
    return example_fmus


def run(structure, h, stop, algorithm, **options):
    rec = MemoryRecorder()
    with Simulation(structure, h, algorithm, [rec], algorithm_options=options) as sim:
        result = sim.run(stop)
    return rec, result


# ------------------------------------------------------------------------------------------------------
# extrapolation: a ramp integrated, y' = t


def ramp_into_integrator(fmus):
    return build_structure(
        [Component("R", fmus["example_ramp"], parameters={"slope": 1.0}), Component("I", fmus["example_integrator"])],
        [Connection(("R", "y"), ("I", "u"))],
    )


def test_extrapolated_hold_is_the_mid_step_value_of_a_ramp(fmus):
    structure = ramp_into_integrator(fmus)
    h, n = 0.1, 20
    zoh, _ = run(structure, h, n * h, "jacobi")
    ext, _ = run(structure, h, n * h, "jacobi-extrapolated")
    gs, _ = run(structure, h, n * h, "gauss-seidel-extrapolated")
    k = np.arange(n + 1)
    # zero-order hold: sum of h t_j, j < k; extrapolated: the first step holds u(0) = 0, every later one
    # t_j + h/2 (the line through the ramp's last two values at mid-step), so y_k = h^2 (k^2 - 1) / 2
    np.testing.assert_allclose(zoh["I.y"], h * h * k * (k - 1) / 2, rtol=0, atol=1e-13)
    np.testing.assert_allclose(ext["I.y"][1:], h * h * (k[1:] ** 2 - 1) / 2, rtol=0, atol=1e-13)
    # Gauss-Seidel steps the ramp first: the integrator holds the mean of t_j and t_j+1, which integrates
    # the ramp exactly from the first step on
    np.testing.assert_allclose(gs["I.y"], (k * h) ** 2 / 2, rtol=0, atol=1e-13)


# ------------------------------------------------------------------------------------------------------
# the harmonic oscillator x1' = -x2, x2' = x1 as two integrators and a gain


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


A_OSC = np.array([[0.0, -1.0], [1.0, 0.0]])


def test_extrapolated_jacobi_matches_its_recursion_and_converges_second_order(fmus):
    structure = oscillator(fmus)
    errors = []
    for h in (0.04, 0.02, 0.01):
        n = round(1.0 / h)
        rec, _ = run(structure, h, 1.0, "jacobi-extrapolated")
        x1, x2 = [1.0], [0.0]
        for j in range(n):
            p1, p2 = (x1[j - 1], x2[j - 1]) if j else (x1[0], x2[0])  # the first step holds
            u1 = -(x2[j] + 0.5 * (x2[j] - p2))
            u2 = x1[j] + 0.5 * (x1[j] - p1)
            x1.append(x1[j] + h * u1)
            x2.append(x2[j] + h * u2)
        np.testing.assert_allclose(rec["I1.y"], x1, rtol=0, atol=1e-13)
        np.testing.assert_allclose(rec["I2.y"], x2, rtol=0, atol=1e-13)
        errors.append(math.hypot(x1[-1] - math.cos(1.0), x2[-1] - math.sin(1.0)))
    assert all(3.6 < errors[i] / errors[i + 1] < 4.4 for i in range(2)), errors


@pytest.mark.parametrize("theta, name", [(0.5, "trapezoidal"), (1.0, "implicit Euler")])
def test_iterated_step_is_the_implicit_scheme_of_theta(fmus, theta, name):
    structure = oscillator(fmus)
    h, n = 0.1, 30
    rec, result = run(structure, h, n * h, "jacobi-iterative", theta=theta, rtol=1e-13)
    step = np.linalg.solve(np.eye(2) - theta * h * A_OSC, np.eye(2) + (1 - theta) * h * A_OSC)
    x = np.array([1.0, 0.0])
    expected = [x]
    for _ in range(n):
        x = step @ x
        expected.append(x)
    expected = np.array(expected)
    np.testing.assert_allclose(rec["I1.y"], expected[:, 0], rtol=0, atol=1e-11)
    np.testing.assert_allclose(rec["I2.y"], expected[:, 1], rtol=0, atol=1e-11)
    radius = np.hypot(rec["I1.y"], rec["I2.y"])
    if theta == 0.5:  # the trapezoidal rule keeps the oscillator's energy; Jacobi would grow it by (1+h^2)^(n/2)
        np.testing.assert_allclose(radius, 1.0, rtol=0, atol=1e-11)
    else:  # implicit Euler shrinks it by 1/sqrt(1+h^2) per step
        assert radius[-1] == pytest.approx((1 + h * h) ** (-n / 2), rel=1e-10)
    assert result.profile.iterated_steps == n
    # a linear map: the secant model, reused from step to step, predicts the fixed point after the first steps
    assert result.profile.iterations <= 3 * n


def test_a_step_whose_iteration_fails_is_halved_and_iqn_ils_needs_no_halving(fmus):
    structure = oscillator(fmus)
    fixed_point = dict(theta=0.5, acceleration="none", relaxation=1.0, rtol=1e-10, max_iterations=200)
    # the trapezoidal fixed point x = x_n + h/2 A (x_n + x) contracts iff h |lambda| / 2 < 1, |lambda| = 1
    rec, result = run(structure, 1.5, 15.0, "jacobi-iterative", **fixed_point)
    np.testing.assert_allclose(np.hypot(rec["I1.y"], rec["I2.y"]), 1.0, atol=1e-8)
    assert result.profile.split_steps == 0
    # at h = 3 it does not: every step is taken as two halves of 1.5, each the trapezoidal rule
    rec, result = run(structure, 3.0, 30.0, "jacobi-iterative", **fixed_point)
    assert result.profile.split_steps == result.steps
    half = np.linalg.solve(np.eye(2) - 0.75 * A_OSC, np.eye(2) + 0.75 * A_OSC)
    np.testing.assert_allclose(
        [rec["I1.y"][-1], rec["I2.y"][-1]], np.linalg.matrix_power(half, 2 * result.steps) @ [1.0, 0.0], atol=1e-8
    )
    # at h = 64 not even a sixteenth (4 > 2) contracts
    with pytest.raises(IterationError) as info:
        run(structure, 64.0, 640.0, "jacobi-iterative", **{**fixed_point, "max_iterations": 30})
    assert info.value.group == ("I1", "G", "I2") and info.value.time == 0.0 and info.value.step == 0
    # a secant model of three unknowns solves a linear fixed point in at most four evaluations
    rec, result = run(structure, 3.0, 30.0, "jacobi-iterative", theta=0.5, rtol=1e-10)
    np.testing.assert_allclose(np.hypot(rec["I1.y"], rec["I2.y"]), 1.0, atol=1e-8)
    assert result.profile.split_steps == 0 and result.profile.iterations <= 5 * result.steps


# ------------------------------------------------------------------------------------------------------
# two masses coupled by a spring-damper: force/displacement coupling


M1, C1, M2, C2, DC = 1.0, 10.0, 2.0, 20.0, 0.5


def two_masses(fmus, cc):
    return build_structure(
        [
            Component("m1", fmus["example_mass"], parameters={"m": M1, "c": C1, "initial.x": 0.1}),
            Component("spring", fmus["example_coupling"], parameters={"c": cc, "d": DC}),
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


def system_matrix(cc):
    return np.array(
        [
            [0, 1, 0, 0],
            [-(C1 + cc) / M1, -DC / M1, cc / M1, DC / M1],
            [0, 0, 0, 1],
            [cc / M2, DC / M2, -(C2 + cc) / M2, -DC / M2],
        ]
    )


def final_state(rec):
    return np.array([rec["m1.x"][-1], rec["m1.v"][-1], rec["m2.x"][-1], rec["m2.v"][-1]])


@pytest.mark.parametrize(
    "algorithm, options", [("jacobi-extrapolated", {}), ("jacobi-iterative", {"theta": 0.5, "rtol": 1e-10})]
)
def test_coupled_masses_converge_second_order(fmus, algorithm, options):
    structure = two_masses(fmus, 50.0)
    exact = expm(system_matrix(50.0) * 0.5) @ np.array([0.1, 0.0, 0.0, 0.0])
    errors = [
        np.linalg.norm(final_state(run(structure, h, 0.5, algorithm, **options)[0]) - exact)
        for h in (0.004, 0.002, 0.001)
    ]
    assert all(3.5 < errors[i] / errors[i + 1] < 4.5 for i in range(2)), errors


def test_gauss_seidel_interpolation_stays_first_order_through_a_feedthrough_element(fmus):
    # m2 holds the mean of the spring force of t_n and the force the spring publishes after m1 has
    # stepped, which still uses m2's own position of t_n: the documented first-order case
    structure = two_masses(fmus, 50.0)
    exact = expm(system_matrix(50.0) * 0.5) @ np.array([0.1, 0.0, 0.0, 0.0])
    errors = [
        np.linalg.norm(final_state(run(structure, h, 0.5, "gauss-seidel-extrapolated")[0]) - exact)
        for h in (0.004, 0.002, 0.001)
    ]
    assert all(1.8 < errors[i] / errors[i + 1] < 2.2 for i in range(2)), errors


def energy(rec, cc):
    x1, v1, x2, v2 = (np.asarray(rec[n]) for n in ("m1.x", "m1.v", "m2.x", "m2.v"))
    return 0.5 * (M1 * v1**2 + M2 * v2**2 + C1 * x1**2 + C2 * x2**2 + cc * (x2 - x1) ** 2)


@pytest.mark.parametrize("theta", [0.5, 1.0])
def test_iterated_step_is_stable_where_zero_order_hold_diverges(fmus, theta):
    cc, h, stop = 1e4, 0.02, 1.0  # relative mode near 122 rad/s: h omega = 2.4
    structure = two_masses(fmus, cc)
    jac, _ = run(structure, h, stop, "jacobi")
    e_jac = energy(jac, cc)
    assert e_jac[-1] > 1e3 * e_jac[0]  # the damped, passive system gains energy under zero-order hold
    it, result = run(structure, h, stop, "jacobi-iterative", theta=theta)
    e_it = energy(it, cc)
    assert np.all(e_it <= e_it[0] * (1 + 1e-9))  # passive: it never gains energy
    if theta == 1.0:  # implicit Euler damps the unresolved relative mode
        assert e_it[-1] < 0.01 * e_it[0]
    # C1/M1 = C2/M2: the centre of mass swings on its own at sqrt(10) rad/s whatever the coupling force
    # (the two masses hold equal and opposite forces); the iterated coupling must leave that motion exact
    X = (M1 * np.asarray(it["m1.x"]) + M2 * np.asarray(it["m2.x"])) / (M1 + M2)
    np.testing.assert_allclose(X, 0.1 * M1 / (M1 + M2) * np.cos(math.sqrt(C1 / M1) * it.time), rtol=0, atol=1e-8)
    assert result.profile.iterated_steps == result.steps


# ------------------------------------------------------------------------------------------------------
# what the options act on, and their errors


def test_sampled_components_are_left_to_zero_order_hold():
    from orchestrator.api import prepare_system

    _, structure = prepare_system("scenarios/leader_follower.toml")
    assert sampled_components(structure) == {"leader.controller", "follower.controller"}
    assert coupling_groups(structure) == tuple(
        tuple(f"{v}.{slot}" for slot in ("engine", "clutch_transmission", "steering", "body"))
        for v in ("leader", "follower")
    )
    extrapolated = set(extrapolated_connections(structure))
    assert ("leader.controller", "x") not in extrapolated  # a controller samples its inputs at an instant
    assert ("leader.body", "sprocket_torque_left") in extrapolated
    assert ("leader.engine", "clutch_locked") not in extrapolated  # a Boolean keeps the hold


def test_options_are_checked_before_any_fmu_is_loaded(fmus):
    structure = oscillator(fmus)
    with pytest.raises(OrchestratorError, match="theta"):
        Simulation(structure, 0.1, "jacobi-iterative", algorithm_options={"theta": 0.2})
    with pytest.raises(OrchestratorError, match="does not take"):
        Simulation(structure, 0.1, "jacobi", algorithm_options={"rtol": 1e-6})
    assert {"jacobi-extrapolated", "gauss-seidel-extrapolated", "jacobi-iterative", "gauss-seidel-iterative"} <= set(
        ALGORITHMS
    )
