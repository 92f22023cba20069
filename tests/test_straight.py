"""The fixed-step masters' generated step functions (orchestrator/algorithms/straight.py) against the loop
over compiled operations that ``do_step`` runs: the same FMI calls in the same order, the same values to
the bit, the same counters and the same errors, on in-memory slaves (tests/fakes.py)."""

from __future__ import annotations

import math
from dataclasses import replace
from types import MappingProxyType

import pytest
from fakes import FakeSlave, fake_info, fake_structure

from orchestrator.algorithms import ALGORITHMS
from orchestrator.errors import FmuCallError, NonFiniteValueError
from orchestrator.observers import MemoryRecorder

H_NS = 100_000_000
STEPS = 60  # past four profiled steps (one in 13), so that both kinds of step alternate
FIXED = ["jacobi", "gauss-seidel", "jacobi-extrapolated", "gauss-seidel-extrapolated"]
NAMES = ["A.y0", "B.y0", "C.y0"]


def chain(multiple_c: int = 1):
    """A (feedthrough) <-> B coupled both ways, B -> C, C stepping every ``multiple_c`` steps; the
    connection into C converts (gain 2, offset -0.5), so the generated conversion is exercised."""
    infos = {"A": fake_info("A", feedthrough=True), "B": fake_info("B"), "C": fake_info("C")}
    s = fake_structure(infos, [("A.y0", "B.u0"), ("B.y0", "A.u0"), ("B.y0", "C.u0")])
    components = tuple(replace(c, step_multiple=multiple_c) if c.name == "C" else c for c in s.components)
    conversions = MappingProxyType({**s.conversions, ("C", "u0"): (2.0, -0.5)})
    s = replace(s, components=components, conversions=conversions)
    slaves = {
        "A": FakeSlave(infos["A"], "A", [1.0]),
        "B": FakeSlave(infos["B"], "B", [-0.25]),
        "C": FakeSlave(infos["C"], "C", [0.0]),
    }
    return s, slaves


def _start(algorithm: str, multiple_c: int, started: list | None = None):
    """The algorithm set up and initialized on the chain (and appended to ``started``), its slaves."""
    structure, slaves = chain(multiple_c)
    alg = ALGORITHMS[algorithm]()
    if started is not None:
        started.append(alg)
    alg.setup(structure, slaves, H_NS, 0, STEPS * H_NS)
    alg.initialize()
    return alg, slaves


def by_do_step(algorithm: str, multiple_c: int = 1, fault=None, started=None):
    """Values at every point, each slave's calls and the counters, stepping with ``do_step`` (the loop)."""
    alg, slaves = _start(algorithm, multiple_c, started)
    read = alg.reader(NAMES)
    values = [read()]
    for n in range(STEPS):
        if fault is not None:
            fault(n, slaves)
        alg.do_step(n)
        values.append(read())
    return values, slaves, alg


def by_advance_to(algorithm: str, multiple_c: int = 1, fault=None, started=None):
    alg, slaves = _start(algorithm, multiple_c, started)
    read = alg.reader(NAMES)
    values = [read()]
    times = []

    def after_point(m: int, t: float) -> bool:
        values.append(read())
        times.append(t)
        if fault is not None and m < STEPS:
            fault(m, slaves)
        return False

    if fault is not None:
        fault(0, slaves)
    assert alg.advance_to(STEPS, after_point) == STEPS
    assert times == [alg.time_of(m) for m in range(1, STEPS + 1)]
    return values, slaves, alg


@pytest.mark.parametrize("multiple_c", [1, 3])
@pytest.mark.parametrize("algorithm", FIXED)
def test_generated_steps_make_the_loops_calls_with_the_same_values(algorithm, multiple_c):
    loop_values, loop_slaves, loop = by_do_step(algorithm, multiple_c)
    values, slaves, alg = by_advance_to(algorithm, multiple_c)
    assert alg._straight is not None and len(alg._straight) == (1 if multiple_c == 1 else 3)
    assert values == loop_values  # bit for bit (lists of floats compare exactly)
    for name in slaves:
        assert slaves[name].calls == loop_slaves[name].calls, name
    a, b = alg.counters, loop.counters
    assert (a.steps, a.timed_steps, a.step_calls, a.untimed_calls) == (
        b.steps,
        b.timed_steps,
        b.step_calls,
        b.untimed_calls,
    )
    # the untimed steps are the generated ones: every profiled step (one in 13) went through the loop
    timed = len(range(0, STEPS, 13))
    assert a.untimed_calls[0] == STEPS - timed and a.step_calls[0] == STEPS
    assert values[-1][2] != 0.0  # C integrated the converted input


def test_generated_steps_convert_as_the_loop_does():
    """C's input is 2 B.y0 - 0.5: at the first point C steps from u = 2 (-0.25) - 0.5 = -1."""
    values, slaves, _ = by_advance_to("jacobi")
    assert values[1][2] == 0.1 * (2.0 * -0.25 - 0.5)


def test_iterated_masters_keep_the_loop():
    alg, _ = _start("jacobi-iterative", 1)
    assert alg._straight is None
    values = []
    assert alg.advance_to(5, lambda m, t: values.append(m) or m == 3) == 3  # stops where told
    assert values == [1, 2, 3] and alg.n == 3 and alg.state == "stepping"


def test_after_point_runs_every_kth_point_and_where_attention_is_raised():
    alg, _ = _start("jacobi", 1)
    flag = [False]
    seen = []

    def after_point(m: int, t: float) -> bool:
        seen.append(m)
        flag[0] = m == 3  # as an instance would raise it in the step to point 4 (Simulation resets it)
        return False

    assert alg.advance_to(14, after_point, every=3, attention=flag) == 14
    assert seen == [3, 4, 6, 9, 12]  # point 4 for the flag; not 14, which is no multiple of 3
    assert alg.n == 14 and alg.counters.steps == 14


