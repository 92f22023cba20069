"""The masters against exact discrete recursions, on in-memory slaves (tests/fakes.py): no FMU, no ctypes.

Two integrators coupled both ways, a' = b and b' = a (A.y0 -> B.u0, B.y0 -> A.u0), each stepped by explicit
Euler over its held input: Jacobi, Gauss-Seidel and the iterated master each give a recursion written
out here by hand, compared bit for bit (or, iterated, to the implicit Euler step it converges to).
"""

from __future__ import annotations

import logging

import pytest
from fakes import FakeSlave, fake_info, fake_structure, stepped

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
    values = stepped(alg, structure, slaves, H_NS, steps)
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


def unrecorded_output_system(multiple: int = 1):
    """A -> B coupled one way, and C on its own (C.y0 = 1 + 2 t: its input held at 2 from its start value)."""
    import dataclasses

    infos = {"A": fake_info("A"), "B": fake_info("B"), "C": fake_info("C")}
    structure = fake_structure(infos, [("A.y0", "B.u0")])
    comps = tuple(
        dataclasses.replace(c, start_values={"u0": 2.0}, step_multiple=multiple) if c.name == "C" else c
        for c in structure.components
    )
    structure = dataclasses.replace(structure, components=comps)
    slaves = {
        "A": FakeSlave(infos["A"], "A", [1.0]),
        "B": FakeSlave(infos["B"], "B", [0.0]),
        "C": FakeSlave(infos["C"], "C", [1.0]),
    }
    return structure, slaves


@pytest.mark.parametrize("master", [Jacobi, GaussSeidel])
def test_an_output_nobody_needs_is_read_only_at_the_points_it_is_recorded(master):
    """C feeds no connection and declares no range: a communication point leaves it unread, and a reader
    reads it then, at the point it asks for (the FMU has not stepped since): the values are those of an
    eager read (1 + 2 t exactly), the calls one per point recorded."""
    structure, slaves = unrecorded_output_system()
    alg = master()
    alg.setup(structure, slaves, H_NS, 0, STEPS * H_NS)
    alg.initialize()
    read = alg.reader(["C.y0"])
    before = slaves["C"].calls.count("fmi2GetReal")
    seen = {}
    for n in range(STEPS):
        alg.do_step(n)
        if (n + 1) % 3 == 0:
            seen[n + 1] = read()[0]
            assert read()[0] == seen[n + 1]  # a second read at the same point makes no call
    # points 3, 6, 9 read on demand, point 10 (the stop) by the final exchange, which reads everything
    assert slaves["C"].calls.count("fmi2GetReal") - before == 4
    x = [1.0]  # C's explicit Euler recursion
    for _ in range(STEPS):
        x.append(x[-1] + H * 2.0)
    assert seen == {n: x[n] for n in (3, 6, 9)} and read()[0] == x[STEPS]
    # A feeds B: read at every point
    assert slaves["A"].calls.count("fmi2GetReal") >= STEPS


def test_a_multi_rate_component_is_read_when_it_is_due_whoever_records_it():
    """C steps every 2 base steps: its outputs must be those of the point it was due at (a staircase),
    never a value from the end of the step it is taking, so they are read at every due point."""
    structure, slaves = unrecorded_output_system(multiple=2)
    alg = Jacobi()
    alg.setup(structure, slaves, H_NS, 0, STEPS * H_NS)
    alg.initialize()
    read = alg.reader(["C.y0"])
    values = []
    for n in range(STEPS):
        alg.do_step(n)
        values.append(read()[0])
    # C is due at even points: at odd points it publishes the value of the point before
    expected = [1.0 + 2.0 * (2 * ((n + 1) // 2)) * H for n in range(STEPS)]
    assert values == pytest.approx(expected, rel=0, abs=1e-12)


def test_the_sampled_profile_scales_to_every_call_and_sees_a_sample_every_fifth_step_as_often_as_it_happens():
    """The step loop times one step in PROFILE_EVERY (a clock reading costs what a C FMU's call does): the
    profile scales the timed calls to all of them. A slave that works 1 ms on every fifth step (like a
    controller sampling) must come out at its true total, which a period sharing a factor with 5 would
    miss by up to five times. (1 ms of work, so that the fakes' own microseconds, slower under load, stay
    small beside it.) The band is that of the fault, not of a quiet machine: a period sharing a factor
    with 5 times every busy step or none (5 or 0 times the truth), while on a loaded machine a preemption
    lands inside the timed busy steps more or less often than inside the untimed ones (0.59 of the truth was
    seen with 10 timed busy steps in a CI rehearsal run beside other work, and a failure beside callgrind)."""
    import time as _time

    from orchestrator.algorithms.base import PROFILE_EVERY, Counters

    c = Counters(step_ns=[1000], step_calls=[26], untimed_calls=[24], sampled_exchange_ns=500, steps=26, timed_steps=2)
    assert c.do_step_seconds(0) == pytest.approx(1000 * 26 / 2 / 1e9)
    assert c.exchange_seconds == pytest.approx(500 * 13 / 1e9)

    structure, slaves = two_integrators()
    busy = slaves["B"]
    plain = busy._do_step
    count = [0]
    spent = [0.0]  # the slave's own measure of its calls: the truth the sampled profile estimates

    def sampling_step(component, t, h, no_set_prior):
        start = _time.perf_counter()
        count[0] += 1
        if (count[0] - 1) % 5 == 0:
            end = start + 1e-3
            while _time.perf_counter() < end:
                pass
        status = plain(component, t, h, no_set_prior)
        spent[0] += _time.perf_counter() - start
        return status

    busy._do_step = sampling_step
    steps = 40 * 5 * PROFILE_EVERY  # 40 timed busy steps: a preemption or two moves the estimate less
    alg = Jacobi()
    alg.setup(structure, slaves, H_NS, 0, steps * H_NS)
    alg.initialize()
    for n in range(steps):
        alg.do_step(n)
    profile = alg.profile(1.0)
    assert profile.do_step_calls == {"A": steps, "B": steps}
    assert spent[0] >= (steps // 5) * 1e-3
    assert 0.4 * spent[0] < profile.do_step["B"] < 2.5 * spent[0]
    assert profile.do_step["A"] < 0.25 * spent[0]
