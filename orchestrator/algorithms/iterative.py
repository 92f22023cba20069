"""The iterated masters: tightly coupled groups repeated within each step until their couplings agree."""

from __future__ import annotations

import math
from time import perf_counter_ns
from typing import Any

from ..errors import FmuCallError, NonFiniteValueError, OrchestratorError
from ..fmi.instance import HeldMessages
from ..structure import SystemStructure
from .base import NS_PER_S, Algorithm
from .coupling import MAX_SPLITS, CouplingGroup, IqnIls, IterationError, SingleUnit, largest
from .graph import Node, coupling_groups, extrapolated_connections, sampled_components, unit_order
from .members import GroupMembers
from .plan import Exchange, SetCall, SetOp, Step
from .refine import SwitchResolution
from .trial import TrialFailure, exchange_failure, log_recovered, trial_step

_MAX_FLIPS = 3  # discrete decisions flipping between evaluations of one step before the step is held
_DIVERGING = 10.0  # a residual this many times the step's best so far: the secant model is dropped
# A residual this many times a source's largest magnitude so far describes no state of the plant: the guess
# went far off, as one refused (trial.py), whatever decision it flipped
_FAR_OFF = 1e3
# Default tolerance of an iterated step: what the iteration leaves is an input error of up to rtol per step,
# whose effect on the states does not shrink with h; proportional to h it stays below the coupling's own
# O(h) error, so the scheme still converges (1e-3 at 20 ms, 5e-5 at 1 ms).
_RTOL_PER_SECOND = 5e-2
_RTOL_MAX = 1e-3

__all__ = ["GaussSeidelIterative", "IterationError", "JacobiIterative"]


