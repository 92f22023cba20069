"""What an iterated master does to a coupling group's members around a trial evaluation: save their FMU
states, restore and free them, set the coupling inputs the guess holds. A mixin of the iterated masters
(:mod:`.iterative`, and :mod:`.refine` through them); the time each takes is counted with the master's.
"""

from __future__ import annotations

from time import perf_counter_ns
from typing import Any

from .coupling import CouplingGroup


class GroupMembers:
    """Save, restore, free and hold: the members' side of an iterated step."""

    counters: Any  # the master's (base.Counters)

    def _save(self, g: CouplingGroup, t: float) -> list:
        t0 = perf_counter_ns()
        states: list = []
        try:
            for store in g.stores:
                states.append(store.save(t))
        except BaseException:
            self._free(g, states)
            raise
        self.counters.state_ns += perf_counter_ns() - t0
        return states

    def _restore(self, g: CouplingGroup, states: list, t: float) -> None:
        t0 = perf_counter_ns()
        for store, handle in zip(g.stores, states, strict=True):
            store.restore(handle, t)
        self.counters.state_ns += perf_counter_ns() - t0

    def _free(self, g: CouplingGroup, states: list) -> None:
        t0 = perf_counter_ns()
        for store, handle in zip(g.stores, states, strict=False):
            store.free(handle)
        self.counters.state_ns += perf_counter_ns() - t0

    def _set_held(self, g: CouplingGroup, hold: list, t: float) -> None:
        """Set the group's coupling inputs to ``hold`` (the sources' values, in slot order)."""
        t0 = perf_counter_ns()
        g.run_held(hold, t)  # g.held written out (straight.compile_held)
        self.counters.exchange_ns += perf_counter_ns() - t0
