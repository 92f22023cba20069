"""Step plans and their compiled form: what a master asks for, and the FMI calls that do it.

A master describes one step with the plan vocabulary, :class:`Step` and :class:`Exchange`. :class:`Buffers`
owns the published outputs of every component (one preallocated array per FMU and type) and compiles an
exchange into operations: :class:`GetOp` (a batched read of outputs) and :class:`SetOp` (a batched write of
inputs from their sources, converted along each connection), in the order :func:`schedule` gives. A step
compiles to the slave's own precompiled doStep (``instance.step_call(h, index)``, a
:class:`~orchestrator.fmi.StepCall`). Each operation is a small slotted object with ``run``; the step loop only
calls them.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

from ..errors import NonFiniteValueError, OrchestratorError, StructureError
from ..fmi import ALL_CALL_TYPES, Instance, ValueBatch, decode_value
from ..structure import Connection, SystemStructure
from .graph import Node


@dataclass(frozen=True)
class Step:
    """doStep of one due component from t_n over its own step (k h, or shortened to end at the stop)."""

    component: str


@dataclass(frozen=True)
class Exchange:
    """Read ``outputs`` into the buffers and set ``inputs`` from the buffers along their connections.

    The calls are ordered by the feedthrough dependencies among these variables and batched per FMU and
    type; sources outside ``outputs`` are taken from the buffers as they are.
    """

    inputs: tuple[Node, ...] = ()
    outputs: tuple[Node, ...] = ()


class Call(NamedTuple):
    """One batched call of an exchange's schedule."""

    component: str
    direction: str  # "get" | "set"
    type: str  # FMI 2.0 call type: Real, Integer, Boolean, String
    variables: list[str]


class Copy(NamedTuple):
    """After a partial read: ``buffer[slot] = values[j]``."""

    buffer: Any
    slot: int
    j: int


class RealLink(NamedTuple):
    """Input ``j`` of a set takes ``source[slot] * gain + offset`` (checked finite first)."""

    j: int
    source: Any
    slot: int
    gain: float
    offset: float
    connection: Connection


class PlainLink(NamedTuple):
    """Input ``j`` of a set takes ``source[slot]`` as it is (Integer, Boolean, String)."""

    j: int
    source: Any
    slot: int


class SetCall(NamedTuple):
    """A preallocated set of some inputs of one instance and, per input, what it takes (``items``: the
    user's own tuples, e.g. the held coupling inputs of an iterated group or the mid-step held inputs)."""

    instance: Instance
    fn: Any
    component: Any
    vrs: Any
    n: int
    values: Any
    call: str
    items: tuple

    @classmethod
    def of(cls, batch: ValueBatch, items: tuple) -> SetCall:
        return cls(batch.instance, batch.fn, batch.component, batch.vrs, batch.n, batch.values, batch.call, items)


class GetOp:
    """A batched read of outputs into the component's buffer (directly, or through ``copies``)."""

    __slots__ = ("instance", "fn", "component", "vrs", "n", "values", "index", "call", "copies")

    def __init__(self, batch: ValueBatch, index: int, copies: tuple[Copy, ...] = ()):
        self.instance, self.fn, self.component = batch.instance, batch.fn, batch.component
        self.vrs, self.n, self.values, self.call = batch.vrs, batch.n, batch.values, batch.call
        self.index = index
        self.copies = copies

    def run(self, t: float, n: int) -> None:
        values = self.values
        status = self.fn(self.component, self.vrs, self.n, values)
        if status:
            self.instance.check(self.call, status, t)
        for dst, slot, j in self.copies:
            dst[slot] = values[j]


