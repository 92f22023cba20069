"""Master algorithms: how a validated system structure is stepped, behind one interface.

The contract is :class:`Algorithm`'s docstring; :class:`Jacobi` and :class:`GaussSeidel` implement it. The
graph functions (:func:`feedthrough_graph`, :func:`algebraic_loops`, :func:`gauss_seidel_order`) depend
on the structure only, so a tool can show them without instantiating anything.
"""
from __future__ import annotations

import abc
import ctypes
import heapq
import logging
import math
from dataclasses import dataclass
from time import perf_counter_ns
from typing import Any, Mapping, Sequence

from components.errors import SimulationError

from .errors import AlgebraicLoopError, NonFiniteValueError, OrchestratorError, StructureError
from .fmi import CALL_TYPES, Instance, ValueBatch, decode_value, fmi2FMUstate
from .structure import SystemStructure

Node = tuple[str, str]  # (component, variable)
NS_PER_S = 1_000_000_000
_LOG = logging.getLogger("traverse.orchestrator")
_PHASE_TABLE_LIMIT = 4096  # step-multiple patterns repeating within this many steps get a table lookup
_EVENT_STEP = 1e-6  # s: the micro-step that takes an iterated group's discrete decisions at t_n
_MAX_FLIPS = 3  # discrete decisions flipping between evaluations of one step before the step is held
_DIVERGING = 10.0  # a residual this many times the step's best so far: the secant model is dropped
_MAX_SPLITS = 4  # an iterated step that does not converge is halved, down to 1/2^4 of the base step
# Default tolerance of an iterated step: what the iteration leaves is an input error of up to rtol per step,
# whose effect on the states does not shrink with h; proportional to h it stays below the coupling's own
# O(h) error, so the scheme still converges (1e-3 at 20 ms, 5e-5 at 1 ms).
_RTOL_PER_SECOND = 5e-2
_RTOL_MAX = 1e-3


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
    variable-level loop) keeps the structure's order inside the group; ties keep the structure's order,
    but sampled components (:func:`sampled_components`) step first among those free to: they sample every
    plant at t_n, as the monolithic reference does, instead of some at t_n and some at t_n+1. It is
    :func:`_unit_order` without iterated groups.
    """
    return tuple(n for unit in _unit_order(structure, ()) for n in unit)


def sampled_components(structure: SystemStructure) -> frozenset[str]:
    """Components whose every output is of discrete variability (sampled controllers): they read their
    inputs at an instant rather than integrate them over a step, so the coupling options below leave
    them alone (no extrapolated inputs, never in an iterated group). A component without outputs is not
    sampled."""
    out = set()
    for c in structure.components:
        outputs = structure.fmus[c.name].outputs
        if outputs and all(v.variability == "discrete" for v in outputs):
            out.add(c.name)
    return frozenset(out)


def _continuous_coupling(structure: SystemStructure, target: Node, sampled: frozenset[str]) -> bool:
    """A connection carrying a continuous Real signal between two non-sampled components of step
    multiple 1 (the connections the coupling options act on)."""
    cn = structure.connections[target]
    src = cn.source
    sv, tv = structure.variable(*src), structure.variable(*target)
    if sv.call_type != "Real" or sv.variability != "continuous" or tv.variability != "continuous":
        return False
    if src[0] in sampled or target[0] in sampled:
        return False
    return structure.component(src[0]).step_multiple == 1 and structure.component(target[0]).step_multiple == 1


def extrapolated_connections(structure: SystemStructure) -> tuple[Node, ...]:
    """Target inputs whose held value the extrapolating algorithms estimate at mid-step (in connection
    order): continuous Real signals between components that are not sampled (see
    :func:`sampled_components`), both of step multiple 1. Every other input keeps the zero-order hold."""
    sampled = sampled_components(structure)
    return tuple(t for t in structure.connections if _continuous_coupling(structure, t, sampled))


def coupling_groups(structure: SystemStructure) -> tuple[tuple[str, ...], ...]:
    """Components coupled both ways through continuous Real signals (strongly connected components of
    the graph of :func:`extrapolated_connections`, components in structure order), groups of two or
    more only, ordered by their first member: what the iterative algorithms iterate."""
    names = structure.names
    succ: dict[str, list[str]] = {n: [] for n in names}
    for target in extrapolated_connections(structure):
        a, b = structure.connections[target].source[0], target[0]
        if a != b and b not in succ[a]:
            succ[a].append(b)
    pos = {n: i for i, n in enumerate(names)}
    groups = [tuple(sorted(g, key=pos.__getitem__)) for g in _sccs(succ) if len(g) > 1]
    return tuple(sorted(groups, key=lambda g: pos[g[0]]))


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
    state: float = 0.0  # saving and restoring FMU states (iterative algorithms)
    iterations: int = 0  # evaluations of iterated coupling groups (each: restore, step, exchange)
    iterated_steps: int = 0  # group steps iterated to convergence
    held_steps: int = 0  # group steps taken once with every input held at t_n (decisions kept flipping)
    event_steps: int = 0  # group steps begun with a micro-step for a discrete input change
    split_steps: int = 0  # iterated group steps (or halves of them) that did not converge and were halved

    @property
    def real_time_factor(self) -> float:
        return self.simulated / self.total if self.total > 0 else math.inf


_GET, _SET, _STEP, _EXCH, _XSET = 0, 1, 2, 3, 4


class Algorithm(abc.ABC):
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

    def __init__(self, *, extrapolate: bool = False):
        self._phase = "new"
        self.n = 0
        self.extrapolate = bool(extrapolate)

    # --- subclass hook ----------------------------------------------------------------------------------
    @abc.abstractmethod
    def _plan_step(self, due: tuple[bool, ...]) -> list[Step | Exchange]:
        """One step's steps and exchanges for the components ``due`` to step."""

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
        self._setup_extrapolation()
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
                                self._compile_exchange(self._exchange_plan(due), held="point"))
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
            # Nothing complete: a partial call, a read before a write. Preferably one that completes what
            # a pending call waits for; else one of what is waited for; else any: a value not waited for
            # goes later, with the rest of its call (fewer calls).
            pending = [x for key in keys for x in remaining[key]]
            waited = {p for x in pending for p in needs[x]}

            def unblocks(part):
                after = done | set(part)
                return any(set(needs[x]) & set(part) and all(p in after for p in needs[x]) for x in pending)

            for rule in ("unblocks", "waited", "any"):
                for key in sorted(keys, key=lambda k: k[1] != "get"):
                    ready = [x for x in remaining[key] if all(p in done for p in needs[x])
                             and (rule == "any" or x in waited)]
                    if ready and (rule != "unblocks" or unblocks(ready)):
                        emit(key, ready)
                        break
                else:
                    continue
                break
            else:  # unreachable after check_algebraic_loops; kept so a bug cannot spin forever
                raise OrchestratorError("exchange cannot be ordered: cyclic dependencies")
        return calls

    def _compile_exchange(self, ex: Exchange, initial: bool = False, held: str | None = None) -> tuple:
        """The FMI calls of an exchange; ``held`` ("point": at a communication point, "sweep": inside a
        Gauss-Seidel sweep) adds the extrapolated held inputs when the algorithm extrapolates."""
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
        if held is not None and self._extrapolated:
            xop = self._compile_held(ex, held)
            if xop is not None:
                ops.append(xop)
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
                ops = self._compile_exchange(item, held="sweep")
                if ops:
                    program.append((_EXCH, ops))
            else:
                raise OrchestratorError(f"{type(self).__name__}: unknown plan item {item!r}")
        return tuple(program)

    # --- extrapolated held inputs -----------------------------------------------------------------------
    def _setup_extrapolation(self) -> None:
        """Which inputs get an extrapolated held value: see :func:`extrapolated_connections`."""
        self._extrapolated: dict[Node, int] = {}  # target input -> slot of its source in self._prev
        self._prev: list[float] = []
        if not self.extrapolate:
            return
        slots: dict[Node, int] = {}
        for target in extrapolated_connections(self.structure):
            src = self.structure.connections[target].source
            self._extrapolated[target] = slots.setdefault(src, len(slots))
        self._prev = [math.nan] * len(slots)  # NaN: no earlier value yet, the first step holds the value
        self._prev_sources = tuple((slot, self._out_batch[self._index[src[0]]][self._out_pos[src][0]].values,
                                    self._out_pos[src][1]) for src, slot in slots.items())
        # Every output of discrete variability (gears, clutch states, controller commands): when one changes
        # the continuous signals jump with it (a shift makes the locked engine's speed jump), and a line
        # through a value before and one after the jump extrapolates nonsense, so that step holds.
        s = self.structure
        self._discrete_watch = tuple(
            (self._out_batch[self._index[c]][self._out_pos[(c, v.name)][0]].values, self._out_pos[(c, v.name)][1])
            for c in self.names for v in s.fmus[c].outputs if v.variability == "discrete")
        self._discrete_last: list | None = None
        self._hold_step = False

    def _compile_held(self, ex: Exchange, held: str) -> tuple | None:
        """The extra set of held inputs after an exchange: each extrapolated input gets the mid-step value
        of the line through its source's last two values, cur + s (cur - prev): s = +1/2 at a
        communication point (cur of t_n, prev of t_n-1: extrapolation), s = -1/2 inside a Gauss-Seidel
        sweep (cur of t_n+1 from a source that has stepped, prev of t_n: interpolation). At a
        communication point the sources' values then become the new ``prev``."""
        s = self.structure
        by_comp: dict[str, list[str]] = {}
        for node in ex.inputs:
            if node in self._extrapolated:
                by_comp.setdefault(node[0], []).append(node[1])
        sets = []
        for comp, names in by_comp.items():
            i = self._index[comp]
            info = s.fmus[comp]
            b = self.instances[i].batch("set", "Real", [info.variables[v].value_reference for v in names], names)
            items = []
            for j, v in enumerate(names):
                src = s.connections[(comp, v)].source
                sk, sj = self._out_pos[src]
                gain, offset = s.conversions[(comp, v)]
                items.append((j, self._out_batch[self._index[src[0]]][sk].values, sj, self._extrapolated[(comp, v)],
                              gain, offset))
            sets.append((b.fn, b.component, b.vrs, b.n, b.values, i, b.call, tuple(items)))
        updates = self._prev_sources if held == "point" else ()
        if not sets and not updates:
            return None
        return (_XSET, 0.5 if held == "point" else -0.5, tuple(sets), updates)

    def _set_held(self, op: tuple, t: float) -> None:
        _, factor, sets, updates = op
        if updates:  # a communication point: does the coming step hold?
            now = [src[j] for src, j in self._discrete_watch]
            self._hold_step = self._discrete_last is not None and now != self._discrete_last
            self._discrete_last = now
        elif not self._hold_step and [src[j] for src, j in self._discrete_watch] != self._discrete_last:
            # inside a Gauss-Seidel sweep a component that has stepped already published a new discrete
            # value (a controller's new command): the rest of the sweep holds, as at a point
            self._hold_step = True
        if self._hold_step:
            factor = 0.0
        prev = self._prev
        for fn, comp, vrs, count, values, i, call, items in sets:
            for j, src, k, p, gain, offset in items:
                v = src[k]  # finite: the exchange before this op has checked it on the same connection
                pv = prev[p]
                if pv == pv:
                    v += factor * (v - pv)
                values[j] = v * gain + offset
            status = fn(comp, vrs, count, values)
            if status > 1:
                raise self.instances[i].call_failed(call, status, t)
        for p, src, k in updates:
            prev[p] = src[k]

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
            if op[0] == _XSET:
                self._set_held(op, t)
                continue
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
        state = getattr(self, "_state_ns", 0) / NS_PER_S
        return Profile(do_step=steps, do_step_calls=dict(zip(self.names, self._step_calls)), exchange=exchange,
                       master=max(0.0, total_s - exchange - state - sum(steps.values())), total=total_s,
                       simulated=(self.n * self.h_ns) / NS_PER_S, state=state,
                       iterations=getattr(self, "_iterations", 0), iterated_steps=getattr(self, "_iterated_steps", 0),
                       held_steps=getattr(self, "_held_steps", 0), event_steps=getattr(self, "_micro_stepped", 0),
                       split_steps=getattr(self, "_split_steps", 0))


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


