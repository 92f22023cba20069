"""The base of every master: life cycle, integer time grid, events, the compiled step loop, counters."""

from __future__ import annotations

import abc
import dataclasses
import logging
import math
from collections.abc import Callable, Mapping, Sequence
from time import perf_counter_ns
from typing import Any

from ..errors import OrchestratorError, StructureError
from ..fmi import Instance, StepCall
from ..structure import SystemStructure
from .graph import check_algebraic_loops
from .hold import HoldStrategy, ZeroOrderHold
from .plan import Buffers, Call, Exchange, GetOp, Node, SetOp, Step, SweepExchange
from .straight import compile_step, count_generated
from .timing import NS_PER_S, PROFILE_EVERY, Counters, IterationCounts, Profile, to_ns

_LOG = logging.getLogger("traverse.orchestrator")
_PHASE_TABLE_LIMIT = 4096  # step-multiple patterns repeating within this many steps get a table lookup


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
    * ``do_step(n)`` advances from t_n to t_{n+1} and then performs communication point n + 1;
      ``advance_to(n_end, after_point)`` does so step after step with the checks made once (what a
      simulation's loop calls), through generated straight-line steps where the master is the base
      class's own loop (:mod:`.straight`).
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
    get and one set per FMU and type wherever the dependencies allow), runs them and profiles them. The
    held value of an input over a step is the ``hold`` strategy's (zero-order hold unless a subclass
    chooses another). A master that advances some components otherwise (the iterated masters) overrides
    ``_advance(n)``, which runs the compiled plan here, and may add checks of its own in
    ``_check_structure``; ``order`` says in which order the components step.
    """

    name = ""

    def __init__(self) -> None:
        self._phase = "new"
        self.n = 0
        self.hold: HoldStrategy = self._hold_strategy()
        self.counters = Counters()

    # --- subclass hooks ---------------------------------------------------------------------------------
    @abc.abstractmethod
    def _plan_step(self, due: tuple[bool, ...]) -> list[Step | Exchange]:
        """One step's steps and exchanges for the components ``due`` to step."""

    def _hold_strategy(self) -> HoldStrategy:
        """The value an input holds over a step (see :mod:`.hold`)."""
        return ZeroOrderHold()

    def _check_structure(self, structure: SystemStructure) -> None:
        """Refuse a structure this master cannot run (raise OrchestratorError); called first in setup."""

    def _compile(self) -> None:
        """Compile what the master needs beyond the plans (called at the end of setup)."""

    @property
    def order(self) -> tuple[str, ...]:
        """The order the components step in (after setup): the structure's, unless a master says otherwise."""
        return self.names

    # --- set-up ------------------------------------------------------------------------------------------
    def setup(
        self,
        structure: SystemStructure,
        instances: Mapping[str, Instance],
        step_size_ns: int,
        start_ns: int = 0,
        stop_ns: int | None = None,
    ) -> None:
        """Prepare to run ``structure`` on ``instances`` (name -> instantiated :class:`Instance`).

        Times are integer nanoseconds; without ``stop_ns`` the run is open-ended (no shortened last steps,
        no final all-component exchange).
        """
        if self._phase != "new":
            raise OrchestratorError(f"{type(self).__name__}.setup: already set up")
        self._check_structure(structure)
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
                    f"whole number of steps of {step_size_ns / NS_PER_S!r} s"
                )
        missing = [c.name for c in structure.components if c.name not in instances]
        if missing:
            raise OrchestratorError(f"no instance for component(s) {', '.join(missing)}")
        check_algebraic_loops(structure)
        self.structure = structure
        self.h_ns, self.start_ns, self.stop_ns = step_size_ns, start_ns, stop_ns
        self.n_stop = None if stop_ns is None else (stop_ns - start_ns) // step_size_ns
        self.names = structure.names
        self.instances = [instances[n] for n in self.names]
        self.multiples = tuple(c.step_multiple for c in structure.components)
        self._h = [k * step_size_ns / NS_PER_S for k in self.multiples]
        self.buffers = Buffers(structure, self.names, self.instances)
        self._index = self.buffers.index
        self._setup_events()
        n = len(self.names)
        self.counters = Counters(step_ns=[0] * n, step_calls=[0] * n, untimed_calls=[0] * n)
        self._period = math.lcm(*self.multiples) if self.multiples else 1
        self._cache: dict[tuple[bool, ...], tuple[tuple, tuple]] = {}
        all_due = (True,) * len(self.names)
        self.hold.setup(self)
        self._defer_outputs()
        self._final_exchange = self._compile_exchange(self.buffers.exchange_plan(all_due))
        if self._period <= _PHASE_TABLE_LIMIT:
            self._phases: list[tuple[tuple, tuple]] | None = [self._compiled(self._due(r)) for r in range(self._period)]
        else:
            self._phases = None
        # steps at which a component's step would pass the stop time: it is shortened to end there
        tails = set()
        if self.n_stop is not None:
            for c, k in zip(structure.components, self.multiples, strict=True):
                last_start = ((self.n_stop - 1) // k) * k
                if last_start + k > self.n_stop:
                    if not structure.fmus[c.name].can_handle_variable_step:
                        raise OrchestratorError(
                            f"component '{c.name}' (step multiple {k}) would need a shortened last step to end at "
                            f"the stop time (step {self.n_stop}), but its FMU does not declare "
                            f"canHandleVariableCommunicationStepSize; choose a stop time at a multiple of {k} steps"
                        )
                    tails.add(last_start)
        self._tail_steps = frozenset(tails)
        self._compile()
        self._straight = self._compile_straight()
        self.n = 0
        self._phase = "ready"

    def _defer_outputs(self) -> None:
        """Which outputs a communication point leaves to be read when an observer asks for them
        (:meth:`Buffers.deferrable`); the final point reads every output."""
        b = self.buffers
        batches = b.deferrable(self._needed_outputs(), self.multiples)
        self._deferred = frozenset((self.names[i], o) for i, kind in batches for o in b.outputs[i][kind])
        self._deferred_ops = tuple(GetOp(b.out_batch[i][kind], i) for i, kind in batches)
        self._defers = bool(self._deferred_ops)
        self._stale = False  # True between a communication point and the first read of its deferred outputs

    def _needed_outputs(self) -> set[Node]:
        """The outputs this master reads at every communication point: those feeding a connection, those
        range-checked, the switch indicators and what its hold strategy watches (a subclass adds its own)."""
        s = self.structure
        needed: set[Node] = {cn.source for cn in s.connections.values()} | set(self.hold.watched)
        needed |= {(c.name, o) for c in s.components for o in c.switch_indicators}
        for comp, name in self.buffers.out_pos:
            var = s.fmus[comp].variables[name]
            if var.min is not None or var.max is not None:
                needed.add((comp, name))
        return needed

    def _read_deferred(self) -> None:
        t0 = perf_counter_ns()
        t = self.time_of(self.n)
        for op in self._deferred_ops:
            op.run(t, self.n)
        self._stale = False
        self.counters.exchange_ns += perf_counter_ns() - t0

    def _due(self, n: int) -> tuple[bool, ...]:
        return tuple(n % k == 0 for k in self.multiples)

    def _compiled(self, due: tuple[bool, ...]) -> tuple[tuple, tuple]:
        """(step program, exchange) for a due pattern: the step from t_n, and the point-n exchange."""
        if due not in self._cache:
            self._cache[due] = (
                self._compile_program(self._plan_step(due), due),
                self._compile_exchange(self.buffers.exchange_plan(due, self._deferred), held="point"),
            )
        return self._cache[due]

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
                problems.append(
                    f"{where}: t = {ev.time!r} s is not on the communication grid (steps of "
                    f"{self.h_ns / NS_PER_S!r} s from {self.start_ns / NS_PER_S!r} s; nearest "
                    f"{lo / NS_PER_S!r} s and {(lo + self.h_ns) / NS_PER_S!r} s)"
                )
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
    def _compile_exchange(self, ex: Exchange, initial: bool = False, held: str | None = None) -> tuple:
        """The operations of an exchange; ``held`` ("point": at a communication point, "sweep": inside a
        Gauss-Seidel sweep) adds what the hold strategy sets after it."""
        ops: list[Any] = list(self.buffers.compile_exchange(ex, initial))
        if held is not None:
            extra = self.hold.compile(ex, held)
            if extra is not None:
                ops.append(extra)
        return tuple(ops)

    def _compile_program(
        self, plan: Sequence[Step | Exchange], due: tuple[bool, ...], n_shorten: int | None = None
    ) -> tuple:
        program: list[StepCall | SweepExchange] = []
        for item in plan:
            if isinstance(item, Step):
                i = self._index[item.component]
                if not due[i]:
                    raise OrchestratorError(f"{type(self).__name__}: plan steps {item.component!r}, which is not due")
                h = self._h[i]
                if n_shorten is not None and self.n_stop is not None and n_shorten + self.multiples[i] > self.n_stop:
                    h = (self.n_stop - n_shorten) * self.h_ns / NS_PER_S
                program.append(self.instances[i].step_call(h, i))
            elif isinstance(item, Exchange):
                ops = self._compile_exchange(item, held="sweep")
                if ops:
                    program.append(SweepExchange(ops))
            else:
                raise OrchestratorError(f"{type(self).__name__}: unknown plan item {item!r}")
        return tuple(program)

    def _compile_straight(self) -> list | None:
        """One generated step function per phase (:func:`.straight.compile_step`), or None for a master that
        advances or communicates otherwise than the base class (the iterated ones) or whose phases are not
        tabled. ``_loop_steps`` are the steps the loop keeps: shortened ones, those before events, the last."""
        cls = type(self)
        own = cls._advance is Algorithm._advance and cls._communication_point is Algorithm._communication_point
        if not own or cls._run is not Algorithm._run or self._phases is None:
            self._loop_steps: frozenset[int] = frozenset()
            return None
        loop = set(self._tail_steps) | {m - 1 for m in self._event_steps}
        if self.n_stop is not None:
            loop.add(self.n_stop - 1)
        self._loop_steps = frozenset(loop)
        phases, p = self._phases, self._period
        # per phase, the components whose doStep its program calls (counted once a step completed)
        self._straight_calls = [
            tuple(item.index for item in program if type(item) is not SweepExchange) for program, _ in phases
        ]
        # step n: the program of n's due pattern, then the exchange of point n + 1's
        return [compile_step(phases[r][0], phases[(r + 1) % p][1], self) for r in range(p)]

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
        for c, inst in zip(self.structure.components, self.instances, strict=True):
            values = {**c.parameters, **c.start_values}
            if values:
                inst.set(values)
        for inst in self.instances:
            inst.enter_initialization_mode()
        all_due = (True,) * len(self.names)
        self._exchange(self._compile_exchange(self.buffers.exchange_plan(all_due), initial=True), t0, 0)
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
        t = self.time_of(m)
        timed = m == 0 or (m - 1) % PROFILE_EVERY == 0  # the point of a timed step (or the first point)
        t0 = perf_counter_ns() if timed else 0
        for op in ex:
            op.run(t, m)
        if timed:
            if m:
                self.counters.sampled_exchange_ns += perf_counter_ns() - t0
            else:
                self.counters.exchange_ns += perf_counter_ns() - t0
        self._stale = self._defers and m != self.n_stop

    def do_step(self, n: int) -> None:
        """Advance from t_n to t_{n+1}, then perform communication point n + 1."""
        if self._phase != "stepping" or n != self.n:
            raise OrchestratorError(
                f"{type(self).__name__}.do_step({n}): expected step {self.n} in state 'stepping' (state: {self._phase})"
            )
        if self.n_stop is not None and n >= self.n_stop:
            raise OrchestratorError(f"{type(self).__name__}.do_step({n}): the stop is step {self.n_stop}")
        self._phase = "failed"  # until the step completes
        self._one_step(n)
        self._phase = "stepping"

    def advance_to(
        self,
        n_end: int,
        after_point: Callable[[int, float], object],
        *,
        every: int = 1,
        attention: list[bool] | None = None,
    ) -> int:
        """``do_step(n)`` for n from the current step to ``n_end`` - 1, each followed by ``after_point(m, t_m)``
        (m = n + 1) at the points m with m % ``every`` == 0 and where ``attention[0]`` is true (a call per
        point costs what a C FMU's call does); stop after a point where it returns something true. Returns
        the step reached. ``do_step``'s checks are made once; a fixed-step master runs the steps its sampled
        profile does not time as generated functions (:mod:`.straight`): the same calls, values, errors."""
        n = self.n
        if self._phase != "stepping":
            raise OrchestratorError(f"{type(self).__name__}.advance_to: not stepping (state: {self._phase})")
        if self.n_stop is not None and n_end > self.n_stop:
            raise OrchestratorError(f"{type(self).__name__}.advance_to({n_end}): the stop is step {self.n_stop}")
        self._phase = "failed"  # until the steps complete
        straight, period, loop_only = self._straight, self._period, self._loop_steps
        one_step, defers = self._one_step, self._defers
        start, h_ns, ns_per_s, profile_every = self.start_ns, self.h_ns, NS_PER_S, PROFILE_EVERY
        look = attention if attention is not None else [False]
        t1 = (start + n * h_ns) / ns_per_s
        first, looped = n, []  # the steps the loop ran itself: the others were generated (counted at the end)
        generated = False  # the last step was, so the point's deferred outputs are not read yet
        try:
            if straight is None:
                while n < n_end:
                    one_step(n)
                    n += 1
                    if (not n % every or look[0]) and after_point(n, (start + n * h_ns) / ns_per_s):
                        break
            else:
                # nothing here but what every step needs: this is a tenth of the master's own cost on C FMUs
                while n < n_end:
                    t, t1 = t1, (start + (n + 1) * h_ns) / ns_per_s
                    if n % profile_every and n not in loop_only:
                        straight[n % period](n, t, t1)  # sets self.n = n + 1 before the point's exchange
                        generated = True
                    else:
                        looped.append(n)
                        one_step(n)
                        generated = False
                    n += 1
                    if not n % every or look[0]:
                        if generated and defers:
                            self._stale = True
                        if after_point(n, t1):
                            break
        finally:
            if generated and defers:
                self._stale = True
            if straight is not None:
                count_generated(self.counters, self._straight_calls, first, n, looped)
        self._phase = "stepping"
        return n

    def _one_step(self, n: int) -> None:
        counters = self.counters
        counters.steps += 1
        if n % PROFILE_EVERY == 0:  # its point's exchange is timed (and, in _run, its calls)
            counters.timed_steps += 1
        self._advance(n)
        self.n = n + 1
        self._communication_point(n + 1)

    def _advance(self, n: int) -> None:
        """Advance every component from t_n to t_{n+1} (the compiled plan of step n)."""
        if n in self._tail_steps:
            due = self._due(n)
            program = self._compile_program(self._plan_step(due), due, n_shorten=n)
        elif self._phases is not None:
            program = self._phases[n % self._period][0]
        else:
            program = self._compiled(self._due(n))[0]
        self._run(program, self.time_of(n), n)

    def _step(self, op: StepCall, t: float, h: float, no_set_prior: int = 1) -> None:
        """One counted doStep (``h`` may differ from the op's own: a micro-step, a shortened step)."""
        counters = self.counters
        t0 = perf_counter_ns()
        status = op.fn(op.component, t, h, no_set_prior)
        counters.step_ns[op.index] += perf_counter_ns() - t0
        counters.step_calls[op.index] += 1
        if status:
            op.instance.check_step(status, t)

    def _run(self, program: tuple, t: float, n: int) -> None:
        counters = self.counters
        step_ns, calls = counters.step_ns, counters.step_calls
        if n % PROFILE_EVERY:  # not timed: counted only (PROFILE_EVERY)
            untimed = counters.untimed_calls
            for item in program:
                if type(item) is SweepExchange:
                    t_sweep = self.time_of(n + 1)
                    for op in item.ops:
                        op.run(t_sweep, n + 1)
                else:
                    status = item.fn(item.component, t, item.h, 1)
                    calls[item.index] += 1
                    untimed[item.index] += 1
                    if status:
                        item.instance.check_step(status, t)
            return
        # an exchange inside a step moves values of components that have advanced: they are of t_{n+1}
        t_next = None
        t0 = perf_counter_ns()  # one clock reading per call: each call's time runs from the previous reading
        for item in program:
            if type(item) is SweepExchange:
                if t_next is None:
                    t_next = self.time_of(n + 1)
                for op in item.ops:
                    op.run(t_next, n + 1)
                t1 = perf_counter_ns()
                counters.sampled_exchange_ns += t1 - t0
            else:  # a slave's StepCall
                status = item.fn(item.component, t, item.h, 1)
                t1 = perf_counter_ns()
                step_ns[item.index] += t1 - t0
                calls[item.index] += 1
                if status:
                    item.instance.check_step(status, t)
                    t1 = perf_counter_ns()
            t0 = t1

    def _exchange(self, ops: tuple, t: float, n: int) -> None:
        for op in ops:
            op.run(t, n)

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
        return self.buffers.output_names

    def output_type(self, name: str) -> str:
        return self.structure.variable(*self.buffers.by_full_name[name]).kind

    def reader(self, names: Sequence[str]):
        """A function returning the published values of ``names`` (Python values) in that order, those of
        the last communication point (the outputs it deferred read now: the FMUs have not stepped since)."""
        read = self.buffers.reader(names)
        if not self._deferred_ops:
            return read

        def current() -> list:
            if self._stale:
                self._read_deferred()
            return read()

        return current

    def diagnostics(self) -> dict[str, Any]:
        """What the master found out about the run so far, for its record (JSON values)."""
        return {}

    @property
    def divergence_hint(self) -> str:
        """What to try when a value left its declared range (said by the master or by the FMU's failed step)."""
        if self.name.endswith("-iterative"):
            return "try a smaller step (`traverse study-step` measures which one stays within the error budget)"
        return (
            "a zero-order-hold master past its stability limit diverges like this: try a smaller step, or the "
            "iterated master and step `traverse study-step` recommends"
        )

    def range_check(self) -> Callable[[int], None] | None:
        """A function checking, at communication point n, every accepted value against the range its output,
        or the input it is connected to, declares (raises RangeError); None when nothing declares one.
        Called after ``do_step`` returns, so an iterated master's trial values are never checked."""
        from ..errors import RangeError

        checks = self.buffers.range_checks()
        if not checks:
            return None
        hint = self.divergence_hint

        def check(n: int) -> None:
            for buf, j, gain, offset, lo, hi, variable, bound in checks:
                v = buf[j] * gain + offset
                if not lo <= v <= hi:  # also false for NaN
                    raise RangeError(variable, buf[j], bound, self.time_of(n), n, hint)

        return check

    def exchange_schedule(self, due: Sequence[bool] | None = None) -> list[Call]:
        """The calls of the exchange at a communication point where ``due`` components are due (default:
        all): (component, "get" | "set", FMI type, variables), in the order they are made."""
        due = tuple(due) if due is not None else (True,) * len(self.names)
        return self.buffers.schedule(self.buffers.exchange_plan(due, self._deferred))

    def values(self, names: Sequence[str]) -> dict[str, Any]:
        return dict(zip(names, self.reader(names)(), strict=True))

    def profile(self, total_s: float) -> Profile:
        """The profile of the run so far, ``total_s`` being the wall time of the step loop."""
        c = self.counters
        steps = {n: c.do_step_seconds(i) for i, n in enumerate(self.names)}
        exchange = c.exchange_seconds
        state = c.state_ns / NS_PER_S
        return Profile(
            do_step=steps,
            do_step_calls=dict(zip(self.names, c.step_calls, strict=True)),
            exchange=exchange,
            master=max(0.0, total_s - exchange - state - sum(steps.values())),
            total=total_s,
            simulated=(self.n * self.h_ns) / NS_PER_S,
            state=state,
            **{f.name: getattr(c, f.name) for f in dataclasses.fields(IterationCounts)},
        )


__all__ = ["NS_PER_S", "Algorithm", "Counters", "GetOp", "Profile", "SetOp", "to_ns"]
