"""The fixed-step masters: Jacobi and Gauss-Seidel, with zero-order or mid-step held inputs."""

from __future__ import annotations

from .base import Algorithm
from .graph import gauss_seidel_order
from .hold import HoldStrategy, MidStepHold
from .plan import Exchange, Step


class Jacobi(Algorithm):
    """Every due component steps from the values exchanged at t_n (in parallel, in principle)."""

    name = "jacobi"

    def _plan_step(self, due):
        return [Step(n) for n, d in zip(self.names, due, strict=True) if d]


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
        b = self.buffers
        plan: list[Step | Exchange] = []
        advanced: set[str] = set()  # stepped in this sweep, now at t_{n+1}
        reread: set[str] = set()  # of those, already read again in this sweep
        for name in self.order:
            i = b.index[name]
            if not due[i]:
                continue
            refresh = b.refresh((name,), advanced, reread)
            if refresh is not None:
                plan.append(refresh)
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
    other step multiples) keep the zero-order hold (:class:`MidStepHold`).
    """

    name = "jacobi-extrapolated"

    def _hold_strategy(self) -> HoldStrategy:
        return MidStepHold()


class GaussSeidelExtrapolated(GaussSeidel):
    """Gauss-Seidel with mid-step held inputs: an input of :func:`extrapolated_connections` whose source
    has already stepped in the sweep is held at (y_n + y_n+1) / 2 (interpolated), any other at
    y_n + (y_n - y_n-1) / 2 (extrapolated, as in :class:`JacobiExtrapolated`).

    The interpolation is second order only where the stepped source's new value does not depend on
    components still to step: a source publishing an output through direct feedthrough from such a
    component's value of t_n (a spring-damper between two masses) leaves an O(h) error in y_n+1, and the
    scheme stays first order, as plain Gauss-Seidel is."""

    name = "gauss-seidel-extrapolated"

    def _hold_strategy(self) -> HoldStrategy:
        return MidStepHold()