class JacobiExtrapolated(Jacobi):
    """Jacobi with extrapolated held inputs.

    A connected input is held constant over a step whichever the algorithm (FMI 2.0 without input
    derivatives); zero-order hold holds it at y_n, the source's value at the step's start. Here every
    input of :func:`extrapolated_connections` is held at y_n + (y_n - y_n-1) / 2, the mid-step value of
    the line through the source's last two communication values: the mean of a linearly changing signal
    over the step. The first step, a step after a discrete output anywhere in the system changed (a
    shift, the clutch sticking, a controller command: the continuous signals jump with it, and a line
    across a jump extrapolates nonsense), and every other input (discrete signals, sampled controllers,
    other step multiples) keep the zero-order hold.
    """

    name = "jacobi-extrapolated"

    def __init__(self, *, extrapolate: bool = True):
        super().__init__(extrapolate=extrapolate)


class GaussSeidelExtrapolated(GaussSeidel):
    """Gauss-Seidel with mid-step held inputs: an input of :func:`extrapolated_connections` whose source
    has already stepped in the sweep is held at (y_n + y_n+1) / 2 (interpolated), any other at
    y_n + (y_n - y_n-1) / 2 (extrapolated, as in :class:`JacobiExtrapolated`).

    The interpolation is second order only where the stepped source's new value does not depend on
    components still to step: a source publishing an output through direct feedthrough from such a
    component's value of t_n (a spring-damper between two masses) leaves an O(h) error in y_n+1, and the
    scheme stays first order, as plain Gauss-Seidel is."""

    name = "gauss-seidel-extrapolated"

    def __init__(self, *, extrapolate: bool = True):
        super().__init__(extrapolate=extrapolate)


