"""Master algorithms: how a validated system structure is stepped, behind one interface.

The contract is :class:`Algorithm`'s docstring; :class:`Jacobi` and :class:`GaussSeidel` implement it. The
graph functions (:func:`feedthrough_graph`, :func:`algebraic_loops`, :func:`gauss_seidel_order`) depend
on the structure only, so a tool can show them without instantiating anything.
"""
from __future__ import annotations

import heapq
import logging
import math
from dataclasses import dataclass
from time import perf_counter_ns
from typing import Any, Mapping, Sequence

from .errors import AlgebraicLoopError, NonFiniteValueError, OrchestratorError, StructureError
from .fmi import CALL_TYPES, Instance, ValueBatch, decode_value
from .structure import SystemStructure

Node = tuple[str, str]  # (component, variable)
NS_PER_S = 1_000_000_000
_LOG = logging.getLogger("traverse.orchestrator")
_PHASE_TABLE_LIMIT = 4096  # step-multiple patterns repeating within this many steps get a table lookup


def to_ns(seconds: float, what: str) -> int:
    """Seconds as integer nanoseconds; a value that is not a whole number of nanoseconds is an error."""
    if isinstance(seconds, bool) or not isinstance(seconds, (int, float)) or not math.isfinite(seconds):
        raise OrchestratorError(f"{what} {seconds!r}: expected a finite number of seconds")
    exact = seconds * NS_PER_S
    ns = round(exact)
    if abs(ns - exact) > 1e-3 + 1e-12 * abs(exact):
        raise OrchestratorError(f"{what} {seconds!r} s is not a whole number of nanoseconds (time is counted in ns)")
    return ns


# ------------------------------------------------------------------------------------------------------
# graphs


def feedthrough_graph(structure: SystemStructure, *, initial: bool = False) -> dict[Node, list[Node]]:
    """Variable-level direct-feedthrough graph: connection source -> target, and, inside an FMU, input ->
    each output that depends on it directly (ModelStructure; ``initial``: InitialUnknowns). Every input
    and output of every component is a node."""
    succ: dict[Node, list[Node]] = {}
    for c in structure.components:
        info = structure.fmus[c.name]
        for v in info.inputs:
            succ.setdefault((c.name, v.name), [])
        for o in info.outputs:
            succ.setdefault((c.name, o.name), [])
            for u in info.feedthrough(o.name, initial):
                succ[(c.name, u)].append((c.name, o.name))
    for target, cn in structure.connections.items():
        succ[cn.source].append(target)
    return succ