class JacobiIterative(SwitchResolution, GroupMembers, Algorithm):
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
       from this step's and the last ``reuse`` steps' evaluations, :class:`.coupling.IqnIls`), or the
       under-relaxed fixed point U + relaxation (F - U) (``"none"``); a guess whose residual is ten times
       the step's best drops the secant pairs and relaxes from the best guess, halving the relaxation each
       time it repeats. A step still not converged after ``max_iterations`` (24: no iteration of the
       shipped scenarios that converges takes more than 23 at 20 or 40 ms, and one that fails burns them
       all) evaluations is restored and taken as two halves, each iterated the same way, down to 1/16 of the
       base step (a stiff transient: a follower starting off its formation place steers hard at once);
       only then :class:`IterationError` is raised. A guess a member refuses (discard or error, a NaN:
       :mod:`.trial`) went far off, whatever the logging: relaxed from the best guess (after the first:
       the values of t_n); refused at every guess down to the smallest half, the FMU's error stops the run.

    Discrete decisions. FMUs take them at the start of a step from the inputs they hold (a shift and its
    torque deviation, the clutch sticking or slipping), and those are held values here, not the values
    of t_n. So: when an input of the group fed by a discrete signal changed at t_n (a command of the
    controller, the clutch state reaching the engine), the Gauss-Seidel variant first carries the new
    commands through the group's feedthrough chain (an exchange at t_n: a new throttle changes the
    engine torque the clutch-transmission sees), then every member takes micro-steps of 1 us with every
    input at its current value until the group's discrete outputs settle (event iteration), and the rest
    of the step is taken in internal steps of ``switch_step`` doubling from the second on (if every member
    declares canHandleVariableCommunicationStepSize; otherwise that step is taken once with every input
    held at t_n). A decision that differs between two evaluations of a step (the clutch breaking away
    under one guess and not the next) restarts the secant model (from the best guess where this one went
    far off: a residual 1e3 times the sources' scales); after three such flips the step is
    taken once with every input held at t_n. A step that holds a switch (a member's switch indicator fell
    through zero, a decision flipped, a discrete output changed inside it) is taken again from its saved
    state in internal steps of ``switch_step`` (default 1 ms; 0: off) until the switch, so that it lands
    within one of them: :mod:`.refine`.

    With the iteration converged, the coupling inside a group no longer lags by a step, so the group's
    stiff modes (which make zero-order hold diverge above some step) stay stable; the price is one state
    save per member per step and a restore plus a step per extra evaluation. Every component must have
    step multiple 1, and every group member's FMU must declare canGetAndSetFMUstate.
    """

    name = "jacobi-iterative"
    gauss_seidel = False

    def __init__(
        self,
        *,
        rtol: float | None = None,
        max_iterations: int = 24,
        theta: float = 1.0,
        predictor: str = "extrapolate",
        acceleration: str = "iqn-ils",
        reuse: int = 4,
        relaxation: float = 0.5,
        switch_step: float = 1e-3,
    ):
        super().__init__()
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
        if isinstance(switch_step, bool) or not (isinstance(switch_step, (int, float)) and switch_step >= 0):
            problems.append(f"switch_step {switch_step!r}: expected a non-negative number of seconds (0: off)")
        if problems:
            raise OrchestratorError(f"{type(self).__name__}: " + "; ".join(problems))
        self.rtol = None if rtol is None else float(rtol)
        self.max_iterations, self.theta = max_iterations, float(theta)
        self.predictor, self.acceleration, self.reuse = predictor, acceleration, reuse
        self.relaxation = float(relaxation)
        self.switch_step = float(switch_step)
        self.switches = []

    def _plan_step(self, due):  # the final exchange and events use the base; the step is _advance below
        return [Step(n) for n, d in zip(self.names, due, strict=True) if d]

    @property
    def groups(self) -> tuple[tuple[str, ...], ...]:
        """The iterated groups (after setup)."""
        return tuple(g.names for g in self._groups)

    @property
    def order(self) -> tuple[str, ...]:
        """The order the components step in (after setup): units of :func:`unit_order`."""
        return tuple(n for unit in self._unit_names for n in unit)

    def diagnostics(self) -> dict[str, Any]:
        return {
            "switch_step": self.switch_step,
            "refined_steps": self.counters.refined_steps,
            "switches": [sw.as_dict() for sw in self.switches],
        }

    def _needed_outputs(self) -> set[Node]:
        # a coupling group watches its members' Integer and Boolean outputs for the switches it resolves
        s = self.structure
        discrete = {(c, v.name) for c in self.names for v in s.fmus[c].outputs if v.kind in ("Integer", "Boolean")}
        return super()._needed_outputs() | discrete

    def _check_structure(self, structure: SystemStructure) -> None:
        multi = [c.name for c in structure.components if c.step_multiple != 1]
        if multi:
            raise OrchestratorError(
                f"{type(self).__name__}: every component must step every base step; "
                f"{', '.join(multi)} {'has' if len(multi) == 1 else 'have'} a step multiple"
            )
        unable = [n for g in coupling_groups(structure) for n in g if not structure.fmus[n].can_get_and_set_state]
        if unable:
            raise OrchestratorError(
                f"{type(self).__name__}: the FMUs of {', '.join(unable)} do not declare "
                f"canGetAndSetFMUstate, which an iterated step needs (restoring the state)"
            )

    def _compile(self) -> None:
        s, b = self.structure, self.buffers
        groups = coupling_groups(s)
        h = self.h_ns / NS_PER_S
        self._rtol = self.rtol if self.rtol is not None else min(_RTOL_MAX, _RTOL_PER_SECOND * h)
        units = unit_order(s, groups)
        self._unit_names = units
        sampled = sampled_components(s)
        self._sent: dict[int, list] = {}  # refresh set -> the values it last sent (see _refresh)
        group_set = set(groups)
        advanced: set[str] = set()
        reread: set[str] = set()
        self._units: list[CouplingGroup | SingleUnit] = []
        self._groups: list[CouplingGroup] = []
        couplings = set(extrapolated_connections(s))
        later_sources_ok = True
        for unit in units:
            members = set(unit)
            refresh: tuple = ()
            if self.gauss_seidel:
                exchange = b.refresh(unit, advanced, reread)
                refresh = self._compile_exchange(exchange) if exchange is not None else ()
            if unit not in group_set:
                i = b.index[unit[0]]
                self._units.append(SingleUnit(self.instances[i].step_call(self._h[i], i), refresh))
                advanced.update(unit)
                continue
            indices = tuple(b.index[n] for n in unit)
            slots: dict[Node, int] = {}
            held = []
            ext_outputs: list[Node] = []
            for n in unit:
                i = b.index[n]
                info = s.fmus[n]
                # per FMI call type (FMI 3.0 sets Float64 and Float32 inputs by calls of their own)
                names_by: dict[str, list[str]] = {}
                items_by: dict[str, list[tuple[int, int, float, float]]] = {}
                for u in b.inputs_connected[i]:
                    src = s.connections[(n, u)].source
                    if src[0] not in members:
                        if src[0] in advanced and src not in ext_outputs:
                            ext_outputs.append(src)
                        elif src[0] not in advanced:
                            later_sources_ok = False  # read at t_n+1 only by the full exchange
                        if src[0] in advanced and b.ft[src]:
                            later_sources_ok = False  # its value at t_n+1 needs its own inputs of t_n+1
                        continue
                    if (n, u) not in couplings:
                        continue
                    gain, offset = s.conversions[(n, u)]
                    call_type = info.variables[u].call_type
                    names = names_by.setdefault(call_type, [])
                    items_by.setdefault(call_type, []).append(
                        (len(names), slots.setdefault(src, len(slots)), gain, offset)
                    )
                    names.append(u)
                for call_type, names in names_by.items():
                    batch = self.instances[i].batch(
                        "set", call_type, [info.variables[u].value_reference for u in names], names
                    )
                    held.append(SetCall.of(batch, tuple(items_by[call_type])))
            src_units = [s.variable(c, v).unit for c, v in slots]
            # sources of the members' discrete inputs: modes (Integer, Boolean: a gear, the clutch state) and
            # commands (Reals of discrete variability: throttle, steering angle, clutch engagement)
            modes_src: list[Node] = []
            commands_src: list[Node] = []
            for n in unit:
                for u in b.inputs_connected[b.index[n]]:
                    src = s.connections[(n, u)].source
                    if s.variable(*src).kind in ("Integer", "Boolean"):
                        if src not in modes_src:
                            modes_src.append(src)
                    elif s.variable(*src).variability == "discrete" and src not in commands_src:
                        commands_src.append(src)
            # A sampled component that has stepped and been read in this sweep (a controller) does not change
            # while the group iterates: its outputs are not read again, the inputs it feeds (set by the
            # refresh, and restored with every saved state) not set again.
            fixed = {c for c in advanced if c in sampled and c in reread}
            # A held coupling input no output depends on directly (the body's sprocket torques) is set before
            # every evaluation's steps; setting it again after them would change nothing that is read.
            overwritten = {
                (n, u)
                for n in unit
                for u in b.inputs_connected[b.index[n]]
                if s.connections[(n, u)].source[0] in members
                and (n, u) in couplings
                and not any(u in s.fmus[n].feedthrough(o.name) for o in s.fmus[n].outputs)
            }
            inputs = tuple(
                (n, u)
                for n in unit
                for u in b.inputs_connected[b.index[n]]
                if s.connections[(n, u)].source[0] not in fixed and (n, u) not in overwritten
            )
            outputs = tuple(node for n in unit for node in b.all_outputs(n))
            discrete = [x for x in outputs if s.variable(*x).kind in ("Integer", "Boolean")]
            g = CouplingGroup(
                names=unit,
                stores=tuple(self.instances[i].state_store() for i in indices),
                messages=HeldMessages(),
                steps=tuple(self.instances[i].step_call(self._h[i], i) for i in indices),
                micro=all(s.fmus[n].can_handle_variable_step for n in unit),
                source_names=tuple(f"{c}.{v}" for c, v in slots),
                sources=tuple(b.source(x) for x in slots),
                same_unit=tuple(tuple(i for i, w in enumerate(src_units) if w == u) for u in src_units),
                held=tuple(held),
                modes_in=tuple(b.source(x) for x in modes_src),
                commands_in=tuple(b.source(x) for x in commands_src),
                discrete_out=tuple(b.source(x) for x in discrete),
                discrete_names=tuple(f"{c}.{v}" for c, v in discrete),
                discrete_kinds=tuple(s.variable(*x).kind for x in discrete),
                indicators=tuple(
                    b.source((m, o)) for m in unit for o in s.component(m).switch_indicators if (m, o) in b.out_pos
                ),
                exchange=self._compile_exchange(
                    Exchange(inputs, outputs + tuple(x for x in ext_outputs if x[0] not in fixed))
                ),
                refresh=refresh,
                secant=IqnIls(self.reuse, self.acceleration == "iqn-ils", self.relaxation),
            )
            for i in indices:
                self.instances[i].held_messages = g.messages
            self._units.append(g)
            self._groups.append(g)
            advanced.update(unit)
        singles = [n for unit in units if unit not in group_set for n in unit]
        rest_inputs = tuple((n, u) for n in singles for u in b.inputs_connected[b.index[n]])
        rest_outputs = tuple(node for n in singles if not (n in sampled and n in reread) for node in b.all_outputs(n))
        # After the groups' own exchanges only the single components' values are missing at t_n+1, unless
        # a group reads a source that only the full exchange brings up to date.
        self._rest = self._compile_exchange(Exchange(rest_inputs, rest_outputs)) if later_sources_ok else None

    def _advance(self, n: int) -> None:
        """Advance from t_n to t_n+1: each unit in turn, the groups iterated."""
        t, t1 = self.time_of(n), self.time_of(n + 1)
        counters = self.counters
        for unit in self._units:
            if unit.refresh:
                t0 = perf_counter_ns()
                self._refresh(unit.refresh, t1, n + 1)
                counters.exchange_ns += perf_counter_ns() - t0
            if isinstance(unit, CouplingGroup):
                self._iterate(unit, n, t, t1)
            else:
                self._step(unit.step, t, unit.step.h, 1)

    def _communication_point(self, m: int) -> None:
        # The groups' exchanges ran at t_n+1: the rest remains (0, an event and the stop: the full one)
        if self._rest is not None and m != self._next_event and m != self.n_stop and m > 0:
            t0 = perf_counter_ns()
            self._exchange(self._rest, self.time_of(m), m)
            self.counters.exchange_ns += perf_counter_ns() - t0
        else:
            super()._communication_point(m)

    def _refresh(self, ops: tuple, t: float, n: int) -> None:
        """A unit's refresh, less the sets whose values the FMU holds already: what a controller holds
        between its samples reaches each input once, not every step. Only this master sets these inputs
        (the iterated groups leave them alone, a restored state holds the values set here) but for a
        scheduled event, which forgets what was sent (``_events_at``)."""
        sent = self._sent
        for op in ops:
            if type(op) is SetOp:
                now = op.current()
                if sent.get(id(op)) == now:
                    continue
                op.run(t, n)
                sent[id(op)] = now
            else:
                op.run(t, n)

    def _events_at(self, m: int) -> None:
        self._sent.clear()
        super()._events_at(m)

    def _iterate(self, g: CouplingGroup, n: int, t: float, t1: float) -> None:
        d_modes = g.modes_in_values()
        d_commands = g.commands_in_values()
        d_out = g.discrete_values()
        h = t1 - t  # t1 is time_of(n + 1)
        start = t
        new_modes = g.last_modes is not None and (d_modes != g.last_modes or d_out != g.last_out)
        new_commands = g.last_commands is not None and d_commands != g.last_commands
        event = new_modes or new_commands
        y_pre: list[float] = []  # the sources before the new commands' exchange (Gauss-Seidel)
        if event and self.gauss_seidel:
            y_pre = g.values()
            # New commands, refreshed just now: carry them through the group's feedthrough chain at t_n
            # (a new throttle changes the engine torque the clutch-transmission sees), as a communication
            # point would, before any decision is taken from them.
            t0 = perf_counter_ns()
            self._exchange(g.exchange, t, n)
            self.counters.exchange_ns += perf_counter_ns() - t0
        g.refinements = 0
        g.ended = False
        if new_modes and g.micro:
            # A new gear command or clutch state at t_n. The members take their discrete decisions (a shift
            # and its torque deviation, stick or slip) at the start of a step from the inputs they hold,
            # which must be those of t_n, and those that follow from them at the same instant: event
            # iteration in micro-steps (refine.py); the iteration then covers the rest of the step.
            start, h = self._settle(g, n, t, h)
        y_n = g.values()
        scale = g.scales.update(y_n)
        # A new gear or clutch state: the secant pairs of earlier steps belong to another map. After any
        # discrete change the signals jumped, and a line through their last two values predicts nothing.
        if new_modes:
            g.secant.forget_steps()
        if self.predictor == "hold" or g.last is None or new_modes or (new_commands and not y_pre):
            u = y_n
        elif new_commands:  # y_n has the commands' jump already: continue the trend from before it
            u = [a + (b - c) for a, b, c in zip(y_n, y_pre, g.last)]
        elif self.predictor == "quadratic" and g.last2 is not None:
            u = [3.0 * (a - b) + c for a, b, c in zip(y_n, g.last, g.last2)]
        else:
            u = [2.0 * a - b for a, b in zip(y_n, g.last)]
        g.last2, g.last = (None if event else g.last), y_n
        g.last_modes, g.last_commands, g.last_out = d_modes, d_commands, d_out
        held = new_modes and not g.micro  # no micro-step possible: the step holds the values of t_n
        refine = self.switch_step > 0 and g.micro and not held
        if refine and new_modes and h > 1.5 * self.switch_step:
            self._internal_steps(g, n, start, h, t1, scale, 0.0, grow=True)  # refine.py: after a discrete change
        else:
            self._advance_group(g, n, t, start, h, t1, y_n, y_n if held else u, scale, held, 0, refine)

    def _advance_group(
        self,
        g: CouplingGroup,
        n: int,
        t: float,
        start: float,
        h: float,
        t1: float,
        y_n,
        u,
        scale,
        held: bool,
        depth: int,
        refine: bool = False,
    ) -> None:
        """Take the group from ``start`` over ``h``: iterated, or, if the iteration fails, as two halves
        (each iterated from scratch; down to 1/16 of the step). With ``refine``, an interval that holds a
        switch is taken again in internal steps (refine.py)."""
        if g.ended:  # a member asked to end the run earlier in this step (TrialFailure.final)
            return
        states = self._save(g, t)
        ind0, out0 = g.indicator_values(), g.discrete_values()
        try:
            failure = self._solve(g, states, n, start, h, t1, y_n, u, scale, held)
            if failure is None:
                if refine and h > 1.5 * self.switch_step and self._switch_inside(g, ind0, out0):
                    self._refine(g, n, states, start, h, t1, ind0, scale)
                else:
                    self._log_switches(g, start, h, out0, g.discrete_values())
                return
            if depth >= MAX_SPLITS:
                k, err, worst, err0, failed = failure
                g.messages.say()  # the last evaluation's: what the FMUs said where the run stops
                if failed is not None:  # an FMU refused every guess: its own error, or its request to end
                    failed.final()
                    g.ended = True
                    self._exchange(g.exchange, t1, n + 1)
                    return
                raise IterationError(g.names, t, n, k, err, g.source_names[worst], err0)
            # The coupling is too nonlinear over this step (a stiff transient): restore and take it in two
            # halves, whose coupling sources start from the values at this step's start.
            g.messages.dismiss()
            self._restore(g, states, t)
            self.counters.split_steps += 1
            g.secant.forget_steps()
            g.restore_sources(y_n)
            self._advance_group(g, n, t, start, 0.5 * h, t1, y_n, y_n, scale, held, depth + 1, refine)
            y_mid = g.values()
            self._advance_group(g, n, t, start + 0.5 * h, 0.5 * h, t1, y_mid, y_mid, scale, False, depth + 1, refine)
        finally:
            self._free(g, states)

    def _solve(self, g: CouplingGroup, *args):
        """Iterate one interval to agreement (:meth:`_converge`), the members' messages held meanwhile: None
        when done, the last evaluation's messages said; else what failed, the caller saying or dismissing
        them (a step halved, or the run stopped)."""
        held = g.messages
        held.active = True
        failure = None
        try:
            failure = self._converge(g, *args)
            return failure
        finally:
            held.active = False
            if failure is None and held.messages:  # the evaluation kept, or the one that raised: as the FMUs gave them
                held.say()

    def _converge(
        self, g: CouplingGroup, states, n: int, start: float, h: float, t1: float, y_n, u, scale, held_step: bool
    ):
        """:meth:`_solve`'s iteration: None when done, else (evaluations, residual, worst, first, the
        TrialFailure if the last evaluation failed)."""
        secant = g.secant
        messages = g.messages
        secant.begin()
        refused = 0  # trial evaluations a member refused in this interval
        best = None
        backtracks = 0
        modes_prev = None
        flips = 0
        err0 = math.nan
        k = 0
        g.flips = 0
        while True:
            if messages.messages:  # said about the last guess, which was rejected
                messages.dismiss()
            failed = self._evaluate(g, states if k > 0 else None, y_n, u, n, start, h, t1)
            if failed is None:
                if held_step:
                    self.counters.held_steps += 1
                    break
                modes = g.discrete_values()
                flipped = modes_prev is not None and modes != modes_prev
                modes_prev = modes
                f, us, r = g.residual(u, scale)  # f = F(u) / scale, us = u / scale, r = f - us
                err, worst = largest(r)
                if flipped:
                    # A decision inside the step (stick or slip, taken from held values) differs from the
                    # last evaluation's: the secant pairs so far mix two maps. The best guess is kept where
                    # this one went far off: a wild secant step that also broke the clutch away must not be
                    # what the iteration goes on from (the heavy sled's wandered to 1e120 from there).
                    secant.forget()
                    if not err > _FAR_OFF:
                        best = None
                    flips += 1
                    g.flips = flips
                    if flips > _MAX_FLIPS:  # it keeps flipping: no fixed point; hold every input at t_n
                        held_step = True
                        u = y_n
                        k += 1
                        continue
                if err <= self._rtol:
                    self.counters.iterated_steps += 1
                    break
                if err != err:  # a NaN the step handed back: the guess failed, as a refused one
                    failed = TrialFailure(t1, error=NonFiniteValueError(g.source_names[worst], t1, err, step=n + 1))
            if failed is not None:  # a member refused the guess (trial.py): a guess that went far off
                self.counters.failed_evaluations += 1
                k += 1
                err0 = math.inf if k == 1 else err0
                if held_step or k >= self.max_iterations or (best is None and u is y_n):
                    return k, math.inf, 0, err0, failed
                refused += 1
                log_recovered(g.names, start, h, failed, first=refused == 1)
                if best is None:  # the first guess: try the values of t_n, where every member was
                    secant.forget()
                    u = y_n
                else:
                    backtracks += 1
                    u = self._backtrack(secant, best, backtracks, scale)
                continue
            if k == 0:
                err0 = err
            k += 1
            if k >= self.max_iterations:
                return k, err, worst, err0, None
            if best is not None and err > _DIVERGING * best[0]:
                backtracks += 1
                u = self._backtrack(secant, best, backtracks, scale)
                continue
            if best is None or err < best[0]:
                best = (err, us, f, r)
                backtracks = 0
            u = [a * b for a, b in zip(secant.next_guess(us, f, r), scale)]
        secant.end()
        return None

    def _backtrack(self, secant: IqnIls, best: tuple, backtracks: int, scale: list[float]) -> list[float]:
        """After a guess far off (the pairs describe another state of the plant, or the map is too nonlinear
        for the step) or refused: the pairs dropped, a relaxed step from the best guess, halved each time."""
        _, us_b, f_b, r_b = best
        secant.forget(r_b, f_b)
        relax = self.relaxation * 0.5**backtracks
        return [(a + relax * b) * c for a, b, c in zip(us_b, r_b, scale)]

    def _evaluate(self, g: CouplingGroup, states, y_n, u, n: int, t: float, h: float, t1: float) -> TrialFailure | None:
        """One evaluation of a group's step from ``t`` over ``h``: restore (unless first), hold the coupling
        inputs at (1 - theta) y_n + theta u, step every member, exchange the group's values at t_n+1: None,
        or what failed (trial.py; every member stepped even so, no exchange)."""
        if states is not None:
            self._restore(g, states, t)
        # every evaluation, u = y_n too: the exchange leaves the held inputs nothing depends on alone (setup)
        theta = self.theta
        self._set_held(g, [(1.0 - theta) * a + theta * b for a, b in zip(y_n, u)], t)
        counters = self.counters
        failed = None
        for op in g.steps:
            refused = trial_step(counters, op, t, h)
            if refused is not None and failed is None:
                failed = refused
        counters.iterations += 1
        if failed is None:
            t0 = perf_counter_ns()
            try:
                g.run_exchange(t1, n + 1)
            except (FmuCallError, NonFiniteValueError) as exc:
                failed = exchange_failure(exc, t1)
            counters.exchange_ns += perf_counter_ns() - t0
        return failed


class GaussSeidelIterative(JacobiIterative):
    """:class:`JacobiIterative` with the groups and the other components stepped one after another in
    Gauss-Seidel order of the graph with each group collapsed to one node: before a unit steps, its inputs
    whose sources have already stepped are refreshed from their new values (for a tractor: the controller
    samples first and its commands reach the iterated plant in the same step; a follower's controller
    hears its leader's commands of the same step)."""

    name = "gauss-seidel-iterative"
    gauss_seidel = True
