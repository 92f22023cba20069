"""Hold strategies: the value a connected input holds over a step (FMI 2.0 without input derivatives).

:class:`ZeroOrderHold` holds y_n, the source's value at the step's start. :class:`MidStepHold` holds the
inputs of :func:`.graph.extrapolated_connections` at the mid-step value of a line through the source's
last two values (see the extrapolating masters in :mod:`.fixed_step`).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, NamedTuple

from .graph import Node, extrapolated_connections
from .plan import Exchange, SetCall

if TYPE_CHECKING:
    from .base import Algorithm


class HoldStrategy:
    """What a master sets after an exchange so that the coming step holds the right input values.

    ``setup(algorithm)`` is called once the buffers exist; ``compile(exchange, where)`` returns an operation
    (with ``run(t, n)``) to append to the exchange's operations, or None. ``where`` is "point" (a
    communication point) or "sweep" (an exchange inside a Gauss-Seidel sweep). ``watched`` are the outputs
    it reads at every communication point besides the connected ones (set by ``setup``).
    """

    watched: frozenset[Node] = frozenset()
    # whether what it holds in one place depends on values elsewhere in the system (MidStepHold: a discrete
    # change anywhere holds every coupling's step), so that no subsystem runs as it would alone
    system_wide = False

    def setup(self, algorithm: Algorithm) -> None:
        pass

    def compile(self, exchange: Exchange, where: str) -> Any | None:
        return None


class ZeroOrderHold(HoldStrategy):
    """Every input holds the value the exchange set: nothing to add."""


class HeldItem(NamedTuple):
    j: int
    source: Any
    slot: int
    previous: int  # slot of the source's previous value in MidStepHold.prev
    gain: float
    offset: float


class HeldSetOp:
    """The extra set of held inputs after an exchange (see :meth:`MidStepHold.compile`)."""

    __slots__ = ("hold", "factor", "sets", "updates")

    def __init__(self, hold: MidStepHold, factor: float, sets: tuple[SetCall, ...], updates: tuple):
        self.hold, self.factor, self.sets, self.updates = hold, factor, sets, updates

    def run(self, t: float, n: int) -> None:
        self.hold.apply(self, t)


class MidStepHold(HoldStrategy):
    """Mid-step held values of the continuous couplings; every other input keeps the zero-order hold.

    A step after a discrete output anywhere in the system changed (a shift, the clutch sticking, a
    controller command) holds too: the continuous signals jump with it, and a line across a jump
    extrapolates nonsense.
    """

    system_wide = True

    def setup(self, algorithm: Algorithm) -> None:
        self.buffers = b = algorithm.buffers
        self.structure = s = algorithm.structure
        self.extrapolated: dict[Node, int] = {}  # target input -> slot of its source in self.prev
        slots: dict[Node, int] = {}
        for target in extrapolated_connections(s):
            src = s.connections[target].source
            self.extrapolated[target] = slots.setdefault(src, len(slots))
        self.prev: list[float] = [math.nan] * len(slots)  # NaN: no earlier value yet, the first step holds
        self.prev_sources = tuple((slot,) + b.source(src) for src, slot in slots.items())
        # Every output of discrete variability (gears, clutch states, controller commands): when one changes
        # the continuous signals jump with it (a shift makes the locked engine's speed jump), and a line
        # through a value before and one after the jump extrapolates nonsense, so that step holds.
        discrete = [(c, v.name) for c in b.names for v in s.fmus[c].outputs if v.variability == "discrete"]
        self.watched = frozenset(discrete)
        self.discrete_watch = tuple(b.source(x) for x in discrete)
        self.discrete_last: list | None = None
        self.hold_step = False

    def compile(self, exchange: Exchange, where: str) -> HeldSetOp | None:
        """Each extrapolated input gets the mid-step value of the line through its source's last two
        values, cur + s (cur - prev): s = +1/2 at a communication point (cur of t_n, prev of t_n-1:
        extrapolation), s = -1/2 inside a Gauss-Seidel sweep (cur of t_n+1 from a source that has stepped,
        prev of t_n: interpolation). At a communication point the sources' values then become ``prev``."""
        if not self.extrapolated:
            return None
        s, b = self.structure, self.buffers
        by_comp: dict[str, list[str]] = {}
        for node in exchange.inputs:
            if node in self.extrapolated:
                by_comp.setdefault(node[0], []).append(node[1])
        sets = []
        for comp, all_names in by_comp.items():
            i = b.index[comp]
            info = s.fmus[comp]
            by_call: dict[str, list[str]] = {}  # FMI 3.0: Float64 and Float32 inputs are set by calls of their own
            for v in all_names:
                by_call.setdefault(info.variables[v].call_type, []).append(v)
            for call_type, names in by_call.items():
                batch = b.instances[i].batch(
                    "set", call_type, [info.variables[v].value_reference for v in names], names
                )
                items = []
                for j, v in enumerate(names):
                    src_values, sj = b.source(s.connections[(comp, v)].source)
                    gain, offset = s.conversions[(comp, v)]
                    items.append(HeldItem(j, src_values, sj, self.extrapolated[(comp, v)], gain, offset))
                sets.append(SetCall.of(batch, tuple(items)))
        updates = self.prev_sources if where == "point" else ()
        if not sets and not updates:
            return None
        return HeldSetOp(self, 0.5 if where == "point" else -0.5, tuple(sets), updates)

    def apply(self, op: HeldSetOp, t: float) -> None:
        factor = op.factor
        if op.updates:  # a communication point: does the coming step hold?
            now = [src[j] for src, j in self.discrete_watch]
            self.hold_step = self.discrete_last is not None and now != self.discrete_last
            self.discrete_last = now
        elif not self.hold_step and [src[j] for src, j in self.discrete_watch] != self.discrete_last:
            # inside a Gauss-Seidel sweep a component that has stepped already published a new discrete
            # value (a controller's new command): the rest of the sweep holds, as at a point
            self.hold_step = True
        if self.hold_step:
            factor = 0.0
        prev = self.prev
        for inst, fn, comp, vrs, count, values, call, items in op.sets:
            for j, src, k, p, gain, offset in items:
                v = src[k]  # finite: the exchange before this op has checked it on the same connection
                pv = prev[p]
                if pv == pv:
                    v += factor * (v - pv)
                values[j] = v * gain + offset
            status = fn(comp, vrs, count, values)
            if status:
                inst.check(call, status, t)
        for p, src, k in op.updates:
            prev[p] = src[k]
