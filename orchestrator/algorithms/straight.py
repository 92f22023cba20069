"""A fixed-step master's step as one generated function: the straight line of its compiled operations.

The base class runs a step by looping over its compiled program (:class:`~orchestrator.fmi.StepCall` and
:class:`~.plan.SweepExchange`) and the point's exchange (:class:`~.plan.GetOp`, :class:`~.plan.SetOp`, a
hold strategy's op), one method call per operation. At Python's speed that dispatch is a third of a master's
own cost on C FMUs (``benchmarks/bench_master.py``). :func:`compile_step` writes the same operations out as
the source of one function, with every call, buffer, value reference array, gain and offset bound as a
closure variable, and compiles it once per due pattern at setup. An iterated master, whose steps keep the
loop, has the two things it does at every evaluation of a group written out the same way: the group's
exchange (:func:`compile_exchange`) and the guess set as its held inputs (:func:`compile_held`).

The generated step does exactly what the loop does for a step the sampled profile does not time, in the
same order, with the same values and errors: each status checked through its instance when it is not OK,
each value crossing a connection checked finite before it is converted (target = source * gain + offset,
the same two roundings), each partial read copied into its buffer. An operation it does not know is
called through its own ``run``. Timed steps, shortened last steps, steps whose point applies events and
the final point keep the loop (``Algorithm.advance_to``). The doSteps are counted once a run of steps
ends, per phase, from the steps it completed (:func:`count_generated`): after a failure the counters lack
the calls of the step that failed.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from types import CodeType
from typing import Any

from ..errors import NonFiniteValueError
from .plan import GetOp, SetOp, SweepExchange


def _non_finite(connection: Any, t: float, value: float, n: int) -> None:
    raise NonFiniteValueError(".".join(connection.source), t, value, ".".join(connection.target), n)


class _Source:
    """The generated function's text and the objects its names stand for."""

    def __init__(self) -> None:
        self.lines: list[str] = []
        self.bound: dict[str, Any] = {"non_finite": _non_finite}
        self._names: dict[int, str] = {}  # id of a bound object -> its name (each object bound once)

    def bind(self, prefix: str, value: Any) -> str:
        name = self._names.get(id(value))
        if name is None:
            name = self._names[id(value)] = f"{prefix}{len(self.bound)}"
            self.bound[name] = value
        return name

    def emit(self, line: str) -> None:
        self.lines.append("        " + line)

    def exchange(self, ops: Sequence[Any], t: str) -> None:
        """The operations of an exchange at time ``t`` (a variable of the step), point n + 1."""
        for op in ops:
            if type(op) is GetOp:
                self._get(op, t)
            elif type(op) is SetOp:
                self._set(op, t)
            else:  # a hold strategy's op, or anything else: its own run
                self.emit(f"{self.bind('op', op)}.run({t}, m)")

    def _get(self, op: GetOp, t: str) -> None:
        fn, c, vrs, values = (
            self.bind(p, v) for p, v in (("f", op.fn), ("c", op.component), ("r", op.vrs), ("v", op.values))
        )
        self.emit(f"s = {fn}({c}, {vrs}, {op.n}, {values})")
        self.emit(f"if s: {self.bind('i', op.instance)}.check({op.call!r}, s, {t})")
        for dst, slot, j in op.copies:
            self.emit(f"{self.bind('b', dst)}[{slot}] = {values}[{j}]")

    def _set(self, op: SetOp, t: str) -> None:
        values = self.bind("v", op.values)
        for j, src, k, gain, offset, cn in op.reals:
            s, g, o = self.bind("b", src), self.bind("g", gain), self.bind("o", offset)
            self.emit(f"x = {s}[{k}]")
            self.emit(f"if x - x != 0.0: non_finite({self.bind('cn', cn)}, {t}, x, m)")
            self.emit(f"{values}[{j}] = x * {g} + {o}")
        for j, src, k in op.plains:
            self.emit(f"{values}[{j}] = {self.bind('b', src)}[{k}]")
        fn, c, vrs = (self.bind(p, v) for p, v in (("f", op.fn), ("c", op.component), ("r", op.vrs)))
        self.emit(f"s = {fn}({c}, {vrs}, {op.n}, {values})")
        self.emit(f"if s: {self.bind('i', op.instance)}.check({op.call!r}, s, {t})")

    def step_call(self, item: Any) -> None:
        fn, c, h = self.bind("f", item.fn), self.bind("c", item.component), self.bind("h", item.h)
        self.emit(f"s = {fn}({c}, t, {h}, 1)")
        self.emit(f"if s: {self.bind('i', item.instance)}.check_step(s, t)")


@functools.lru_cache(maxsize=256)
def _compiled(text: str, filename: str) -> CodeType:
    """Compiled once per text: a convoy's tractors give their groups the same one, only what it binds differs."""
    return compile(text, filename, "exec")


def _function(src: _Source, signature: str, filename: str) -> Any:
    """``def <signature>:`` with ``src``'s lines as its body, every bound object a closure variable; its
    text as ``.source``, for reading and for the tests."""
    name = signature.split("(")[0]
    head = [f"def make({', '.join(src.bound)}):", f"    def {signature}:"]
    text = "\n".join([*head, *(src.lines or ["        pass"]), f"    return {name}"])
    namespace: dict[str, Any] = {}
    exec(_compiled(text, filename), namespace)  # noqa: S102 - our own text, names bound
    function = namespace["make"](**src.bound)
    function.source = text
    return function