def _sccs(succ: Mapping[Any, Sequence[Any]]) -> list[list[Any]]:
    """Strongly connected components (Tarjan, iterative), in reverse topological order."""
    index: dict[Any, int] = {}
    low: dict[Any, int] = {}
    on_stack: set = set()
    stack: list = []
    out: list[list[Any]] = []
    counter = 0
    for root in succ:
        if root in index:
            continue
        work = [(root, iter(succ[root]))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, it = work[-1]
            advanced = False
            for nxt in it:
                if nxt not in index:
                    index[nxt] = low[nxt] = counter
                    counter += 1
                    stack.append(nxt)
                    on_stack.add(nxt)
                    work.append((nxt, iter(succ[nxt])))
                    advanced = True
                    break
                if nxt in on_stack:
                    low[node] = min(low[node], index[nxt])
            if advanced:
                continue
            work.pop()
            if work:
                parent = work[-1][0]
                low[parent] = min(low[parent], low[node])
            if low[node] == index[node]:
                group = []
                while True:
                    x = stack.pop()
                    on_stack.discard(x)
                    group.append(x)
                    if x == node:
                        break
                out.append(group)
    return out


def _cycle(group: list[Node], succ: Mapping[Node, Sequence[Node]], rank: Mapping[Node, int]) -> list[Node]:
    """A shortest cycle through the group's first node (in declaration order), ending where it starts."""
    members = set(group)
    start = min(group, key=rank.__getitem__)
    parent: dict[Node, Node] = {}
    frontier = [start]
    while frontier:
        nxt_frontier = []
        for node in frontier:
            for nxt in succ[node]:
                if nxt not in members:
                    continue
                if nxt == start:
                    path = [node]
                    while path[-1] != start:
                        path.append(parent[path[-1]])
                    return list(reversed(path)) + [start]
                if nxt not in parent:
                    parent[nxt] = node
                    nxt_frontier.append(nxt)
        frontier = nxt_frontier
    return group + [group[0]]


def _loops(structure: SystemStructure, initial: bool) -> list[list[Node]]:
    succ = feedthrough_graph(structure, initial=initial)
    rank = {node: i for i, node in enumerate(succ)}
    loops = [_cycle(group, succ, rank) for group in _sccs(succ) if len(group) > 1]
    return sorted(loops, key=lambda loop: rank[loop[0]])


def algebraic_loops(structure: SystemStructure, *, initial: bool = False) -> list[list[str]]:
    """Every cycle group of the feedthrough graph, each as one loop "<instance>.<variable>" -> ... -> start."""
    return [[f"{c}.{v}" for c, v in loop] for loop in _loops(structure, initial)]


def _undeclared_note(structure: SystemStructure, loops: list[list[Node]], initial: bool) -> str:
    """Which outputs in the loops are assumed to depend on every input because their FMU does not say."""
    assumed: list[str] = []
    for loop in loops:
        for comp, var in loop:
            v = structure.variable(comp, var)
            deps = v.initial_dependencies if initial else v.dependencies
            if v.causality == "output" and deps is None and f"{comp}.{var}" not in assumed:
                assumed.append(f"{comp}.{var}")
    if not assumed:
        return ""
    return (f" ({', '.join(assumed)}: the FMU declares no dependencies, which FMI reads as depending on every "
            f"input)")


def check_algebraic_loops(structure: SystemStructure) -> None:
    """Raise AlgebraicLoopError if the feedthrough graph (of stepping, then of initialization) has a cycle."""
    for initial in (False, True):
        loops = _loops(structure, initial)
        if loops:
            note = _undeclared_note(structure, loops, initial)
            raise AlgebraicLoopError([[f"{c}.{v}" for c, v in loop] for loop in loops],
                                     (" during initialization" if initial else "") + note)


def component_graph(structure: SystemStructure) -> dict[str, list[str]]:
    """FMU-level graph: A -> B when an output of A feeds an input of B on which an output of B depends."""
    names = structure.names
    succ: dict[str, list[str]] = {n: [] for n in names}
    feeding: dict[str, set[str]] = {}
    for c in structure.components:
        info = structure.fmus[c.name]
        feeding[c.name] = {u for o in info.outputs for u in info.feedthrough(o.name)}
    for (tc, tv), cn in structure.connections.items():
        sc = cn.source[0]
        if sc != tc and tv in feeding[tc] and tc not in succ[sc]:
            succ[sc].append(tc)
    return succ


def gauss_seidel_order(structure: SystemStructure) -> tuple[str, ...]:
    """The order in which Gauss-Seidel steps the components.

    Topological order of :func:`component_graph`; a strongly connected group of FMUs (possible without a
    variable-level loop) keeps the structure's order inside the group; ties keep the structure's order.
    """
    names = structure.names
    pos = {n: i for i, n in enumerate(names)}
    succ = component_graph(structure)
    groups = _sccs(succ)
    group_of = {n: gi for gi, g in enumerate(groups) for n in g}
    first = [min(pos[n] for n in g) for g in groups]
    indeg = [0] * len(groups)
    gsucc: list[set[int]] = [set() for _ in groups]
    for a, targets in succ.items():
        for b in targets:
            ga, gb = group_of[a], group_of[b]
            if ga != gb and gb not in gsucc[ga]:
                gsucc[ga].add(gb)
                indeg[gb] += 1
    heap = [(first[g], g) for g in range(len(groups)) if indeg[g] == 0]
    heapq.heapify(heap)
    order: list[str] = []
    while heap:
        _, g = heapq.heappop(heap)
        order.extend(sorted(groups[g], key=pos.__getitem__))
        for h in gsucc[g]:
            indeg[h] -= 1
            if indeg[h] == 0:
                heapq.heappush(heap, (first[h], h))
    return tuple(order)


# ------------------------------------------------------------------------------------------------------
# plan vocabulary


@dataclass(frozen=True)
class Step:
    """doStep of one due component from t_n over its own step (k h, or shortened to end at the stop)."""

    component: str


@dataclass(frozen=True)
class Exchange:
    """Read ``outputs`` into the buffers and set ``inputs`` from the buffers along their connections.

    The base class orders the calls by the feedthrough dependencies among these variables and batches
    them per FMU and type; sources outside ``outputs`` are taken from the buffers as they are.
    """

    inputs: tuple[Node, ...] = ()
    outputs: tuple[Node, ...] = ()


@dataclass
class Profile:
    """Where the wall time of a run went (seconds)."""

    do_step: dict[str, float]
    do_step_calls: dict[str, int]
    exchange: float
    master: float
    total: float
    simulated: float

    @property
    def real_time_factor(self) -> float:
        return self.simulated / self.total if self.total > 0 else math.inf


_GET, _SET, _STEP, _EXCH = 0, 1, 2, 3


class Algorithm:
    """A fixed-step co-simulation master algorithm over a :class:`SystemStructure`.

    Life cycle (the base class enforces it): ``setup`` -> ``initialize`` -> ``do_step(0)``, ``do_step(1)``,
    ... -> ``terminate``. Time is integer: base step h_ns nanoseconds, step counter n, t_n = (start_ns + n
    h_ns) / 1e9 computed by multiplication (never accumulated), and the stop time is t_{n_stop} exactly.

    * ``setup(structure, instances, step_size_ns, start_ns, stop_ns)`` resolves value references once,
      allocates every buffer, checks the feedthrough graph for algebraic loops (AlgebraicLoopError) and
      the events for the time grid, and compiles the step plans.
    * ``initialize()`` sets parameters and input start values, enters initialization mode, propagates
      outputs along the connections once in the order of the initialization dependencies
      (InitialUnknowns), exits initialization mode and performs communication point 0.
    * ``do_step(n)`` advances from t_n to t_{n+1} and then performs communication point n + 1.
    * A communication point m applies the events whose time is t_m (an event off the grid is an error at
      setup), then exchanges: the outputs of the components due at m are read and the inputs of those
      components set from them, converted along each connection (target = gain source + offset), in the
      topological order of the variable-level feedthrough graph, so an output depending directly on an
      input is read after that input got its value of the same instant. A NaN or infinite value crossing a
      connection raises NonFiniteValueError at the point it appears. After a communication point the
      buffers hold every component's published outputs (observers read them through ``reader``).

    Multi-rate (a component's ``step_multiple`` k): the component is *due* at step n when n % k == 0, and
    then steps from t_n over k h (its last step shortened so that it ends at the stop time).

    * its inputs are set only when it is due: it sees its sources' values of t_n and holds them (zero-order
      hold) over its whole step; values its sources take in between never reach it;
    * its outputs are read only when it is due, that is when its time equals the communication time: from
      t_n to t_{n+k} everybody sees its outputs of t_n (a staircase, also in the recorded results), never a
      value from the end of the step it is taking. At the stop time every component is read.

    An event aimed at a component that is not due is set at once and acts from the component's next step.

    Subclasses implement one method, ``_plan_step(due)``: the operations (:class:`Step` and
    :class:`Exchange`) that advance the system from t_n to t_{n+1} when the components flagged in ``due``
    (one bool per component, structure order) are due. It is called once per distinct pattern at setup,
    never in the step loop; the base class compiles the plans into preallocated FMI calls (one batched
    get and one set per FMU and type wherever the dependencies allow), runs them and profiles them.
    """

    name = ""

    def __init__(self):
        self._phase = "new"
        self.n = 0

    # --- subclass hook ----------------------------------------------------------------------------------
    def _plan_step(self, due: tuple[bool, ...]) -> list[Step | Exchange]:
        raise NotImplementedError

    # --- set-up ------------------------------------------------------------------------------------------
    def setup(self, structure: SystemStructure, instances: Mapping[str, Instance], step_size_ns: int,
              start_ns: int = 0, stop_ns: int | None = None) -> None:
        """Prepare to run ``structure`` on ``instances`` (name -> instantiated :class:`Instance`).

        Times are integer nanoseconds; without ``stop_ns`` the run is open-ended (no shortened last steps,
        no final all-component exchange).
        """
        if self._phase != "new":
            raise OrchestratorError(f"{type(self).__name__}.setup: already set up")
        for what, value in (("step_size_ns", step_size_ns), ("start_ns", start_ns)):
            if isinstance(value, bool) or not isinstance(value, int):
                raise OrchestratorError(f"{what} must be an integer number of nanoseconds, got {value!r}")
        if step_size_ns <= 0:
            raise OrchestratorError(f"step size must be positive, got {step_size_ns} ns")
        if stop_ns is not None:
            span = stop_ns - start_ns
            if span <= 0 or span % step_size_ns:
                raise OrchestratorError(
                    f"stop time {stop_ns / NS_PER_S!r} s is not start {start_ns / NS_PER_S!r} s plus a positive "
                    f"whole number of steps of {step_size_ns / NS_PER_S!r} s")
        missing = [c.name for c in structure.components if c.name not in instances]
        if missing:
            raise OrchestratorError(f"no instance for component(s) {', '.join(missing)}")
        check_algebraic_loops(structure)
        self.structure = structure
        self.h_ns, self.start_ns, self.stop_ns = step_size_ns, start_ns, stop_ns
        self.n_stop = None if stop_ns is None else (stop_ns - start_ns) // step_size_ns
        self.names = structure.names
        self._index = {n: i for i, n in enumerate(self.names)}
        self.instances = [instances[n] for n in self.names]
        self.multiples = tuple(c.step_multiple for c in structure.components)
        self._h = [k * step_size_ns / NS_PER_S for k in self.multiples]
        self._setup_buffers()
        self._setup_events()
        self._step_ns = [0] * len(self.names)
        self._step_calls = [0] * len(self.names)
        self._exchange_ns = 0
        self._period = math.lcm(*self.multiples) if self.multiples else 1
        self._cache: dict[tuple[bool, ...], tuple[tuple, tuple]] = {}
        all_due = (True,) * len(self.names)
        self._final_exchange = self._compile_exchange(self._exchange_plan(all_due))
        if self._period <= _PHASE_TABLE_LIMIT:
            self._phases = [self._compiled(self._due(r)) for r in range(self._period)]
        else:
            self._phases = None
        # steps at which a component's step would pass the stop time: it is shortened to end there
        tails = set()
        if self.n_stop is not None:
            for c, k in zip(structure.components, self.multiples):
                last_start = ((self.n_stop - 1) // k) * k
                if last_start + k > self.n_stop:
                    if not structure.fmus[c.name].can_handle_variable_step:
                        raise OrchestratorError(
                            f"component '{c.name}' (step multiple {k}) would need a shortened last step to end at "
                            f"the stop time (step {self.n_stop}), but its FMU does not declare "
                            f"canHandleVariableCommunicationStepSize; choose a stop time at a multiple of {k} steps")
                    tails.add(last_start)
        self._tail_steps = frozenset(tails)
        self.n = 0
        self._phase = "ready"

    def _due(self, n: int) -> tuple[bool, ...]:
        return tuple(n % k == 0 for k in self.multiples)

    def _compiled(self, due: tuple[bool, ...]) -> tuple[tuple, tuple]:
        """(step program, exchange) for a due pattern: the step from t_n, and the point-n exchange."""
        if due not in self._cache:
            self._cache[due] = (self._compile_program(self._plan_step(due), due),
                                self._compile_exchange(self._exchange_plan(due)))
        return self._cache[due]

    def _setup_buffers(self) -> None:
        s = self.structure
        self._outputs: list[dict[str, list[str]]] = []  # per component: call type -> output names
        self._out_batch: list[dict[str, ValueBatch]] = []
        self._out_pos: dict[Node, tuple[str, int]] = {}
        for i, name in enumerate(self.names):
            info = s.fmus[name]
            by_type: dict[str, list[str]] = {}
            for v in info.outputs:
                by_type.setdefault(v.call_type, []).append(v.name)
            batches = {}
            for kind, names in by_type.items():
                vrs = [info.variables[n].value_reference for n in names]
                batches[kind] = self.instances[i].batch("get", kind, vrs, names)
                for j, n in enumerate(names):
                    self._out_pos[(name, n)] = (kind, j)
            self._outputs.append(by_type)
            self._out_batch.append(batches)
        # instance names may contain dots; build_structure has made sure no two outputs share a full name
        self._by_full_name = {f"{c}.{v}": (c, v) for c, v in self._out_pos}
        self._inputs_connected: list[list[str]] = [
            [v.name for v in s.fmus[name].inputs if (name, v.name) in s.connections] for name in self.names]
        self._ft = {(c, o.name): s.fmus[c].feedthrough(o.name) for c in self.names for o in s.fmus[c].outputs}
        self._ft_init = {(c, o.name): s.fmus[c].feedthrough(o.name, True) for c in self.names
                         for o in s.fmus[c].outputs}
        self._set_cache: dict[tuple, ValueBatch] = {}
        self._connections = list(s.connections.values())
        self._conn_index = {t: j for j, t in enumerate(s.connections)}

    def _setup_events(self) -> None:
        problems = []
        self._events: dict[int, list[tuple[int, str, Any]]] = {}
        for ev in self.structure.events:
            where = ev.location or f"event {'.'.join(ev.target)} at t = {ev.time!r} s"
            try:
                ns = to_ns(ev.time, "event time")
            except OrchestratorError as exc:
                problems.append(f"{where}: {exc}")
                continue
            offset = ns - self.start_ns
            if offset < 0:
                problems.append(f"{where}: t = {ev.time!r} s is before the start time {self.start_ns / NS_PER_S!r} s")
                continue
            if offset % self.h_ns:
                lo = self.start_ns + (offset // self.h_ns) * self.h_ns
                problems.append(f"{where}: t = {ev.time!r} s is not on the communication grid (steps of "
                                f"{self.h_ns / NS_PER_S!r} s from {self.start_ns / NS_PER_S!r} s; nearest "
                                f"{lo / NS_PER_S!r} s and {(lo + self.h_ns) / NS_PER_S!r} s)")
                continue
            n = offset // self.h_ns
            if self.n_stop is not None and n > self.n_stop:
                _LOG.info("%s: after the stop time, never applied", where)
                continue
            comp, var = ev.target
            self._events.setdefault(n, []).append((self._index[comp], var, ev.value))
        if problems:
            raise StructureError(problems, "event schedule")
        self._event_steps = sorted(self._events)
        self._next_event = self._event_steps[0] if self._event_steps else -1
        self._event_cursor = 0

    # --- plan compilation --------------------------------------------------------------------------------
    def _exchange_plan(self, due: tuple[bool, ...], initial: bool = False) -> Exchange:
        inputs = tuple((n, u) for i, n in enumerate(self.names) if due[i] for u in self._inputs_connected[i])
        outputs = tuple((n, o) for i, n in enumerate(self.names) if due[i]
                        for names in self._outputs[i].values() for o in names)
        return Exchange(inputs, outputs)

    def _schedule(self, ex: Exchange, initial: bool = False) -> list[tuple[str, str, str, list[str]]]:
        """Batch the exchange into (component, "get"|"set", call type, variables) calls in dependency order.

        Greedy: a call taking every remaining variable of its (component, direction, type) is made as soon
        as all of them are ready; only when none is complete (FMUs feeding each other without an algebraic
        loop) does a call take the ready part of one, a read before a write, since reading the outputs that
        are ready is what unblocks the others.
        """
        s = self.structure
        gets, sets = set(ex.outputs), set(ex.inputs)
        ft = self._ft_init if initial else self._ft
        needs: dict[tuple[str, Node], list[tuple[str, Node]]] = {}
        for node in ex.inputs:
            src = s.connections[node].source
            needs[("set", node)] = [("get", src)] if src in gets else []
        for node in ex.outputs:
            needs[("get", node)] = [("set", (node[0], u)) for u in ft[node] if (node[0], u) in sets]
        groups: dict[tuple[str, str, str], list[tuple[str, Node]]] = {}
        for direction, nodes in (("get", ex.outputs), ("set", ex.inputs)):
            for node in nodes:
                kind = s.variable(*node).call_type
                groups.setdefault((node[0], direction, kind), []).append((direction, node))
        pos = {n: i for i, n in enumerate(self.names)}
        keys = sorted(groups, key=lambda k: (pos[k[0]], k[1], CALL_TYPES.index(k[2])))
        done: set = set()
        remaining = {key: list(nodes) for key, nodes in groups.items()}
        calls = []

        def emit(key, nodes):
            calls.append((key[0], key[1], key[2], [node[1][1] for node in nodes]))
            done.update(nodes)
            remaining[key] = [x for x in remaining[key] if x not in done]

        while any(remaining.values()):
            progressed = False
            for key in keys:
                nodes = remaining[key]
                if nodes and all(p in done for x in nodes for p in needs[x]):
                    emit(key, list(nodes))
                    progressed = True
            if progressed:
                continue
            for key in sorted(keys, key=lambda k: k[1] != "get"):
                ready = [x for x in remaining[key] if all(p in done for p in needs[x])]
                if ready:
                    emit(key, ready)
                    break
            else:  # unreachable after check_algebraic_loops; kept so a bug cannot spin forever
                raise OrchestratorError("exchange cannot be ordered: cyclic dependencies")
        return calls

    def _compile_exchange(self, ex: Exchange, initial: bool = False) -> tuple:
        s = self.structure
        ops = []
        for comp, direction, kind, names in self._schedule(ex, initial):
            i = self._index[comp]
            inst = self.instances[i]
            if direction == "get":
                full = self._out_batch[i][kind]
                if names == self._outputs[i][kind]:
                    b, copies = full, ()
                else:  # a partial read lands in its own arrays, then in the component's buffer
                    info = s.fmus[comp]
                    b = inst.batch("get", kind, [info.variables[n].value_reference for n in names], names)
                    copies = tuple((full.values, self._out_pos[(comp, n)][1], j) for j, n in enumerate(names))
                ops.append((_GET, b.fn, b.component, b.vrs, b.n, b.values, i, b.call, copies))
            else:
                key = (comp, kind, tuple(names))
                if key not in self._set_cache:
                    info = s.fmus[comp]
                    self._set_cache[key] = inst.batch("set", kind, [info.variables[n].value_reference for n in names],
                                                      names)
                b = self._set_cache[key]
                reals, plains = [], []
                for j, n in enumerate(names):
                    src = s.connections[(comp, n)].source
                    sk, sj = self._out_pos[src]
                    src_values = self._out_batch[self._index[src[0]]][sk].values
                    if kind == "Real":
                        gain, offset = s.conversions[(comp, n)]
                        reals.append((j, src_values, sj, gain, offset, self._conn_index[(comp, n)]))
                    else:
                        plains.append((j, src_values, sj))
                ops.append((_SET, b.fn, b.component, b.vrs, b.n, b.values, i, b.call, tuple(reals), tuple(plains)))
        return tuple(ops)

    def _compile_program(self, plan: Sequence[Step | Exchange], due: tuple[bool, ...],
                         n_shorten: int | None = None) -> tuple:
        program = []
        for item in plan:
            if isinstance(item, Step):
                i = self._index[item.component]
                if not due[i]:
                    raise OrchestratorError(f"{type(self).__name__}: plan steps {item.component!r}, which is not due")
                h = self._h[i]
                if n_shorten is not None and n_shorten + self.multiples[i] > self.n_stop:
                    h = (self.n_stop - n_shorten) * self.h_ns / NS_PER_S
                inst = self.instances[i]
                program.append((_STEP, inst.function("fmi2DoStep"), inst.component, h, i))
            elif isinstance(item, Exchange):
                ops = self._compile_exchange(item)
                if ops:
                    program.append((_EXCH, ops))
            else:
                raise OrchestratorError(f"{type(self).__name__}: unknown plan item {item!r}")
        return tuple(program)

    # --- running -----------------------------------------------------------------------------------------
    def time_of(self, n: int) -> float:
        return (self.start_ns + n * self.h_ns) / NS_PER_S

    @property
    def time(self) -> float:
        return self.time_of(self.n)

    def initialize(self) -> None:
        if self._phase != "ready":
            raise OrchestratorError(f"{type(self).__name__}.initialize: call setup first (state: {self._phase})")
        self._phase = "failed"  # until initialization completes
        t0 = self.time_of(0)
        stop = None if self.stop_ns is None else self.stop_ns / NS_PER_S
        for inst in self.instances:
            inst.setup_experiment(t0, stop)
        for c, inst in zip(self.structure.components, self.instances):
            values = {**c.parameters, **c.start_values}
            if values:
                inst.set(values)
        for inst in self.instances:
            inst.enter_initialization_mode()
        all_due = (True,) * len(self.names)
        self._exchange(self._compile_exchange(self._exchange_plan(all_due), initial=True), t0, 0)
        for inst in self.instances:
            inst.exit_initialization_mode()
        self.n = 0
        self._phase = "stepping"
        self._communication_point(0)

    def _events_at(self, m: int) -> None:
        for i, var, value in self._events[m]:
            inst = self.instances[i]
            inst.time = self.time_of(m)
            inst.set({var: value})
        self._event_cursor += 1
        self._next_event = self._event_steps[self._event_cursor] if self._event_cursor < len(self._event_steps) else -1

    def _communication_point(self, m: int) -> None:
        if m == self._next_event:
            self._events_at(m)
        if m == self.n_stop:
            ex = self._final_exchange
        elif self._phases is not None:
            ex = self._phases[m % self._period][1]
        else:
            ex = self._compiled(self._due(m))[1]
        t0 = perf_counter_ns()
        self._exchange(ex, self.time_of(m), m)
        self._exchange_ns += perf_counter_ns() - t0

    def do_step(self, n: int) -> None:
        """Advance from t_n to t_{n+1}, then perform communication point n + 1."""
        if self._phase != "stepping" or n != self.n:
            raise OrchestratorError(f"{type(self).__name__}.do_step({n}): expected step {self.n} in state "
                                    f"'stepping' (state: {self._phase})")
        if self.n_stop is not None and n >= self.n_stop:
            raise OrchestratorError(f"{type(self).__name__}.do_step({n}): the stop is step {self.n_stop}")
        self._phase = "failed"  # until the step completes
        if n in self._tail_steps:
            due = self._due(n)
            program = self._compile_program(self._plan_step(due), due, n_shorten=n)
        elif self._phases is not None:
            program = self._phases[n % self._period][0]
        else:
            program = self._compiled(self._due(n))[0]
        self._run(program, self.time_of(n), n)
        self.n = n + 1
        self._communication_point(n + 1)
        self._phase = "stepping"

    def _run(self, program: tuple, t: float, n: int) -> None:
        step_ns, calls = self._step_ns, self._step_calls
        # an exchange inside a step moves values of components that have advanced: they are of t_{n+1}
        t_next = self.time_of(n + 1)
        for item in program:
            if item[0] == _STEP:
                _, fn, comp, h, i = item
                t0 = perf_counter_ns()
                status = fn(comp, t, h, 1)
                step_ns[i] += perf_counter_ns() - t0
                calls[i] += 1
                if status > 1:
                    raise self.instances[i].call_failed("fmi2DoStep", status, t)
            else:
                t0 = perf_counter_ns()
                self._exchange(item[1], t_next, n + 1)
                self._exchange_ns += perf_counter_ns() - t0

    def _exchange(self, ops: tuple, t: float, n: int) -> None:
        for op in ops:
            if op[0] == _GET:
                _, fn, comp, vrs, count, values, i, call, copies = op
                status = fn(comp, vrs, count, values)
                if status > 1:
                    raise self.instances[i].call_failed(call, status, t)
                for dst, j, k in copies:
                    dst[j] = values[k]
            else:
                _, fn, comp, vrs, count, values, i, call, reals, plains = op
                for j, src, k, gain, offset, c in reals:
                    v = src[k]
                    if v - v != 0.0:  # NaN or +-inf: x - x is NaN for both, 0.0 for every finite x
                        raise self._non_finite(c, v, t, n)
                    values[j] = v * gain + offset
                for j, src, k in plains:
                    values[j] = src[k]
                status = fn(comp, vrs, count, values)
                if status > 1:
                    raise self.instances[i].call_failed(call, status, t)

    def _non_finite(self, c: int, value: float, t: float, n: int) -> NonFiniteValueError:
        cn = self._connections[c]
        return NonFiniteValueError(".".join(cn.source), t, value, ".".join(cn.target), n)

    def terminate(self) -> None:
        """fmi2Terminate every instance (after the last step)."""
        if self._phase != "stepping":
            raise OrchestratorError(f"{type(self).__name__}.terminate: not running (state: {self._phase})")
        for inst in self.instances:
            inst.terminate()
        self._phase = "terminated"

    @property
    def state(self) -> str:
        return self._phase

    # --- reading -----------------------------------------------------------------------------------------
    @property
    def output_names(self) -> tuple[str, ...]:
        """Every output of every component, "<instance>.<variable>", in structure then description order."""
        return tuple(f"{c}.{o.name}" for c in self.names for o in self.structure.fmus[c].outputs)

    def output_type(self, name: str) -> str:
        return self.structure.variable(*self._by_full_name[name]).call_type

    def reader(self, names: Sequence[str]):
        """A function returning the published values of ``names`` (Python values) in that order."""
        refs = []
        unknown = []
        for name in names:
            if name not in self._by_full_name:
                unknown.append(name)
                continue
            comp, var = self._by_full_name[name]
            kind, j = self._out_pos[(comp, var)]
            refs.append((self._out_batch[self._index[comp]][kind].values, j, kind))
        if unknown:
            import difflib

            problems = []
            for name in unknown:
                hint = difflib.get_close_matches(name, self.output_names, n=1)
                problems.append(f"{name}: not an output of the system" +
                                (f" (did you mean {hint[0]!r}?)" if hint else ""))
            raise StructureError(problems, "list of recorded variables")
        if all(kind == "Real" for _, _, kind in refs):
            return lambda: [values[j] for values, j, _ in refs]
        return lambda: [decode_value(kind, values[j]) for values, j, kind in refs]

    def exchange_schedule(self, due: Sequence[bool] | None = None) -> list[tuple[str, str, str, list[str]]]:
        """The calls of the exchange at a communication point where ``due`` components are due (default:
        all): (component, "get" | "set", FMI type, variables), in the order they are made."""
        due = tuple(due) if due is not None else (True,) * len(self.names)
        return self._schedule(self._exchange_plan(due))

    def values(self, names: Sequence[str]) -> dict[str, Any]:
        return dict(zip(names, self.reader(names)()))

    def profile(self, total_s: float) -> Profile:
        """The profile of the run so far, ``total_s`` being the wall time of the step loop."""
        steps = {n: ns / NS_PER_S for n, ns in zip(self.names, self._step_ns)}
        exchange = self._exchange_ns / NS_PER_S
        return Profile(do_step=steps, do_step_calls=dict(zip(self.names, self._step_calls)), exchange=exchange,
                       master=max(0.0, total_s - exchange - sum(steps.values())), total=total_s,
                       simulated=(self.n * self.h_ns) / NS_PER_S)


class Jacobi(Algorithm):
    """Every due component steps from the values exchanged at t_n (in parallel, in principle)."""

    name = "jacobi"

    def _plan_step(self, due):
        return [Step(n) for n, d in zip(self.names, due) if d]


class GaussSeidel(Algorithm):
    """Components step one after another in :func:`gauss_seidel_order`; before each steps, its inputs
    whose sources have already stepped (with step multiple 1, so they are at t_{n+1}) are refreshed from
    those sources' new outputs. Slower sources keep publishing the outputs of their last communication
    point, as in the exchange (see :class:`Algorithm`)."""

    name = "gauss-seidel"

    @property
    def order(self) -> tuple[str, ...]:
        """The stepping order (see :func:`gauss_seidel_order`)."""
        if getattr(self, "_order_for", None) is not self.structure:
            self._order, self._order_for = gauss_seidel_order(self.structure), self.structure
        return self._order

    def _plan_step(self, due):
        s = self.structure
        index = {n: i for i, n in enumerate(self.names)}
        plan: list[Step | Exchange] = []
        advanced: set[str] = set()  # stepped in this sweep, now at t_{n+1}
        reread: set[str] = set()  # of those, already read again in this sweep
        for name in self.order:
            i = index[name]
            if not due[i]:
                continue
            inputs = tuple((name, u) for u in self._inputs_connected[i]
                           if s.connections[(name, u)].source[0] in advanced)
            sources = []
            for node in inputs:
                src = s.connections[node].source[0]
                if src not in reread and src not in sources:
                    sources.append(src)
            outputs = tuple((src, o) for src in sources for names in self._outputs[index[src]].values() for o in names)
            reread.update(sources)
            if inputs:
                plan.append(Exchange(inputs, outputs))
            plan.append(Step(name))
            if self.multiples[i] == 1:
                advanced.add(name)
        return plan


ALGORITHMS: dict[str, type[Algorithm]] = {"jacobi": Jacobi, "gauss-seidel": GaussSeidel}
