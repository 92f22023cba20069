"""What the iterated masters keep per coupling group, and the quasi-Newton update they iterate with."""

from __future__ import annotations

import math
import operator
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from components.errors import SimulationError

from ..errors import OrchestratorError
from ..fmi import StateStore, StepCall
from ..fmi.instance import HeldMessages
from .plan import SetCall
from .straight import compile_exchange, compile_held, compile_reader, compile_residual

MAX_SPLITS = 4  # an iterated step that does not converge is halved, down to 1/2^4 of the base step


class IterationError(OrchestratorError, SimulationError):
    """The coupling iteration of a group did not converge within ``max_iterations`` evaluations.

    A SimulationError: the run stops there (the step is too large for the coupling, or a discrete
    decision inside the group flips between evaluations). ``time`` and ``step`` are those of the step's
    start; ``variable`` is the source with the largest scaled residual.
    """

    def __init__(
        self,
        group: Sequence[str],
        time: float,
        step: int,
        evaluations: int,
        residual: float,
        variable: str,
        first_residual: float = math.nan,
    ):
        self.group = tuple(group)
        self.time = time
        self.step = step
        self.evaluations = evaluations
        self.residual = residual
        self.variable = variable
        self.diverged = residual > first_residual  # grew over the iteration, rather than stalling
        how = "diverged (the residual grew)" if self.diverged else "did not converge"
        super().__init__(
            f"coupling iteration of {', '.join(self.group)} {how} in {evaluations} evaluations of "
            f"the step from t = {time!r} s (step {step}), halved down to 1/{2**MAX_SPLITS} of it: "
            f"largest scaled residual {residual:.3g} (first {first_residual:.3g}) on {variable}"
        )


def secant_coefficients(columns: Sequence[Sequence[float]], b: Sequence[float], rcond: float = 1e-12) -> list[float]:
    """The ``alpha`` that minimizes ``|sum_j alpha_j columns[j] - b|``: modified Gram-Schmidt on the
    columns and then ``b`` (as on the augmented matrix [V | b]: backward stable for least squares, Bjorck
    1967), back substitution. A column whose part orthogonal to the columns before it is at most ``rcond``
    of the longest column is dropped (its coefficient 0), as ``lstsq``'s ``rcond`` drops the singular
    values below that share of the largest; the newest secant pairs come first, so an older pair that
    repeats them is the one left out. (A cutoff relative to each column's own length kept a tiny, nearly
    converged pair beside large ones: the downshift regime's coupling at 40 ms then diverged at 26 s.)

    Written out in Python floats, not with ``numpy.linalg.lstsq``, because LAPACK's result depends in its
    last bits on the BLAS kernel the CPU selects: the coupling of a slipping tractor at the edge of
    convergence (Swedish snow at 80 ms) then converged on one machine and diverged on another. Scalar
    IEEE-754 arithmetic in a fixed order gives the same bits on every machine for a given Python.
    """
    mul = operator.mul
    q: list[list[float]] = []  # the orthonormal columns kept
    r_cols: list[list[float]] = []  # R's columns of the kept ones (the diagonal last)
    kept: list[int] = []
    floor = rcond * max(math.hypot(*v) for v in columns) if columns else 0.0
    projections: list[float] = []  # b's coefficients on q
    for j, v in enumerate([*columns, b]):  # b last: Gram-Schmidt on [V | b]
        w = v  # never changed in place: each step below makes a new list
        coefficients = []
        for qi in q:
            c = sum(map(mul, qi, w))
            coefficients.append(c)
            w = [a - c * e for a, e in zip(w, qi)]
        if j == len(columns):
            projections = coefficients
            break
        length = math.hypot(*w)
        if not length > floor:  # dependent on the columns before (or zero, or not finite)
            continue
        scale = 1.0 / length
        q.append([x * scale for x in w])
        coefficients.append(length)
        r_cols.append(coefficients)
        kept.append(j)
    solved = [0.0] * len(q)
    for i in range(len(q) - 1, -1, -1):
        t = projections[i]
        for m in range(i + 1, len(q)):
            t -= r_cols[m][i] * solved[m]
        solved[i] = t / r_cols[i][i]
    alpha = [0.0] * len(columns)
    for i, j in enumerate(kept):
        alpha[j] = solved[i]
    return alpha