class IterationError(OrchestratorError, SimulationError):
    """The coupling iteration of a group did not converge within ``max_iterations`` evaluations.

    A SimulationError: the run stops there (the step is too large for the coupling, or a discrete
    decision inside the group flips between evaluations). ``time`` and ``step`` are those of the step's
    start; ``variable`` is the source with the largest scaled residual.
    """

    def __init__(self, group: Sequence[str], time: float, step: int, evaluations: int, residual: float,
                 variable: str, first_residual: float = math.nan):
        self.group = tuple(group)
        self.time = time
        self.step = step
        self.evaluations = evaluations
        self.residual = residual
        self.variable = variable
        self.diverged = residual > first_residual  # grew over the iteration, rather than stalling
        how = "diverged (the residual grew)" if self.diverged else "did not converge"
        super().__init__(f"coupling iteration of {', '.join(self.group)} {how} in {evaluations} evaluations of "
                         f"the step from t = {time!r} s (step {step}), halved down to 1/{2 ** _MAX_SPLITS} of it: "
                         f"largest scaled residual {residual:.3g} (first {first_residual:.3g}) on {variable}")


class _Group:
    """One iterated coupling group, compiled at setup."""

    __slots__ = ("names", "indices", "instances", "steps", "micro", "source_names", "sources", "same_unit",
                 "unit_sets", "modes_in", "commands_in", "discrete_out", "held", "exchange", "refresh", "nominal",
                 "last", "last2", "last_modes", "last_commands", "last_out", "history_v", "history_w",
                 "state_fns")


def _unit_order(structure: SystemStructure, groups: Sequence[tuple[str, ...]]) -> list[tuple[str, ...]]:
    """Groups and the remaining single components in Gauss-Seidel order of the collapsed graph
    (:func:`component_graph` with each group one node); ties and cycles keep the structure's order.

    Sampled components (:func:`sampled_components`: controllers) come first among the units free to step. A
    controller samples at the start of its step from the inputs it holds: stepped before every plant, it
    samples all of them at t_n, as the monolithic reference does, and the plants then step with its new
    commands. After one plant but before another (the follower's controller between the leader's plant
    and its own) it would see the leader at t_n+1 and itself at t_n: a gap of v h in the formation that
    its speed loop reacts to, a first-order error of its own (7 cm after 60 s at 20 ms).
    """
    names = structure.names
    pos = {n: i for i, n in enumerate(names)}
    grouped = {n for g in groups for n in g}
    units = list(groups) + [(n,) for n in names if n not in grouped]
    unit_of = {n: u for u, members in enumerate(units) for n in members}
    succ: dict[int, list[int]] = {u: [] for u in range(len(units))}
    for a, targets in component_graph(structure).items():
        for b in targets:
            ua, ub = unit_of[a], unit_of[b]
            if ua != ub and ub not in succ[ua]:
                succ[ua].append(ub)
    first = [min(pos[n] for n in members) for members in units]
    sccs = _sccs(succ)
    scc_of = {u: si for si, members in enumerate(sccs) for u in members}
    indeg = [0] * len(sccs)
    ssucc: list[set[int]] = [set() for _ in sccs]
    for a, targets in succ.items():
        for b in targets:
            sa, sb = scc_of[a], scc_of[b]
            if sa != sb and sb not in ssucc[sa]:
                ssucc[sa].add(sb)
                indeg[sb] += 1
    sampled = sampled_components(structure)
    key = [(not all(len(units[u]) == 1 and units[u][0] in sampled for u in members),
            min(first[u] for u in members)) for members in sccs]
    heap = [(key[si], si) for si in range(len(sccs)) if indeg[si] == 0]
    heapq.heapify(heap)
    order: list[tuple[str, ...]] = []
    while heap:
        _, si = heapq.heappop(heap)
        order.extend(units[u] for u in sorted(sccs[si], key=first.__getitem__))
        for sj in ssucc[si]:
            indeg[sj] -= 1
            if indeg[sj] == 0:
                heapq.heappush(heap, (key[sj], sj))
    return order