class SetOp:
    """A batched write of inputs from the buffers of their sources."""

    __slots__ = ("instance", "fn", "component", "vrs", "n", "values", "index", "call", "reals", "plains", "reads")

    def __init__(self, batch: ValueBatch, index: int, reals: tuple[RealLink, ...], plains: tuple[PlainLink, ...]):
        self.instance, self.fn, self.component = batch.instance, batch.fn, batch.component
        self.vrs, self.n, self.values, self.call = batch.vrs, batch.n, batch.values, batch.call
        self.index = index
        self.reals, self.plains = reals, plains
        # Equal sources send the same floats: x * gain + offset of two equal x is one float (0.0 and -0.0
        # too, since +0.0 + -0.0 is +0.0), unless the offset is -0.0 or the conversion is not finite (None).
        exact = all(
            math.isfinite(r.gain) and math.isfinite(r.offset) and math.copysign(1.0, r.offset) > 0 for r in reals
        )
        self.reads: tuple | None = (
            tuple((r.source, r.slot) for r in reals) + tuple((p.source, p.slot) for p in plains) if exact else None
        )

    def current(self) -> list:
        """What tells whether this set would send what it sent last (equal lists: the same floats): its
        sources' values before conversion; where a conversion does not allow that (above), a list equal to
        none, so that it is sent every time (== of converted values would not see a zero's sign)."""
        if self.reads is not None:
            return [src[k] for src, k in self.reads]
        return [float("nan")]  # a new NaN each time: a list's == takes one object as equal to itself

    def run(self, t: float, n: int) -> None:
        values = self.values
        for j, src, k, gain, offset, cn in self.reals:
            v = src[k]
            if v - v != 0.0:  # NaN or +-inf: x - x is NaN for both, 0.0 for every finite x
                raise NonFiniteValueError(".".join(cn.source), t, v, ".".join(cn.target), n)
            values[j] = v * gain + offset
        for j, src, k in self.plains:
            values[j] = src[k]
        status = self.fn(self.component, self.vrs, self.n, values)
        if status:
            self.instance.check(self.call, status, t)


class SweepExchange:
    """An exchange inside a step (Gauss-Seidel): values of components that have advanced, of t_n+1."""

    __slots__ = ("ops",)

    def __init__(self, ops: tuple):
        self.ops = ops