class IqnIls:
    """Interface quasi-Newton with an inverse Jacobian from a least-squares model (IQN-ILS, Degroote et
    al. 2009) of one coupling group.

    Within a step, each evaluation gives the scaled guess ``us``, the sources' answer ``f`` and the
    residual ``r = f - us``; the differences of successive ``r`` and ``f`` are the secant pairs (V, W),
    newest first, together with those of the last ``reuse`` steps. The next guess is f + W alpha with
    alpha the least-squares solution of V alpha = -r; without pairs (or ``accelerate`` false) it is the
    relaxed fixed point us + relaxation r.
    """

    def __init__(self, reuse: int, accelerate: bool, relaxation: float):
        self.reuse, self.accelerate, self.relaxation = reuse, accelerate, relaxation
        self.history_v: list[list[Any]] = []  # per earlier step (newest first): its V columns
        self.history_w: list[list[Any]] = []
        self.begin()

    def forget_steps(self) -> None:
        """Drop the pairs of earlier steps (the map changed: a new gear, another clutch state)."""
        self.history_v, self.history_w = [], []

    def begin(self) -> None:
        """Start a step's iteration."""
        self.old_v = [c for cols in self.history_v for c in cols]
        self.old_w = [c for cols in self.history_w for c in cols]
        self.new_v: list[Any] = []
        self.new_w: list[Any] = []
        self.r_prev: Any = None
        self.f_prev: Any = None

    def forget(self, r_prev: Any = None, f_prev: Any = None) -> None:
        """Drop every pair (of this step and earlier ones) and continue from ``r_prev``, ``f_prev``."""
        self.new_v, self.new_w, self.old_v, self.old_w = [], [], [], []
        self.r_prev, self.f_prev = r_prev, f_prev

    def next_guess(self, us: list[float], f: list[float], r: list[float]) -> list[float]:
        if self.r_prev is not None:
            self.new_v.insert(0, [a - b for a, b in zip(r, self.r_prev)])
            self.new_w.insert(0, [a - b for a, b in zip(f, self.f_prev)])
        cols_v = (self.new_v + self.old_v)[: len(r)]
        if self.accelerate and cols_v:
            cols_w = (self.new_w + self.old_w)[: len(r)]
            alpha = secant_coefficients(cols_v, [-x for x in r])
            step = [0.0] * len(r)
            for a, w in zip(alpha, cols_w):  # W alpha, a column at a time in a fixed order
                if a:
                    step = [s + a * x for s, x in zip(step, w)]
            us_next = [a + b for a, b in zip(f, step)]
        else:
            relaxation = self.relaxation
            us_next = [a + relaxation * b for a, b in zip(us, r)]
        self.r_prev, self.f_prev = r, f
        return us_next

    def end(self) -> None:
        """The step converged: keep its pairs for the next ``reuse`` steps."""
        if self.reuse and self.new_v:
            self.history_v = ([self.new_v] + self.history_v)[: self.reuse]
            self.history_w = ([self.new_w] + self.history_w)[: self.reuse]


class ResidualScales:
    """The scales a group's residuals are measured in, per coupling source: its largest magnitude so far
    (at least 1 in SI units), and at least a hundredth of the largest among the sources with its unit (a
    source near zero, the pump torque before any steering, would otherwise read its first values as huge
    residuals). ``update`` is asked at every group step; the scales are made again only when a magnitude
    grew (a new list: the old one may still be held)."""

    __slots__ = ("nominal", "scale", "unit_sets", "unit_set_of")

    def __init__(self, same_unit: Sequence[tuple[int, ...]]):
        self.unit_sets = tuple(set(same_unit))  # the distinct sets of sources with one unit
        self.unit_set_of = tuple(self.unit_sets.index(same) for same in same_unit)  # per source: its set
        self.nominal = [1.0] * len(same_unit)
        self.scale: list[float] = []  # none yet: made at the first update

    def update(self, y: Sequence[float]) -> list[float]:
        """The scales for a step whose sources start at ``y`` (a NaN raises no magnitude)."""
        nominal = self.nominal
        grown = None  # the unit sets of the sources whose magnitude grew
        for j, v in enumerate(y):  # a loop: on Python 3.11 quicker than map with operator.gt over 12 values
            a = abs(v)
            if a > nominal[j]:
                nominal[j] = a
                if grown is None:
                    grown = {self.unit_set_of[j]}
                else:
                    grown.add(self.unit_set_of[j])
        if not self.scale:
            grown = set(range(len(self.unit_sets)))
            self.scale = [0.0] * len(nominal)
        elif grown is None:
            return self.scale
        # While the plant speeds up some magnitude grows at most steps, mostly one unit's: only its sources'
        # scales are made again, into a copy (the list handed out before may still be held).
        self.scale = scale = list(self.scale)
        for k in grown:
            same = self.unit_sets[k]
            floor = 1e-2 * max([nominal[i] for i in same])
            for i in same:
                scale[i] = max(nominal[i], floor)
        return scale