def compile_exchange(ops: Sequence[Any]) -> Callable[[float, int], None]:
    """``exchange(t1, m)``: the exchange ``ops`` at time t1 of point m, as ``Algorithm._exchange`` runs them
    (the same calls, values, checks and errors in the same order), written out as one function: what an
    iterated master runs after every evaluation of a group."""
    src = _Source()
    src.exchange(ops, "t1")
    return _function(src, "exchange(t1, m)", "<traverse generated exchange>")


def compile_reader(pairs: Sequence[tuple[Any, int]], convert: str = "") -> Callable[[], list]:
    """``read()``: ``[buffer[slot] for buffer, slot in pairs]`` (each through the builtin ``convert``, if
    named), as one list display: what an iterated master reads of a group several times a step."""
    src = _Source()
    items = (f"{src.bind('b', buffer)}[{slot}]" for buffer, slot in pairs)
    src.emit(f"return [{', '.join(f'{convert}({i})' if convert else i for i in items)}]")
    return _function(src, "read()", "<traverse generated reader>")


def compile_residual(pairs: Sequence[tuple[Any, int]]) -> Callable[[Sequence[float], Sequence[float]], tuple]:
    """``residual(u, scale)``: ``(f, us, r)`` of an iterated group's evaluation from its guess ``u``, each
    a list in slot order: the sources' answer ``f = buffer[slot] / scale``, the guess ``us = u / scale``
    and ``r = f - us``, the same expressions as the comprehensions they replace, in one function."""
    src = _Source()
    n = len(pairs)
    if n:
        src.emit(f"({', '.join(f'u{i}' for i in range(n))},) = u")
        src.emit(f"({', '.join(f's{i}' for i in range(n))},) = scale")
    for i, (buffer, slot) in enumerate(pairs):
        src.emit(f"f{i} = {src.bind('b', buffer)}[{slot}] / s{i}")
        src.emit(f"g{i} = u{i} / s{i}")
    f, us = (", ".join(f"{p}{i}" for i in range(n)) for p in ("f", "g"))
    r = ", ".join(f"f{i} - g{i}" for i in range(n))
    src.emit(f"return [{f}], [{us}], [{r}]")
    return _function(src, "residual(u, scale)", "<traverse generated residual>")


def compile_held(held: Sequence[Any]) -> Callable[[Sequence[float], float], None]:
    """``set_held(hold, t)``: an iterated group's coupling inputs set from the guess ``hold`` at ``t``, per
    :class:`~.plan.SetCall` (input j = hold[p] * gain + offset for each item, then the call, its status
    checked through its instance when it is not OK), as one generated function."""
    src = _Source()
    for call in held:
        values = src.bind("v", call.values)
        for j, p, gain, offset in call.items:
            src.emit(f"{values}[{j}] = hold[{p}] * {src.bind('g', gain)} + {src.bind('o', offset)}")
        fn, c, vrs = (src.bind(p, v) for p, v in (("f", call.fn), ("c", call.component), ("r", call.vrs)))
        src.emit(f"s = {fn}({c}, {vrs}, {call.n}, {values})")
        src.emit(f"if s: {src.bind('i', call.instance)}.check({call.call!r}, s, t)")
    return _function(src, "set_held(hold, t)", "<traverse generated held inputs>")


def count_generated(counters: Any, calls: Sequence[Sequence[int]], first: int, end: int, looped: list[int]) -> None:
    """Count the generated steps of steps ``first`` .. ``end`` - 1 (all but those ``looped``, which counted
    themselves) in ``counters``: each phase r = n % len(calls) with its doSteps ``calls[r]``. Counted at the
    end of a run of steps: eight list increments a step were a third of what traverse adds to the calls."""
    period = len(calls)
    completed = [0] * period
    for r in range(period):  # how many of the steps are of phase r
        k0 = first + (r - first) % period
        if k0 < end:
            completed[r] = (end - 1 - k0) // period + 1
    for k in looped:
        if k < end:
            completed[k % period] -= 1
    for r, k in enumerate(completed):
        if k:
            counters.steps += k
            for i in calls[r]:
                counters.step_calls[i] += k
                counters.untimed_calls[i] += k


def compile_step(program: Sequence[Any], exchange: Sequence[Any], owner: Any) -> Callable:
    """``step(n, t, t1)``: the step ``program`` from t = t_n, then ``owner.n = n + 1`` (the algorithm is at
    point n + 1 from there on, as in its loop: an error of the point's exchange belongs to it), then the
    point-(n + 1) ``exchange`` at t1 = t_n+1, as the base class's loop runs them for a step it does not
    time. It counts nothing: its caller counts the steps it completed (``Algorithm.advance_to``)."""
    src = _Source()
    src.bound.update(owner=owner)
    src.emit("m = n + 1")
    for item in program:
        if type(item) is SweepExchange:
            src.exchange(item.ops, "t1")
        else:
            src.step_call(item)
    src.emit("owner.n = m")
    src.exchange(exchange, "t1")
    return _function(src, "step(n, t, t1)", "<traverse generated step>")