def _fail_step_of(name: str, at: int):
    def fault(n, slaves):
        if n == at:
            slaves[name].answer["fmi2DoStep"] = 3

    return fault


def _nan_at(name: str, at: int):
    def fault(n, slaves):
        if n == at:
            slaves[name].x = [math.nan]

    return fault


def _fail_get_of(name: str, at: int):
    def fault(n, slaves):
        if n == at:
            slaves[name].answer["fmi2GetReal"] = 3

    return fault


@pytest.mark.parametrize("algorithm", FIXED)
@pytest.mark.parametrize("at", [5, 13])  # an untimed step (generated) and a profiled one (the loop)
def test_generated_steps_fail_where_and_as_the_loop_does(algorithm, at):
    """A failed doStep, a NaN crossing a connection and a failed read of the point after the step: the
    same error, and the algorithm at the same step (where the run says it stopped)."""
    faults = ((_fail_step_of("B", at), FmuCallError), (_nan_at("B", at), NonFiniteValueError))
    for fault, error in (*faults, (_fail_get_of("C", at), FmuCallError)):
        loop, generated = [], []
        with pytest.raises(error) as loop_err:
            by_do_step(algorithm, 3, fault, loop)
        with pytest.raises(error) as err:
            by_advance_to(algorithm, 3, fault, generated)
        assert str(err.value) == str(loop_err.value)
        assert getattr(err.value, "step", None) == getattr(loop_err.value, "step", None)
        assert generated[0].n == loop[0].n
        # the counters: every step before the failing one; a generated step that failed is not counted (the
        # loop counts the step it fails in: its last)
        lost = 1 if (loop[0].counters.steps - 1) % 13 else 0
        assert generated[0].counters.steps == loop[0].counters.steps - lost


def test_a_recorder_is_called_at_its_interval_even_when_changed_after_construction():
    rec = MemoryRecorder(interval=4)
    rec.interval = 6
    assert rec.every == 6


def _loop_group_calls(alg) -> None:
    """An iterated master's groups back on the loops the generated functions write out."""

    def exchange(g):
        return lambda t1, m: alg._exchange(g.exchange, t1, m)

    def held(g):
        def set_held(hold, t):
            for inst, fn, comp, vrs, count, values, call, items in g.held:
                for j, p, gain, offset in items:
                    values[j] = hold[p] * gain + offset
                status = fn(comp, vrs, count, values)
                if status:
                    inst.check(call, status, t)

        return set_held

    for g in alg._groups:
        g.run_exchange, g.run_held = exchange(g), held(g)


@pytest.mark.parametrize("algorithm", ["jacobi-iterative", "gauss-seidel-iterative"])
@pytest.mark.parametrize("fault", [None, "nan", "get"])
def test_an_iterated_groups_generated_exchange_and_held_inputs_are_the_loops(algorithm, fault):
    """After every evaluation an iterated master runs its group's exchange, and before it sets the guess
    as the held inputs, each as one generated function (straight.compile_exchange, compile_held): the same
    calls with the same values to the bit as the loops over the compiled operations, and the same error
    where a NaN crosses a connection or a read fails."""
    faults = {None: None, "nan": _nan_at("B", 7), "get": _fail_get_of("A", 7)}
    outcomes = []
    for loop in (False, True):
        structure, slaves = chain()
        # a conversion inside the group too: the held inputs and the group's exchange convert as well
        conversions = MappingProxyType({**structure.conversions, ("A", "u0"): (1.5, 0.25)})
        alg = ALGORITHMS[algorithm]()
        alg.setup(replace(structure, conversions=conversions), slaves, H_NS, 0, STEPS * H_NS)
        alg.initialize()
        assert alg._groups and all(g.run_exchange.source and g.run_held.source for g in alg._groups)
        if loop:
            _loop_group_calls(alg)
        read = alg.reader(NAMES)
        values = [read()]
        error = None
        try:
            for n in range(STEPS):
                if faults[fault] is not None:
                    faults[fault](n, slaves)
                alg.do_step(n)
                values.append(read())
        except (FmuCallError, NonFiniteValueError) as exc:
            error = (type(exc), str(exc), getattr(exc, "step", None), alg.n)
        outcomes.append((values, {name: s.calls for name, s in slaves.items()}, error, alg.counters.iterations))
    assert outcomes[0] == outcomes[1]
    assert (outcomes[0][2] is None) == (fault is None)


@pytest.mark.parametrize("every", [4, 7])
@pytest.mark.parametrize("algorithm", ["jacobi", "gauss-seidel"])
def test_outputs_read_only_for_observers_are_those_of_the_point_observed(algorithm, every):
    """C's output feeds nothing, so the steps defer reading it to the first observer: at the points
    observed, and where advance_to stops between them, it is the loop's value of that point."""
    loop_values, _, _ = by_do_step(algorithm)
    alg, _ = _start(algorithm, 1)
    assert alg._defers
    read = alg.reader(NAMES)
    seen = {}

    def after_point(m: int, t: float) -> bool:
        seen[m] = read()
        return False

    assert alg.advance_to(45, after_point, every=every) == 45  # 45: no multiple of either
    assert read() == loop_values[45]
    assert alg.advance_to(STEPS, after_point, every=every) == STEPS
    assert seen == {m: loop_values[m] for m in range(every, STEPS + 1, every)}
    assert read() == loop_values[STEPS]