@dataclass
class CouplingGroup:
    """One iterated coupling group, compiled at setup, with what it remembers between steps."""

    names: tuple[str, ...]
    stores: tuple[StateStore, ...]  # FMU state save/restore per member
    messages: HeldMessages  # what the members log during the group's iteration (Instance.held_messages)
    steps: tuple[StepCall, ...]
    micro: bool  # every member can take a micro-step (canHandleVariableCommunicationStepSize)
    source_names: tuple[str, ...]  # the coupling sources, "<instance>.<variable>", in slot order
    sources: tuple[tuple[Any, int], ...]  # their (buffer, slot)
    same_unit: tuple[tuple[int, ...], ...]  # per source: the slots of sources with the same unit
    held: tuple[SetCall, ...]  # per member, its coupling inputs: items (j, slot, gain, offset), input j =
    # guess[slot] * gain + offset
    modes_in: tuple[tuple[Any, int], ...]  # sources of the members' Integer/Boolean inputs (gear, clutch)
    commands_in: tuple[tuple[Any, int], ...]  # sources of discrete Real inputs (throttle, steering)
    discrete_out: tuple[tuple[Any, int], ...]  # the members' Integer/Boolean outputs
    discrete_names: tuple[str, ...]  # their "<instance>.<variable>"
    discrete_kinds: tuple[str, ...]  # their kinds, "Integer" | "Boolean" (the buffers hold Booleans as ints)
    indicators: tuple[tuple[Any, int], ...]  # the members' switch indicators (Real outputs)
    exchange: tuple  # the group's exchange at t_n+1 (compiled)
    refresh: tuple  # what a Gauss-Seidel sweep refreshes before the group steps
    secant: IqnIls
    scales: ResidualScales = field(init=False)  # the residuals' scales, from the sources' magnitudes
    last: Any = None  # the sources at t_n-1 and t_n-2 (predictors)
    last2: Any = None
    last_modes: list | None = None
    last_commands: list | None = None
    last_out: list | None = None
    refinements: int = 0  # nested refinements in the current communication step
    ended: bool = False  # a member asked to end the run within the current communication step
    flips: int = 0  # discrete decisions that differed between evaluations of the last interval iterated

    # what it does at every evaluation, as generated functions (straight.py): the exchange after it, and
    # ``held`` set from a guess before it
    run_exchange: Callable[[float, int], None] = field(init=False)
    run_held: Callable[[Sequence[float], float], None] = field(init=False)
    # what it reads of its buffers several times a step, each one generated list display
    values: Callable[[], list[float]] = field(init=False)  # the coupling sources, in slot order
    residual: Callable[..., tuple] = field(init=False)  # (f, us, r) from a guess and the scales (straight.py)
    discrete_values: Callable[[], list] = field(init=False)  # the discrete outputs
    indicator_values: Callable[[], list[float]] = field(init=False)  # the switch indicators, as floats
    modes_in_values: Callable[[], list] = field(init=False)  # the sources of modes_in
    commands_in_values: Callable[[], list] = field(init=False)  # the sources of commands_in

    def __post_init__(self) -> None:
        self.scales = ResidualScales(self.same_unit)
        self.run_exchange = compile_exchange(self.exchange)
        self.run_held = compile_held(self.held)
        self.values = compile_reader(self.sources)
        self.residual = compile_residual(self.sources)
        self.discrete_values = compile_reader(self.discrete_out)
        self.indicator_values = compile_reader(self.indicators, "float")
        self.modes_in_values = compile_reader(self.modes_in)
        self.commands_in_values = compile_reader(self.commands_in)

    def restore_sources(self, y: list[float]) -> None:
        for (src, k), v in zip(self.sources, y, strict=True):
            src[k] = v


@dataclass
class SingleUnit:
    """A component stepped once per step, outside any group (a sampled controller)."""

    step: StepCall
    refresh: tuple


def largest(r: list[float]) -> tuple[float, int]:
    """The largest magnitude of ``r`` and its index, as numpy's ``abs(r).max()`` and ``argmax`` give them
    (a NaN wins: an iteration with one never counts as converged); (0.0, 0) for no residual."""
    if not r:
        return 0.0, 0
    magnitudes = list(map(abs, r))
    total = sum(magnitudes)
    if total != total:  # a NaN among them (an infinity alone sums to inf, which equals itself)
        worst = next(i for i, m in enumerate(magnitudes) if m != m)
        return math.nan, worst
    err = max(magnitudes)
    return err, magnitudes.index(err)