def schedule(
    structure: SystemStructure, names: Sequence[str], ex: Exchange, feedthrough: dict[Node, tuple[str, ...]]
) -> list[Call]:
    """Batch the exchange into calls (component, "get"|"set", call type, variables) in dependency order.

    Greedy: a call taking every remaining variable of its (component, direction, type) is made as soon
    as all of them are ready; only when none is complete (FMUs feeding each other without an algebraic
    loop) does a call take the ready part of one, a read before a write, since reading the outputs that
    are ready is what unblocks the others.

    Each variable counts its unmet needs, each key its blocked variables, and the keys completed by a call
    wait in a heap for their turn, so nothing is rescanned: convoy_8's largest exchange (557 variables) is
    ordered in 7 ms instead of 22, a 32-tractor convoy's (2261) in 34 ms instead of 360. The calls are those
    of the rescan that defined them, in its order (``tests/test_schedule.py``, hypothesis).
    """
    s = structure
    gets, sets = set(ex.outputs), set(ex.inputs)
    needs: dict[tuple[str, Node], list[tuple[str, Node]]] = {}
    for node in ex.inputs:
        src = s.connections[node].source
        needs[("set", node)] = [("get", src)] if src in gets else []
    for node in ex.outputs:
        needs[("get", node)] = [("set", (node[0], u)) for u in feedthrough[node] if (node[0], u) in sets]
    groups: dict[tuple[str, str, str], list[tuple[str, Node]]] = {}
    for direction, nodes in (("get", ex.outputs), ("set", ex.inputs)):
        for node in nodes:
            kind = s.variable(*node).call_type
            groups.setdefault((node[0], direction, kind), []).append((direction, node))
    pos = {n: i for i, n in enumerate(names)}
    keys = sorted(groups, key=lambda k: (pos[k[0]], k[1], ALL_CALL_TYPES.index(k[2])))
    reads_first = sorted(keys, key=lambda k: k[1] != "get")
    # what is left of each key, in its order (a dict: removal keeps the order)
    remaining = {key: dict.fromkeys(nodes) for key, nodes in groups.items()}
    key_of = {x: key for key, nodes in groups.items() for x in nodes}
    dependents: dict[tuple[str, Node], list[tuple[str, Node]]] = {x: [] for x in needs}
    waiting = dict.fromkeys(needs, 0)  # how many needs of variables not yet called name it
    for x, ps in needs.items():
        for p in ps:
            dependents[p].append(x)
            waiting[p] += 1
    unmet = {x: len(ps) for x, ps in needs.items()}
    blocked = {key: sum(1 for x in nodes if unmet[x]) for key, nodes in groups.items()}
    index = {key: i for i, key in enumerate(keys)}
    # The rescan's passes over the keys in order, each calling every key complete when its turn comes: a
    # key completed by a call goes to this pass if it comes after the key called, else to the next one.
    this_pass = [i for i, key in enumerate(keys) if not blocked[key]]
    next_pass: list[int] = []
    at = -1  # the key of the last call; -1 before a pass
    done: set = set()
    left = len(needs)
    calls: list[Call] = []

    def emit(key, nodes):
        nonlocal left
        calls.append(Call(key[0], key[1], key[2], [node[1][1] for node in nodes]))
        done.update(nodes)
        left -= len(nodes)
        for x in nodes:
            del remaining[key][x]
            for p in needs[x]:
                waiting[p] -= 1
            for d in dependents[x]:
                unmet[d] -= 1
                if not unmet[d]:
                    k = key_of[d]
                    blocked[k] -= 1
                    if not blocked[k]:
                        heapq.heappush(this_pass if index[k] > at else next_pass, index[k])

    def unblocks(part):
        """Whether calling ``part`` makes some variable not yet called ready that needs one of them."""
        after = set(part)
        return any(
            d not in done and all(p in done or p in after for p in needs[d]) for x in part for d in dependents[x]
        )

    while left:
        if this_pass:
            at = heapq.heappop(this_pass)
            emit(keys[at], list(remaining[keys[at]]))
            continue
        if next_pass:
            this_pass, next_pass = next_pass, []
            continue
        at = -1
        # Nothing complete: a partial call, a read before a write. Preferably one that completes what
        # a pending call waits for; else one of what is waited for; else any: a value not waited for
        # goes later, with the rest of its call (fewer calls).
        for rule in ("unblocks", "waited", "any"):
            for key in reads_first:
                if len(remaining[key]) == blocked[key]:
                    continue  # nothing of it is ready
                ready = [x for x in remaining[key] if not unmet[x] and (rule == "any" or waiting[x])]
                if ready and (rule != "unblocks" or unblocks(ready)):
                    emit(key, ready)
                    break
            else:
                continue
            break
        else:  # unreachable after check_algebraic_loops; kept so a bug cannot spin forever
            raise OrchestratorError("exchange cannot be ordered: cyclic dependencies")
    return calls


def _interval(var) -> str:
    return f"[{'-inf' if var.min is None else f'{var.min:g}'}, {'inf' if var.max is None else f'{var.max:g}'}]"


