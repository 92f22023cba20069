"""Switches resolved inside a fixed communication step: what the iterated masters do around a discrete change.

A hybrid FMU (the clutch: stick or slip) takes its discrete decisions at the start of its steps, from the
inputs it holds. Over a 20 ms step that places a switch up to a step away from where its condition became
true, and a decision that depends on values which jump at the same instant (a shift makes the locked
engine's speed and torque jump, and the clutch's eq. 47 torque with them) is taken from values before the
jump. Two mechanisms, each costing only where a switch is:

* **Event iteration** (:meth:`SwitchResolution._settle`). After a discrete input of a group changed at t_n
  the members take micro-steps of 1 us with every input at its current value, the group's values exchanged
  after each, until its discrete outputs stop changing (at most ``_MAX_EVENT_ITERATIONS``): the instant is
  resolved in superdense time, as FMI's event iteration and the monolithic solve do.
* **Step refinement** (:meth:`SwitchResolution._refine`). After an iterated step, if a member's switch
  indicator (an output declared by its slot contract, ``switch_indicator = true``: positive while no switch
  is due, falling through zero where one is) fell through zero, or a member's discrete outputs changed
  inside the step without a due indicator at its start, or its decisions differed between the step's
  evaluations, the group is restored to the step's start and the
  step is taken again in internal steps of ``switch_step``: one interval up to just before the crossing
  that linear interpolation of the indicator predicts, then internal steps until the switch has happened,
  then the rest of the step in one interval (refined again if it holds another switch). The switch then
  falls within one internal step of where it happens; the communication step, the controllers' clock and
  the recorded grid stay as they were. The step right after a discrete change at its start is taken in
  internal steps from the outset, doubling from the second on (1, 1, 2, 4, 8 ms ...): the transient a
  shift sets off is fastest at its start, and a switch it causes a few milliseconds later (a clutch
  breaking away 2 ms after the upshift, as the follower's on firm snow under the heaviest sled) leaves no
  trace at the step's end for an indicator to show.

Every switch a group's discrete outputs show is logged with the time it took effect (the start of the
interval in which it was taken): :attr:`SwitchResolution.switches`, which a run records in its status file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from time import perf_counter_ns
from typing import TYPE_CHECKING, Any

from .coupling import CouplingGroup

_EVENT_STEP = 1e-6  # s: the micro-step that takes an iterated group's discrete decisions at one instant
_MAX_EVENT_ITERATIONS = 4  # micro-steps at one instant until the group's discrete outputs settle
_MAX_REFINEMENTS = 3  # nested refinements of one communication step (a break-away, then the slip arming)


@dataclass(frozen=True)
class Switch:
    """A discrete output of a group member that changed: ``time`` is where the change took effect [s], and
    ``within`` the length of the interval whose start took it [s]: the switch lies inside (time, time +
    within], the resolution of its time."""

    time: float
    variable: str  # "<instance>.<variable>"
    before: Any
    after: Any
    within: float

    def as_dict(self) -> dict[str, Any]:
        return {
            "time": self.time,
            "variable": self.variable,
            "from": self.before,
            "to": self.after,
            "within": self.within,
        }


class SwitchResolution:
    """Mixin of the iterated masters: event iteration and step refinement (see the module docstring).

    The host provides ``_advance_group``, ``_restore``, ``_exchange``, ``_set_held``, ``_step`` and
    ``counters``; ``switch_step`` is the internal step of a refinement [s] (0: no refinement).
    """

    switch_step: float
    switches: list[Switch]

    if TYPE_CHECKING:  # the host's (iterative.JacobiIterative and its base); not defined here, so the MRO
        # finds the host's own
        counters: Any

        def _advance_group(self, *args: Any) -> None: ...
        def _restore(self, g: CouplingGroup, states: list, t: float) -> None: ...
        def _exchange(self, ops: tuple, t: float, n: int) -> None: ...
        def _set_held(self, g: CouplingGroup, hold: list, t: float) -> None: ...
        def _step(self, op: Any, t: float, h: float, no_set_prior: int = 1) -> None: ...

    def _settle(self, g: CouplingGroup, n: int, start: float, h: float) -> tuple[float, float]:
        """Event iteration at ``start``; returns the interval left, (start, h), after the micro-steps."""
        eps = min(_EVENT_STEP, 1e-3 * h)
        for _ in range(_MAX_EVENT_ITERATIONS):
            before = g.discrete_values()
            self._set_held(g, g.values(), start)
            for op in g.steps:
                self._step(op, start, eps, 0)
            self.counters.event_steps += 1
            t0 = perf_counter_ns()
            self._exchange(g.exchange, start + eps, n)
            self.counters.exchange_ns += perf_counter_ns() - t0
            after = g.discrete_values()
            # A decision changes outputs at once (a shift makes the locked engine's speed jump to the new
            # ratio, and its torque with it), and the decisions that depend on those (the clutch's eq. 47
            # torque against its capacity right after the shift) must see them before the states move.
            self._log_switches(g, start, eps, before, after)
            start, h = start + eps, h - eps
            if after == before:
                break
        return start, h

    def _log_switches(self, g: CouplingGroup, t: float, h: float, before: list, after: list) -> None:
        for name, kind, a, b in zip(g.discrete_names, g.discrete_kinds, before, after, strict=True):
            if a != b:
                self.switches.append(
                    Switch(t, name, bool(a), bool(b), h) if kind == "Boolean" else Switch(t, name, a, b, h)
                )

    def _switch_inside(self, g: CouplingGroup, ind0: list[float], out0: list) -> bool:
        """After an accepted interval: does it hold a switch it did not resolve?"""
        ind1 = g.indicator_values()
        for a, b in zip(ind0, ind1, strict=True):  # a loop: any() over a generator costs more for one or two
            if a > 0.0 >= b:
                return True
        # a decision that differed between the evaluations (a switch under one guess of the end values
        # and not under the next: its condition is met inside the interval), or a switch the FMU took in
        # the interval that no indicator had due at its start
        return g.flips > 0 or (g.discrete_values() != out0 and not any(a <= 0.0 for a in ind0))

    def _refine(
        self, g: CouplingGroup, n: int, states: list, start: float, h: float, t1: float, ind0: list[float], scale
    ) -> None:
        """Take the interval (start, start + h) again in internal steps of about ``switch_step``."""
        ind1 = g.indicator_values()
        self._restore(g, states, start)
        t0 = perf_counter_ns()
        self._exchange(g.exchange, start, n)  # every value of the group back at the interval's start
        self.counters.exchange_ns += perf_counter_ns() - t0
        crossing = [a / (a - b) for a, b in zip(ind0, ind1, strict=True) if a > 0.0 >= b]
        self._internal_steps(g, n, start, h, t1, scale, min(crossing) if crossing else 0.0, grow=False)

    def _internal_steps(
        self, g: CouplingGroup, n: int, start: float, h: float, t1: float, scale, before: float, *, grow: bool
    ) -> None:
        """The interval (start, start + h) from the group's values at its start, in internal steps of about
        ``switch_step``, until a switch has happened, then the rest in one interval (refined again if it
        holds another switch). ``before``: the fraction of the interval a switch is predicted after (up to
        one internal step before it is one interval). ``grow``: the internal steps double from the second
        on (after a discrete change at ``start``, whose fast transient is near its start)."""
        self.counters.refined_steps += 1
        m = max(2, math.ceil(h / self.switch_step - 1e-9))
        hf = h / m
        # a slowly varying indicator is near linear over one step: the internal steps start right before
        # the crossing it predicts
        k = max(0, int(before * m) - 1)
        out0 = seen = g.discrete_values()  # seen: the discrete outputs at the start of the last interval

        def interval(a: float, length: float, refine: bool) -> None:
            # an interval short enough to hold its start values (no predictor), with event iteration
            # first when the last interval ended in a switch
            nonlocal seen
            if g.micro and g.discrete_values() != seen:
                a, length = self._settle(g, n, a, length)
            seen = g.discrete_values()
            y = g.values()
            self._advance_group(g, n, a, a, length, t1, y, y, scale, False, 0, refine)

        # an interval longer than an internal step is refined in turn if it holds a switch after all (a
        # crossing the interpolation did not predict; a switch inside a grown step): nested refinements
        # work on ever shorter intervals, down to one internal step
        if k:
            interval(start, k * hf, k > 1)
        size = 1
        while k < m:
            length = min(size, m - k)
            interval(start + k * hf, length * hf, length > 1)
            k += length
            if g.discrete_values() != out0:
                break
            if grow and k >= 2:
                size *= 2
        if k < m:
            g.refinements += 1
            interval(start + k * hf, (m - k) * hf, g.refinements < _MAX_REFINEMENTS)
