"""The masters against exact discrete recursions, on in-memory slaves (tests/fakes.py): no FMU, no ctypes.

Two integrators coupled both ways, a' = b and b' = a (A.y0 -> B.u0, B.y0 -> A.u0), each stepped by explicit
Euler over its held input: Jacobi, Gauss-Seidel and the iterated master each give a recursion written
out here by hand, compared bit for bit (or, iterated, to the implicit Euler step it converges to).
"""

from __future__ import annotations

import logging

import pytest
from fakes import FakeSlave, fake_info, fake_structure

from orchestrator.algorithms import ALGORITHMS, GaussSeidel, Jacobi, JacobiIterative
from orchestrator.errors import FmuCallError

H = 0.1
H_NS = 100_000_000
STEPS = 10


def two_integrators(feedthrough: bool = False):
    infos = {"A": fake_info("A", feedthrough=feedthrough), "B": fake_info("B")}
    structure = fake_structure(infos, [("A.y0", "B.u0"), ("B.y0", "A.u0")])
    slaves = {"A": FakeSlave(infos["A"], "A", [1.0]), "B": FakeSlave(infos["B"], "B", [0.0])}
    return structure, slaves


def run(alg, steps=STEPS, feedthrough=False):
    structure, slaves = two_integrators(feedthrough)
    alg.setup(structure, slaves, H_NS, 0, steps * H_NS)
    alg.initialize()
    values = [tuple(alg.values(["A.y0", "B.y0"]).values())]
    for n in range(steps):
        alg.do_step(n)
        values.append(tuple(alg.values(["A.y0", "B.y0"]).values()))
    alg.terminate()
    return values, slaves


def test_jacobi_is_the_explicit_recursion_from_the_values_at_t_n():
    values, _ = run(Jacobi())
    a, b = 1.0, 0.0
    expected = [(a, b)]
    for _ in range(STEPS):
        a, b = a + H * b, b + H * a
        expected.append((a, b))
    assert values == expected


def test_gauss_seidel_steps_b_with_the_value_a_has_just_reached():
    alg = GaussSeidel()
    values, _ = run(alg)
    assert alg.order == ("A", "B")
    a, b = 1.0, 0.0
    expected = [(a, b)]
    for _ in range(STEPS):
        a = a + H * b
        b = b + H * a
        expected.append((a, b))
    assert values == expected


def test_iterated_coupling_converges_to_the_implicit_euler_step():
    alg = JacobiIterative(rtol=1e-13)
    values, slaves = run(alg)
    assert alg.groups == (("A", "B"),)
    a, b = 1.0, 0.0
    for k in range(STEPS):
        # a' = a + h b', b' = b + h a'  (theta = 1: the held inputs are the values at t_n+1)
        a, b = (a + H * b) / (1 - H * H), (b + H * a) / (1 - H * H)
        assert values[k + 1] == pytest.approx((a, b), rel=1e-12, abs=1e-12)
    p = alg.counters
    assert p.iterated_steps == STEPS and p.split_steps == 0
    # one saved state per member and step; a linear map needs at most a few evaluations per step
    assert slaves["A"].saves == slaves["B"].saves == STEPS
    assert STEPS < p.iterations <= 4 * STEPS


def test_every_master_reports_the_order_it_steps_in():
    for name, cls in ALGORITHMS.items():
        alg = cls()
        run(alg, steps=1)
        assert alg.order == ("A", "B"), name


def test_a_warning_is_logged_and_the_run_goes_on(caplog):
    structure, slaves = two_integrators()
    slaves["B"].answer["fmi2DoStep"] = 1
    alg = Jacobi()
    alg.setup(structure, slaves, H_NS, 0, 2 * H_NS)
    alg.initialize()
    with caplog.at_level(logging.WARNING, logger="traverse.instance.B"):
        alg.do_step(0)
    assert "fmi2DoStep returned warning" in caplog.text and "fake fmi2DoStep answers 1" in caplog.text
    alg.do_step(1)
    assert alg.state == "stepping"


@pytest.mark.parametrize("call", ["fmi2DoStep", "fmi2GetReal", "fmi2SetReal"])
def test_an_error_status_stops_the_master_with_the_slaves_message(call):
    structure, slaves = two_integrators()
    alg = Jacobi()
    alg.setup(structure, slaves, H_NS, 0, 3 * H_NS)
    alg.initialize()
    alg.do_step(0)
    slaves["A"].answer[call] = 3
    with pytest.raises(FmuCallError) as err:
        alg.do_step(1)
    assert err.value.instance == "A" and err.value.call == call and err.value.status_name == "error"
    assert err.value.message == f"fake {call} answers 3"
    assert alg.state == "failed"