class Buffers:
    """The published outputs of every component and the compiler of exchanges over them.

    Per component and call type one preallocated array holds the outputs read at the last exchange
    (``out_batch[i][type].values``); ``out_pos[(component, output)]`` is (type, slot) in it.
    """

    def __init__(self, structure: SystemStructure, names: Sequence[str], instances: Sequence[Instance]):
        s = self.structure = structure
        self.names = tuple(names)
        self.index = {n: i for i, n in enumerate(self.names)}
        self.instances = tuple(instances)
        self.outputs: list[dict[str, list[str]]] = []  # per component: call type -> output names
        self.out_batch: list[dict[str, ValueBatch]] = []
        self.out_pos: dict[Node, tuple[str, int]] = {}
        for i, name in enumerate(self.names):
            info = s.fmus[name]
            by_type: dict[str, list[str]] = {}
            for v in info.outputs:
                by_type.setdefault(v.call_type, []).append(v.name)
            batches = {}
            for kind, outs in by_type.items():
                vrs = [info.variables[n].value_reference for n in outs]
                batches[kind] = self.instances[i].batch("get", kind, vrs, outs)
                for j, n in enumerate(outs):
                    self.out_pos[(name, n)] = (kind, j)
            self.outputs.append(by_type)
            self.out_batch.append(batches)
        # instance names may contain dots; build_structure has made sure no two outputs share a full name
        self.by_full_name = {f"{c}.{v}": (c, v) for c, v in self.out_pos}
        self.inputs_connected: list[list[str]] = [
            [v.name for v in s.fmus[name].inputs if (name, v.name) in s.connections] for name in self.names
        ]
        self.ft = {(c, o.name): s.fmus[c].feedthrough(o.name) for c in self.names for o in s.fmus[c].outputs}
        self.ft_init = {(c, o.name): s.fmus[c].feedthrough(o.name, True) for c in self.names for o in s.fmus[c].outputs}
        self._set_cache: dict[tuple, ValueBatch] = {}

    def range_checks(self) -> list[tuple[Any, int, float, float, float, float, str, str]]:
        """(buffer, slot, gain, offset, low, high, variable, bound) of every published output with a declared
        range, and of every connected input with one (its source's value converted along the connection)."""
        s, out = self.structure, []
        inf = float("inf")
        for (comp, name), (kind, j) in self.out_pos.items():
            var = s.fmus[comp].variables[name]
            if var.kind in ("Real", "Integer") and (var.min is not None or var.max is not None):
                lo, hi = (-inf if var.min is None else var.min), (inf if var.max is None else var.max)
                buf = self.out_batch[self.index[comp]][kind].values
                out.append((buf, j, 1.0, 0.0, lo, hi, f"{comp}.{name}", f"declared {_interval(var)}"))
        for cn in s.connections.values():
            tgt = s.variable(*cn.target)
            if tgt.kind not in ("Real", "Integer") or (tgt.min is None and tgt.max is None):
                continue
            buf, j = self.source(cn.source)
            gain, offset = s.conversions.get(cn.target, (1.0, 0.0))
            lo, hi = (-inf if tgt.min is None else tgt.min), (inf if tgt.max is None else tgt.max)
            bound = f"input {'.'.join(cn.target)} declares {_interval(tgt)}"
            out.append((buf, j, gain, offset, lo, hi, ".".join(cn.source), bound))
        return out

    def source(self, node: Node) -> tuple[Any, int]:
        """(buffer array, slot) holding an output's published value."""
        kind, j = self.out_pos[node]
        return self.out_batch[self.index[node[0]]][kind].values, j

    def all_outputs(self, name: str) -> tuple[Node, ...]:
        return tuple((name, o) for outs in self.outputs[self.index[name]].values() for o in outs)

    def exchange_plan(self, due: Sequence[bool], deferred: frozenset[Node] = frozenset()) -> Exchange:
        """Every connected input and every output of the components ``due`` (but the ``deferred`` ones)."""
        inputs = tuple((n, u) for i, n in enumerate(self.names) if due[i] for u in self.inputs_connected[i])
        outputs = tuple(
            node for i, n in enumerate(self.names) if due[i] for node in self.all_outputs(n) if node not in deferred
        )
        return Exchange(inputs, outputs)

    def deferrable(self, needed: set[Node], multiples: Sequence[int]) -> list[tuple[int, str]]:
        """The (component, call type) batches of outputs nobody needs at a communication point: none of their
        outputs is in ``needed`` (what feeds a connection, is range-checked, discrete or a switch indicator:
        what the master reads), and their component is due at every point (step multiple 1: a multi-rate
        component's outputs must be read when it is due, before it steps on). Read only when an observer
        reads them, at that point (``Algorithm.reader``): one call fewer per batch and point that nobody
        records."""
        out = []
        for i, name in enumerate(self.names):
            if multiples[i] != 1:
                continue
            for kind, outs in self.outputs[i].items():
                if not any((name, o) in needed for o in outs):
                    out.append((i, kind))
        return out

    def refresh(self, members: Sequence[str], advanced: set[str], reread: set[str]) -> Exchange | None:
        """What a Gauss-Seidel sweep exchanges before ``members`` step: their inputs whose sources have
        stepped in this sweep (``advanced``), after reading those sources' outputs again unless they were
        (``reread``, which this updates). None when no input of ``members`` comes from a source that stepped."""
        s = self.structure
        inputs = tuple(
            (n, u)
            for n in members
            for u in self.inputs_connected[self.index[n]]
            if s.connections[(n, u)].source[0] in advanced
        )
        sources: list[str] = []
        for node in inputs:
            source = s.connections[node].source[0]
            if source not in reread and source not in sources:
                sources.append(source)
        reread.update(sources)
        return Exchange(inputs, tuple(node for src in sources for node in self.all_outputs(src))) if inputs else None

    def schedule(self, ex: Exchange, initial: bool = False) -> list[Call]:
        return schedule(self.structure, self.names, ex, self.ft_init if initial else self.ft)

    def set_batch(self, comp: str, kind: str, variables: Sequence[str]) -> ValueBatch:
        key = (comp, kind, tuple(variables))
        if key not in self._set_cache:
            info = self.structure.fmus[comp]
            self._set_cache[key] = self.instances[self.index[comp]].batch(
                "set", kind, [info.variables[n].value_reference for n in variables], variables
            )
        return self._set_cache[key]

    def compile_exchange(self, ex: Exchange, initial: bool = False) -> list[GetOp | SetOp]:
        """The operations of an exchange, in :func:`schedule` order."""
        s = self.structure
        ops: list[GetOp | SetOp] = []
        for comp, direction, kind, names in self.schedule(ex, initial):
            i = self.index[comp]
            if direction == "get":
                full = self.out_batch[i][kind]
                if names == self.outputs[i][kind]:
                    ops.append(GetOp(full, i))
                else:  # a partial read lands in its own arrays, then in the component's buffer
                    info = s.fmus[comp]
                    b = self.instances[i].batch("get", kind, [info.variables[n].value_reference for n in names], names)
                    copies = tuple(Copy(full.values, self.out_pos[(comp, n)][1], j) for j, n in enumerate(names))
                    ops.append(GetOp(b, i, copies))
                continue
            b = self.set_batch(comp, kind, names)
            reals, plains = [], []
            for j, n in enumerate(names):
                cn = s.connections[(comp, n)]
                src_values, sj = self.source(cn.source)
                if s.variable(comp, n).kind == "Real":
                    gain, offset = s.conversions[(comp, n)]
                    reals.append(RealLink(j, src_values, sj, gain, offset, cn))
                else:
                    plains.append(PlainLink(j, src_values, sj))
            ops.append(SetOp(b, i, tuple(reals), tuple(plains)))
        return ops

    @property
    def output_names(self) -> tuple[str, ...]:
        """Every output of every component, "<instance>.<variable>", in structure then description order."""
        return tuple(f"{c}.{o.name}" for c in self.names for o in self.structure.fmus[c].outputs)

    def reader(self, names: Sequence[str]):
        """A function returning the published values of ``names`` (Python values) in that order."""
        from components.problems import close_match

        refs = []
        problems = []
        for name in names:
            if name not in self.by_full_name:
                problems.append(f"{name}: not an output of the system" + close_match(name, self.output_names))
                continue
            comp, var = self.by_full_name[name]
            kind, j = self.out_pos[(comp, var)]
            refs.append((self.out_batch[self.index[comp]][kind].values, j, kind))
        if problems:
            raise StructureError(problems, "list of recorded variables")
        raw = _slices_reader(refs)
        decoded = tuple((i, kind) for i, (_, _, kind) in enumerate(refs) if kind in ("Boolean", "String"))
        if not decoded:  # numbers (and Binary values): as they are
            return raw

        def read() -> list:
            values = raw()
            for i, kind in decoded:
                values[i] = decode_value(kind, values[i])
            return values

        return read


def _slices_reader(refs: list[tuple[Any, int, str]]):
    """``[values[j] for values, j, _ in refs]`` read as slices of the buffers, where consecutive names sit
    side by side in one (all of a component's outputs, as a recorder reads them: 315 a row on convoy_8,
    a slice a component instead of a subscript a value)."""
    runs: list[list] = []  # [buffer, start, stop]
    for values, j, _ in refs:
        if runs and runs[-1][0] is values and runs[-1][2] == j:
            runs[-1][2] = j + 1
        else:
            runs.append([values, j, j + 1])
    if len(runs) * 4 > len(refs):  # scattered: one subscript a value is as quick
        return lambda: [values[j] for values, j, _ in refs]
    slices = tuple((values, slice(a, b)) for values, a, b in runs)

    def read() -> list:
        out: list = []
        for values, part in slices:
            out += values[part]
        return out

    return read