class JacobiIterative(Algorithm):
    """Implicit coupling of tightly coupled groups: each step of a group is repeated until the values
    exchanged across it agree.

    The groups are :func:`coupling_groups` (for a tractor: engine, clutch-transmission, steering and
    body). The other components (the sampled controllers) step once, first, from the values of t_n as
    under :class:`Jacobi`. For each group, per step from t_n:

    1. save every member's FMU state (fmi2GetFMUstate);
    2. guess U, the group's coupling sources (the outputs feeding :func:`extrapolated_connections` inside
       the group) at t_n+1: ``predictor`` "extrapolate" y_n + (y_n - y_n-1), "quadratic"
       3 y_n - 3 y_n-1 + y_n-2, or "hold" y_n (after a discrete change: y_n);
    3. hold each coupling input at (1 - theta) y_n + theta U (converted along its connection): theta = 1
       (the default) holds the end value, as implicit Euler does, and damps the modes the step does not
       resolve; theta = 1/2 averages the step's two ends (trapezoidal: second order for smooth
       couplings, but unresolved stiff modes keep ringing, which costs iterations). Every other input
       keeps its value of t_n. Step every member over h;
    4. exchange the group's values at t_n+1 in feedthrough order: F(U), the sources' values after the step;
    5. if every |F - U| is within ``rtol`` of the source's scale (its largest magnitude so far, at least 1
       in SI units) the step is accepted (default rtol: 5e-2 times the step in seconds, at most 1e-3: what
       the iteration leaves behind must shrink with h, or the scheme would stop converging); else restore
       the saved states, update U and go to 3. The update is the interface quasi-Newton IQN-ILS
       (``acceleration="iqn-ils"``, Degroote et al. 2009: a least-squares secant model of the residual
       from this step's and the last ``reuse`` steps' evaluations), or under-relaxed fixed point U + relaxation (F - U) (``"none"``); a guess whose
       residual is ten times the step's best drops the secant pairs and relaxes from the best guess,
       halving the relaxation each time it repeats. A step still not converged after ``max_iterations``
       evaluations is restored and taken as two halves, each iterated the same way, down to 1/16 of the
       base step (a stiff transient: a follower starting off its formation place steers hard at once);
       only then :class:`IterationError` is raised.

    Discrete decisions. FMUs take them at the start of a step from the inputs they hold (a shift and its
    torque deviation, the clutch sticking or slipping), and those are held values here, not the values
    of t_n. So: when an input of the group fed by a discrete signal changed at t_n (a command of the
    controller, the clutch state reaching the engine), the Gauss-Seidel variant first carries the new
    commands through the group's feedthrough chain (an exchange at t_n: a new throttle changes the
    engine torque the clutch-transmission sees), then every member takes a micro-step of 1 us with every
    input at its value of t_n, which takes the decisions as zero-order hold would, and the iteration
    covers the rest of the step (if every member declares canHandleVariableCommunicationStepSize;
    otherwise that step is taken once with every input held at t_n). A decision that differs between two
    evaluations of a step (the clutch breaking away under one guess and not the next) restarts the secant
    model; after three such flips the step is taken once with every input held at t_n.

    With the iteration converged, the coupling inside a group no longer lags by a step, so the group's
    stiff modes (which make zero-order hold diverge above some step) stay stable; the price is one state
    save per member per step and a restore plus a step per extra evaluation. Every component must have
    step multiple 1, and every group member's FMU must declare canGetAndSetFMUstate.
    """

    name = "jacobi-iterative"
    gauss_seidel = False

    def __init__(self, *, rtol: float | None = None, max_iterations: int = 40, theta: float = 1.0,
                 predictor: str = "extrapolate", acceleration: str = "iqn-ils", reuse: int = 4,
                 relaxation: float = 0.5):
        super().__init__(extrapolate=False)
        problems = []
        if rtol is not None and not (isinstance(rtol, (int, float)) and 0 < rtol < 1):
            problems.append(f"rtol {rtol!r}: expected a number in (0, 1), or None for the default")
        if isinstance(max_iterations, bool) or not isinstance(max_iterations, int) or max_iterations < 1:
            problems.append(f"max_iterations {max_iterations!r}: expected a positive integer")
        if not (isinstance(theta, (int, float)) and 0.5 <= theta <= 1):
            problems.append(f"theta {theta!r}: expected a number in [0.5, 1]")
        if predictor not in ("extrapolate", "quadratic", "hold"):
            problems.append(f"predictor {predictor!r}: expected 'extrapolate', 'quadratic' or 'hold'")
        if acceleration not in ("iqn-ils", "none"):
            problems.append(f"acceleration {acceleration!r}: expected 'iqn-ils' or 'none'")
        if isinstance(reuse, bool) or not isinstance(reuse, int) or reuse < 0:
            problems.append(f"reuse {reuse!r}: expected a non-negative integer (time steps)")
        if not (isinstance(relaxation, (int, float)) and 0 < relaxation <= 1):
            problems.append(f"relaxation {relaxation!r}: expected a number in (0, 1]")
        if problems:
            raise OrchestratorError(f"{type(self).__name__}: " + "; ".join(problems))
        self.rtol = None if rtol is None else float(rtol)
        self.max_iterations, self.theta = max_iterations, float(theta)
        self.predictor, self.acceleration, self.reuse = predictor, acceleration, reuse
        self.relaxation = float(relaxation)

    def _plan_step(self, due):  # compiled by the base class; the iterated step is run by do_step below
        return [Step(n) for n, d in zip(self.names, due) if d]

    @property
    def groups(self) -> tuple[tuple[str, ...], ...]:
        """The iterated groups (after setup)."""
        return tuple(g.names for g in self._groups)

    @property
    def order(self) -> tuple[str, ...]:
        """The order the components step in (after setup): units of :func:`_unit_order`."""
        return tuple(n for unit in self._unit_names for n in unit)

    def setup(self, structure: SystemStructure, instances: Mapping[str, Instance], step_size_ns: int,
              start_ns: int = 0, stop_ns: int | None = None) -> None:
        multi = [c.name for c in structure.components if c.step_multiple != 1]
        if multi:
            raise OrchestratorError(f"{type(self).__name__}: every component must step every base step; "
                                    f"{', '.join(multi)} {'has' if len(multi) == 1 else 'have'} a step multiple")
        groups = coupling_groups(structure)
        unable = [n for g in groups for n in g if not structure.fmus[n].can_get_and_set_state]
        if unable:
            raise OrchestratorError(f"{type(self).__name__}: the FMUs of {', '.join(unable)} do not declare "
                                    f"canGetAndSetFMUstate, which an iterated step needs (restoring the state)")
        super().setup(structure, instances, step_size_ns, start_ns, stop_ns)
        s = structure
        h = step_size_ns / NS_PER_S
        self._rtol = self.rtol if self.rtol is not None else min(_RTOL_MAX, _RTOL_PER_SECOND * h)
        self._state_ns = 0
        self._iterations = 0
        self._iterated_steps = 0
        self._held_steps = 0
        self._micro_stepped = 0
        self._split_steps = 0
        units = _unit_order(s, groups)
        self._unit_names = units
        sampled = sampled_components(s)
        self._sent: dict[int, tuple] = {}  # refresh set -> the values it last sent (see _refresh)
        group_set = {g: True for g in groups}
        advanced: set[str] = set()
        reread: set[str] = set()
        self._units = []
        self._groups = []
        couplings = set(extrapolated_connections(s))
        later_sources_ok = True
        for unit in units:
            members = set(unit)
            refresh = ()
            if self.gauss_seidel:
                inputs = tuple((n, u) for n in unit for u in self._inputs_connected[self._index[n]]
                               if s.connections[(n, u)].source[0] in advanced)
                sources = []
                for node in inputs:
                    src = s.connections[node].source[0]
                    if src not in reread and src not in sources:
                        sources.append(src)
                outputs = tuple((src, o) for src in sources for names in self._outputs[self._index[src]].values()
                                for o in names)
                reread.update(sources)
                refresh = self._compile_exchange(Exchange(inputs, outputs)) if inputs else ()
            if unit not in group_set:
                i = self._index[unit[0]]
                inst = self.instances[i]
                self._units.append((False, refresh, (inst.function("fmi2DoStep"), inst.component, self._h[i], i)))
                advanced.update(unit)
                continue
            g = _Group()
            g.names = unit
            g.indices = tuple(self._index[n] for n in unit)
            g.instances = tuple(self.instances[i] for i in g.indices)
            g.state_fns = tuple(inst.state_functions() + (inst.component,) for inst in g.instances)
            g.steps = tuple((self.instances[i].function("fmi2DoStep"), self.instances[i].component, self._h[i], i)
                            for i in g.indices)
            slots: dict[Node, int] = {}
            held = []
            ext_outputs: list[Node] = []
            for n in unit:
                i = self._index[n]
                info = s.fmus[n]
                names, items = [], []
                for u in self._inputs_connected[i]:
                    src = s.connections[(n, u)].source
                    if src[0] not in members:
                        if src[0] in advanced and src not in ext_outputs:
                            ext_outputs.append(src)
                        elif src[0] not in advanced:
                            later_sources_ok = False  # read at t_n+1 only by the full exchange
                        if src[0] in advanced and self._ft[src]:
                            later_sources_ok = False  # its value at t_n+1 needs its own inputs of t_n+1
                        continue
                    if (n, u) not in couplings:
                        continue
                    gain, offset = s.conversions[(n, u)]
                    items.append((len(names), slots.setdefault(src, len(slots)), gain, offset))
                    names.append(u)
                if names:
                    b = self.instances[i].batch("set", "Real", [info.variables[u].value_reference for u in names], names)
                    held.append((b.fn, b.component, b.vrs, b.n, b.values, i, b.call, tuple(items)))
            g.source_names = tuple(f"{c}.{v}" for c, v in slots)
            g.sources = tuple((self._out_batch[self._index[c]][self._out_pos[(c, v)][0]].values,
                               self._out_pos[(c, v)][1]) for c, v in slots)
            g.held = tuple(held)
            src_units = [s.variable(c, v).unit for c, v in slots]
            g.same_unit = tuple(tuple(i for i, w in enumerate(src_units) if w == u) for u in src_units)
            g.unit_sets = tuple(set(g.same_unit))
            g.micro = all(s.fmus[n].can_handle_variable_step for n in unit)
            g.discrete_out = tuple((batch.values, j) for i in g.indices for kind, batch in self._out_batch[i].items()
                                   if kind in ("Integer", "Boolean") for j in range(batch.n))
            # sources of the members' discrete inputs: modes (Integer, Boolean: a gear, the clutch state) and
            # commands (Reals of discrete variability: throttle, steering angle, clutch engagement)
            modes_src, commands_src = [], []
            for n in unit:
                for u in self._inputs_connected[self._index[n]]:
                    src = s.connections[(n, u)].source
                    kind, _ = self._out_pos[src]
                    if kind in ("Integer", "Boolean"):
                        if src not in modes_src:
                            modes_src.append(src)
                    elif s.variable(*src).variability == "discrete" and src not in commands_src:
                        commands_src.append(src)
            g.modes_in, g.commands_in = (tuple((self._out_batch[self._index[c]][self._out_pos[(c, v)][0]].values,
                                                self._out_pos[(c, v)][1]) for c, v in srcs)
                                         for srcs in (modes_src, commands_src))
            g.last_modes = g.last_commands = g.last_out = None
            # A sampled component that has stepped and been read in this sweep (a controller) does not change
            # while the group iterates: its outputs are not read again, the inputs it feeds (set by the
            # refresh, and restored with every saved state) not set again.
            fixed = {c for c in advanced if c in sampled and c in reread}
            # A held coupling input no output depends on directly (the body's sprocket torques) is set before
            # every evaluation's steps; setting it again after them would change nothing that is read.
            overwritten = {(n, u) for n in unit for u in self._inputs_connected[self._index[n]]
                           if s.connections[(n, u)].source[0] in members and (n, u) in couplings
                           and not any(u in s.fmus[n].feedthrough(o.name) for o in s.fmus[n].outputs)}
            inputs = tuple((n, u) for n in unit for u in self._inputs_connected[self._index[n]]
                           if s.connections[(n, u)].source[0] not in fixed and (n, u) not in overwritten)
            outputs = tuple((n, o) for n in unit for names in self._outputs[self._index[n]].values() for o in names)
            g.exchange = self._compile_exchange(Exchange(inputs, outputs + tuple(x for x in ext_outputs
                                                                                 if x[0] not in fixed)))
            g.refresh = refresh
            g.nominal = [1.0] * len(slots)
            g.last = g.last2 = None
            g.history_v, g.history_w = [], []
            self._units.append((True, refresh, g))
            self._groups.append(g)
            advanced.update(unit)
        singles = [n for unit in units if unit not in group_set for n in unit]
        rest_inputs = tuple((n, u) for n in singles for u in self._inputs_connected[self._index[n]])
        rest_outputs = tuple((n, o) for n in singles if not (n in sampled and n in reread)
                             for names in self._outputs[self._index[n]].values() for o in names)
        # After the groups' own exchanges only the single components' values are missing at t_n+1, unless
        # a group reads a source that only the full exchange brings up to date.
        self._rest = self._compile_exchange(Exchange(rest_inputs, rest_outputs)) if later_sources_ok else None

    def do_step(self, n: int) -> None:
        """Advance from t_n to t_n+1 (groups iterated), then perform communication point n + 1."""
        if self._phase != "stepping" or n != self.n:
            raise OrchestratorError(f"{type(self).__name__}.do_step({n}): expected step {self.n} in state "
                                    f"'stepping' (state: {self._phase})")
        if self.n_stop is not None and n >= self.n_stop:
            raise OrchestratorError(f"{type(self).__name__}.do_step({n}): the stop is step {self.n_stop}")
        self._phase = "failed"  # until the step completes
        t, t1 = self.time_of(n), self.time_of(n + 1)
        step_ns, calls = self._step_ns, self._step_calls
        for is_group, refresh, what in self._units:
            if refresh:
                t0 = perf_counter_ns()
                self._refresh(refresh, t1, n + 1)
                self._exchange_ns += perf_counter_ns() - t0
            if is_group:
                self._iterate(what, n, t, t1)
            else:
                fn, comp, h, i = what
                t0 = perf_counter_ns()
                status = fn(comp, t, h, 1)
                step_ns[i] += perf_counter_ns() - t0
                calls[i] += 1
                if status > 1:
                    raise self.instances[i].call_failed("fmi2DoStep", status, t)
        self.n = n + 1
        m = n + 1
        if self._rest is not None and m != self._next_event and m != self.n_stop:
            t0 = perf_counter_ns()
            self._exchange(self._rest, t1, m)
            self._exchange_ns += perf_counter_ns() - t0
        else:
            self._communication_point(m)
        self._phase = "stepping"

    def _refresh(self, ops: tuple, t: float, n: int) -> None:
        """A unit's refresh, less the sets whose values the FMU holds already: what a controller holds
        between its samples reaches each input once, not every step. Only this master sets these inputs
        (the iterated groups leave them alone, a restored state holds the values set here) but for a
        scheduled event, which forgets what was sent (``_events_at``)."""
        sent = self._sent
        for op in ops:
            if op[0] == _SET:
                _, fn, comp, vrs, count, values, i, call, reals, plains = op
                now = tuple(src[k] * gain + offset for _, src, k, gain, offset, _ in reals) + \
                    tuple(src[k] for _, src, k in plains)
                if sent.get(id(op)) == now:
                    continue
                self._exchange((op,), t, n)
                sent[id(op)] = now
            else:
                self._exchange((op,), t, n)

    def _events_at(self, m: int) -> None:
        self._sent.clear()
        super()._events_at(m)

    def _iterate(self, g: _Group, n: int, t: float, t1: float) -> None:
        import numpy as np  # numpy only for the small least-squares problems of the iteration

        d_modes = [src[j] for src, j in g.modes_in]
        d_commands = [src[j] for src, j in g.commands_in]
        d_out = [src[j] for src, j in g.discrete_out]
        h = (self.time_of(n + 1) - t)
        start = t
        new_modes = g.last_modes is not None and (d_modes != g.last_modes or d_out != g.last_out)
        new_commands = g.last_commands is not None and d_commands != g.last_commands
        event = new_modes or new_commands
        y_pre = None
        if event and self.gauss_seidel:
            y_pre = [src[k] for src, k in g.sources]
            # New commands, refreshed just now: carry them through the group's feedthrough chain at t_n
            # (a new throttle changes the engine torque the clutch-transmission sees), as a communication
            # point would, before any decision is taken from them.
            t0 = perf_counter_ns()
            self._exchange(g.exchange, t, n)
            self._exchange_ns += perf_counter_ns() - t0
        if new_modes and g.micro:
            # A new gear command or clutch state at t_n. The members take their discrete decisions (a shift
            # and its torque deviation, stick or slip) at the start of a step from the inputs they hold,
            # which must be those of t_n: a micro-step with every input at its value of t_n takes them,
            # the iteration then covers the rest of the step.
            eps = min(_EVENT_STEP, 1e-3 * h)
            self._set_held(g, [src[k] for src, k in g.sources], t)
            for fn, comp, _, i in g.steps:
                t0 = perf_counter_ns()
                status = fn(comp, t, eps, 0)
                self._step_ns[i] += perf_counter_ns() - t0
                self._step_calls[i] += 1
                if status > 1:
                    raise self.instances[i].call_failed("fmi2DoStep", status, t)
            start, h = t + eps, h - eps
            self._micro_stepped += 1
        y_n = np.array([src[k] for src, k in g.sources])
        nominal = g.nominal
        for j, v in enumerate(y_n.tolist()):
            a = abs(v)
            if a > nominal[j]:
                nominal[j] = a
        # A source still near zero (the pump torque before any steering) is scaled by a hundredth of the
        # largest source of its unit, so that its first real values do not read as huge residuals.
        unit_max = {same: 1e-2 * max([nominal[i] for i in same]) for same in g.unit_sets}
        scale = np.array([max(nominal[j], unit_max[same]) for j, same in enumerate(g.same_unit)])
        # A new gear or clutch state: the secant pairs of earlier steps belong to another map. After any
        # discrete change the signals jumped, and a line through their last two values predicts nothing.
        if new_modes:
            g.history_v, g.history_w = [], []
        if self.predictor == "hold" or g.last is None or new_modes or (new_commands and y_pre is None):
            u = y_n
        elif new_commands:  # y_n has the commands' jump already: continue the trend from before it
            u = y_n + (np.array(y_pre) - g.last)
        elif self.predictor == "quadratic" and g.last2 is not None:
            u = 3.0 * (y_n - g.last) + g.last2
        else:
            u = 2.0 * y_n - g.last
        g.last2, g.last = (None if event else g.last), y_n
        g.last_modes, g.last_commands, g.last_out = d_modes, d_commands, d_out
        held = new_modes and not g.micro  # no micro-step possible: the step holds the values of t_n
        self._advance(g, n, t, start, h, t1, y_n, y_n if held else u, scale, held, 0)

    def _advance(self, g: _Group, n: int, t: float, start: float, h: float, t1: float, y_n, u, scale,
                 held: bool, depth: int) -> None:
        """Take the group from ``start`` over ``h``: iterated, or, if the iteration fails, as two halves
        (each iterated from scratch; down to 1/16 of the step)."""
        import numpy as np

        states = self._save(g, t)
        try:
            failure = self._solve(g, states, n, t, start, h, t1, y_n, u, scale, held)
            if failure is None:
                return
            if depth >= _MAX_SPLITS:
                k, err, worst, err0 = failure
                raise IterationError(g.names, t, n, k, err, g.source_names[worst], err0)
            # The coupling is too nonlinear over this step (a stiff transient): restore and take it in two
            # halves, whose coupling sources start from the values at this step's start.
            self._restore(g, states, t)
            self._split_steps += 1
            g.history_v, g.history_w = [], []
            self._restore_sources(g, y_n)
            self._advance(g, n, t, start, 0.5 * h, t1, y_n, y_n, scale, held, depth + 1)
            y_mid = np.array([src[k] for src, k in g.sources])
            self._advance(g, n, t, start + 0.5 * h, 0.5 * h, t1, y_mid, y_mid, scale, False, depth + 1)
        finally:
            self._free(g, states)

    # FMU states through the raw FMI functions (Instance.state_functions): a few calls per group step
    def _save(self, g: _Group, t: float) -> list:
        t0 = perf_counter_ns()
        states = []
        for (get, _, _, comp), inst in zip(g.state_fns, g.instances):
            handle = fmi2FMUstate()
            status = get(comp, ctypes.byref(handle))
            if status > 1:
                self._free(g, states)
                raise inst.call_failed("fmi2GetFMUstate", status, t)
            states.append(handle)
        self._state_ns += perf_counter_ns() - t0
        return states

    def _restore(self, g: _Group, states: list, t: float) -> None:
        t0 = perf_counter_ns()
        for (_, put, _, comp), inst, handle in zip(g.state_fns, g.instances, states):
            status = put(comp, handle)  # the inputs too: every input is back at its saved value
            if status > 1:
                raise inst.call_failed("fmi2SetFMUstate", status, t)
        self._state_ns += perf_counter_ns() - t0

    def _free(self, g: _Group, states: list) -> None:
        t0 = perf_counter_ns()
        for (_, _, free, comp), handle in zip(g.state_fns, states):
            free(comp, ctypes.byref(handle))
        self._state_ns += perf_counter_ns() - t0

    def _set_held(self, g: _Group, hold: list, t: float) -> None:
        """Set the group's coupling inputs to ``hold`` (the sources' values, in slot order)."""
        t0 = perf_counter_ns()
        for fn, comp, vrs, count, values, i, call, items in g.held:
            for j, p, gain, offset in items:
                values[j] = hold[p] * gain + offset
            status = fn(comp, vrs, count, values)
            if status > 1:
                raise self.instances[i].call_failed(call, status, t)
        self._exchange_ns += perf_counter_ns() - t0

    @staticmethod
    def _restore_sources(g: _Group, y) -> None:
        for (src, k), v in zip(g.sources, y.tolist()):
            src[k] = v

    def _solve(self, g: _Group, states, n: int, t: float, start: float, h: float, t1: float, y_n, u, scale,
               held_step: bool):
        """Iterate one interval to agreement; None when done, else (evaluations, residual, worst source)."""
        import numpy as np

        old_v = [c for cols in g.history_v for c in cols]
        old_w = [c for cols in g.history_w for c in cols]
        new_v: list = []
        new_w: list = []
        r_prev = f_prev = best = None
        backtracks = 0
        modes_prev = None
        flips = 0
        err0 = math.nan
        k = 0
        while True:
            self._evaluate(g, states if k > 0 else None, y_n, u, n, start, h, t1)
            if held_step:
                self._held_steps += 1
                break
            modes = [src[j] for src, j in g.discrete_out]
            flipped = modes_prev is not None and modes != modes_prev
            modes_prev = modes
            if flipped:
                # A decision inside the step (stick or slip, taken from held values) differs from the
                # last evaluation's: the secant pairs so far mix two maps.
                new_v, new_w, old_v, old_w, r_prev, best = [], [], [], [], None, None
                flips += 1
                if flips > _MAX_FLIPS:  # it keeps flipping: no fixed point; hold every input at t_n
                    held_step = True
                    u = y_n
                    k += 1
                    continue
            f = np.array([src[j] for src, j in g.sources]) / scale
            us = u / scale
            r = f - us
            err = float(np.max(np.abs(r))) if len(r) else 0.0
            if err <= self._rtol:
                self._iterated_steps += 1
                break
            if k == 0:
                err0 = err
            k += 1
            if k >= self.max_iterations:
                return k, err, int(np.argmax(np.abs(r))), err0
            if best is not None and err > _DIVERGING * best[0]:
                # The guess went far off (the secant pairs describe another state of the plant, or the
                # map is too nonlinear for the step taken): forget the pairs and step from the best
                # guess so far by relaxation, halving the step each time this repeats.
                new_v, new_w, old_v, old_w = [], [], [], []
                _, us_b, f_b, r_b = best
                r_prev, f_prev = r_b, f_b
                backtracks += 1
                u = (us_b + self.relaxation * 0.5 ** backtracks * r_b) * scale
                continue
            if best is None or err < best[0]:
                best = (err, us, f, r)
                backtracks = 0
            if r_prev is not None:
                new_v.insert(0, r - r_prev)
                new_w.insert(0, f - f_prev)
            cols_v = (new_v + old_v)[:len(r)]
            if self.acceleration == "iqn-ils" and cols_v:
                V = np.column_stack(cols_v)
                W = np.column_stack((new_w + old_w)[:len(r)])
                alpha = np.linalg.lstsq(V, -r, rcond=1e-12)[0]
                us_next = f + W @ alpha
            else:
                us_next = us + self.relaxation * r
            r_prev, f_prev = r, f
            u = us_next * scale
        if self.reuse and new_v:
            g.history_v = ([new_v] + g.history_v)[:self.reuse]
            g.history_w = ([new_w] + g.history_w)[:self.reuse]
        return None

    def _evaluate(self, g: _Group, states, y_n, u, n: int, t: float, h: float, t1: float) -> None:
        """One evaluation of a group's step from ``t`` over ``h``: restore (unless first), hold the coupling
        inputs at (1 - theta) y_n + theta u, step every member, exchange the group's values at t_n+1."""
        step_ns, calls = self._step_ns, self._step_calls
        if states is not None:
            self._restore(g, states, t)
        # every evaluation, u = y_n too: the exchange leaves the held inputs nothing depends on alone (setup)
        self._set_held(g, ((1.0 - self.theta) * y_n + self.theta * u).tolist(), t)
        for fn, comp, _, i in g.steps:
            t0 = perf_counter_ns()
            status = fn(comp, t, h, 0)  # 0: a state before this point may be set again
            step_ns[i] += perf_counter_ns() - t0
            calls[i] += 1
            if status > 1:
                raise self.instances[i].call_failed("fmi2DoStep", status, t)
        t0 = perf_counter_ns()
        self._exchange(g.exchange, t1, n + 1)
        self._exchange_ns += perf_counter_ns() - t0
        self._iterations += 1


class GaussSeidelIterative(JacobiIterative):
    """:class:`JacobiIterative` with the groups and the other components stepped one after another in
    Gauss-Seidel order of the graph with each group collapsed to one node: before a unit steps, its inputs
    whose sources have already stepped are refreshed from their new values (for a tractor: the controller
    samples first and its commands reach the iterated plant in the same step; a follower's controller
    hears its leader's commands of the same step)."""

    name = "gauss-seidel-iterative"
    gauss_seidel = True


ALGORITHMS: dict[str, type[Algorithm]] = {
    "jacobi": Jacobi,
    "gauss-seidel": GaussSeidel,
    "jacobi-extrapolated": JacobiExtrapolated,
    "gauss-seidel-extrapolated": GaussSeidelExtrapolated,
    "jacobi-iterative": JacobiIterative,
    "gauss-seidel-iterative": GaussSeidelIterative,
}
