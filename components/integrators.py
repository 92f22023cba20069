"""The integrators a component model steps its continuous states with: classical RK4 and ROS2.

:class:`Integrators` is a mixin of :class:`~components.model_base.ComponentModel`: it reads the model's
``states``, ``_derivatives``, ``STIFF_STATES`` and integrator parameters.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import Any

from .errors import InputRangeError

_ROS2_GAMMA = 1.0 + 1.0 / math.sqrt(2.0)


def inverse(a: list[list[float]]) -> tuple[tuple[float, ...], ...]:
    """The inverse of the small square matrix ``a``: Gauss-Jordan elimination in place, with partial
    pivoting (row swaps, undone on the columns at the end).

    Written out rather than taken from numpy so that the FMUs need only the standard library. For the
    body's 5x5 stiff block (:func:`_inverse5`, generated) it costs about a third of numpy's 15 us (array
    conversion included), once per Jacobian: about 4,000 times in the paper's 60 s run. Agrees with LAPACK
    to a few ulps times the condition number (tests/test_models.py). Raises ZeroDivisionError for a
    singular matrix."""
    return _inverse5(a) if len(a) == 5 else gauss_jordan(a)


def _pivot(m: list[list[float]], swapped: list[int], c: int) -> None:
    """Partial pivoting for column ``c``: the first row from ``c`` on with the largest magnitude there
    swapped into row ``c`` (and in ``swapped``)."""
    n = len(m)
    p, big = c, abs(m[c][c])
    for r in range(c + 1, n):
        v = abs(m[r][c])
        if v > big:
            p, big = r, v
    if big == 0.0:
        raise ZeroDivisionError(f"singular {n}x{n} matrix (column {c})")
    if p != c:
        m[c], m[p] = m[p], m[c]
        swapped[c], swapped[p] = swapped[p], swapped[c]


def gauss_jordan(a: list[list[float]]) -> tuple[tuple[float, ...], ...]:
    """:func:`inverse` for any size, the elimination in loops."""
    n = len(a)
    m = [list(row) for row in a]
    swapped = list(range(n))
    for c in range(n):
        _pivot(m, swapped, c)
        pivot = m[c]
        scale = 1.0 / pivot[c]
        pivot[c] = 1.0  # the column becomes the inverse's: in place of the identity's column
        pivot[:] = [v * scale for v in pivot]
        for row in m:
            f = row[c]
            if row is not pivot and f != 0.0:
                row[c] = 0.0
                row[:] = [v - f * w for v, w in zip(row, pivot)]
    out = [[0.0] * n for _ in range(n)]
    for row, o in zip(m, out):
        for k, v in zip(swapped, row):
            o[k] = v
    return tuple(map(tuple, out))


def _inverse5_text() -> str:
    """The source of :func:`_inverse5`: :func:`gauss_jordan` for n = 5 written out on 25 local floats, the
    pivot search and the row swaps as branches; the same operations in the same order."""
    m = [[f"m{r}{j}" for j in range(5)] for r in range(5)]
    unpack = ", ".join("(" + ", ".join(row) + ")" for row in m)
    lines = ["def _inverse5(a):", f"    ({unpack}) = a", "    s0, s1, s2, s3, s4 = 0, 1, 2, 3, 4"]
    for c in range(5):
        lines += [f"    p = {c}", f"    big = abs({m[c][c]})"]
        for r in range(c + 1, 5):
            lines += [f"    v = abs({m[r][c]})", "    if v > big:", f"        p = {r}", "        big = v"]
        lines += ["    if big == 0.0:", f"        raise ZeroDivisionError('singular 5x5 matrix (column {c})')"]
        for r in range(c + 1, 5):
            lines += [
                f"    {'if' if r == c + 1 else 'elif'} p == {r}:",
                f"        {', '.join(m[c] + m[r])} = {', '.join(m[r] + m[c])}",
                f"        s{c}, s{r} = s{r}, s{c}",
            ]
        # the pivot row times 1 / pivot, its own entry first set to 1.0 (1.0 * scale is scale, bit for bit)
        lines += [f"    scale = 1.0 / {m[c][c]}", f"    {m[c][c]} = scale"]
        lines += [f"    {m[c][j]} = {m[c][j]} * scale" for j in range(5) if j != c]
        for r in range(5):
            if r == c:
                continue
            lines += [f"    f = {m[r][c]}", "    if f != 0.0:"]
            lines += [f"        {m[r][j]} = {m[r][j]} - f * {m[c][j]}" for j in range(5) if j != c]
            lines += [f"        {m[r][c]} = 0.0 - f * {m[c][c]}"]  # the entry set to 0.0, then reduced
    # column k of the result is column j of m where row j was swapped in from row k
    lines += ["    order = [0, 0, 0, 0, 0]", *(f"    order[s{j}] = {j}" for j in range(5))]
    lines += ["    o0, o1, o2, o3, o4 = order"]
    for r in range(5):
        lines += [f"    r{r} = ({', '.join(m[r])})"]
    rows = ", ".join(f"(r{r}[o0], r{r}[o1], r{r}[o2], r{r}[o3], r{r}[o4])" for r in range(5))
    lines += [f"    return ({rows})"]
    return "\n".join(lines) + "\n"


def _generated(text: str, filename: str) -> dict[str, Any]:
    """The functions the generated source ``text`` defines, by name."""
    namespace: dict[str, Any] = {}
    exec(compile(text, filename, "exec"), namespace)  # noqa: S102 - our own text
    return namespace


def _make_inverse5() -> Callable[[list[list[float]]], tuple[tuple[float, ...], ...]]:
    function = _generated(_inverse5_text(), "<5x5 Gauss-Jordan>")["_inverse5"]
    function.__doc__ = (
        ":func:`inverse` of a 5x5 matrix (the body's stiff block, once per Jacobian), the same operations in "
        "the same order as :func:`gauss_jordan` (so the same bits: tests/test_models.py), generated as "
        "straight-line code on local floats: no lists, no calls. About a third of the loops' cost."
    )
    return function


_inverse5 = _make_inverse5()


def _w_solve_lines(stiff: tuple[int, ...], n: int, v: list[str]) -> list[str]:
    """Lines computing k <- W^-1 k on the local floats named ``v`` (k's entries): the stiff entries become
    the stiff block's inverse times them, each other entry gets its row times those added. Each sum is
    written out as ``0.0 + a0 * b0 + ...``, the operations and their order of ``sum(map(operator.mul, row,
    b))`` on CPython 3.11 (the same bits: tests/test_models.py). Written out, the order also holds on later
    Pythons, whose ``sum()`` of floats compensates its rounding (3.12) and would give other last bits."""
    s = len(stiff)
    others = [i for i in range(n) if i not in stiff]
    stiff_sums = [" + ".join(["0.0", *(f"m{r}_{c} * {v[j]}" for c, j in enumerate(stiff))]) for r in range(s)]
    other_sums = {i: " + ".join(["0.0", *(f"o{i}_{c} * s{c}" for c in range(s))]) for i in others}
    return [
        *(f"    s{r} = {total}" for r, total in enumerate(stiff_sums)),
        *(f"    {v[i]} = {v[i]} + ({other_sums[i]})" for i in others),  # k[i] += the sum
        *(f"    {v[j]} = s{c}" for c, j in enumerate(stiff)),
    ]


@functools.cache
def ros2_stages(stiff: tuple[int, ...], n: int) -> tuple[Callable[..., None], Callable[..., None]]:
    """The two halves of a ROS2 sub-step around its second derivative evaluation, for a model of ``n``
    states whose Jacobian has the columns ``stiff``, generated once per (stiff, n) as straight-line code on
    local floats (no lists built per entry, no zip):

    - ``first(k1, coefficients, x, dt, xt)``: k1 <- W^-1 k1, then xt <- x + dt k1;
    - ``second(k1, k2, coefficients, x, dt)``: k2 <- W^-1 (k2 - 2 k1), then x <- x + dt (3/2 k1 + 1/2 k2).

    ``coefficients`` are the stiff block's inverse row by row, then for each other state in order its row
    of the Jacobian's columns (gamma dt df_i/dx_j). Each entry is the same expression as the loops' (the
    same bits: tests/test_models.py)."""
    s = len(stiff)
    others = [i for i in range(n) if i not in stiff]
    names = [f"m{r}_{c}" for r in range(s) for c in range(s)] + [f"o{i}_{c}" for i in others for c in range(s)]
    unpack = [f"    ({', '.join(names)},) = coefficients"] if s else []
    a = [f"a{i}" for i in range(n)]
    b = [f"b{i}" for i in range(n)]
    x = [f"x{i}" for i in range(n)]

    def listed(names: list[str]) -> str:
        return "[" + ", ".join(names) + "]"

    def unpacked(names: list[str], source: str) -> str:
        return f"    ({', '.join(names)},) = {source}"

    lines = [
        "def first(k1, coefficients, x, dt, xt):",
        *unpack,
        unpacked(a, "k1"),
        *_w_solve_lines(stiff, n, a),
        f"    k1[:] = {listed(a)}",
        unpacked(x, "x"),
        f"    xt[:] = {listed([f'x{i} + dt * a{i}' for i in range(n)])}",
        "def second(k1, k2, coefficients, x, dt):",
        *unpack,
        unpacked(a, "k1"),
        unpacked(b, "k2"),
        *(f"    b{i} = b{i} - 2.0 * a{i}" for i in range(n)),
        *_w_solve_lines(stiff, n, b),
        f"    k2[:] = {listed(b)}",
        unpacked(x, "x"),
        f"    x[:] = {listed([f'x{i} + dt * (1.5 * a{i} + 0.5 * b{i})' for i in range(n)])}",
    ]
    namespace = _generated("\n".join(lines) + "\n", f"<ROS2 stages {(stiff, n)}>")
    return namespace["first"], namespace["second"]


class Integrators:
    """RK4 sub-steps, or the ROS2 W-method for models that name their stiff states."""

    # provided by the model (ComponentModel) this is mixed into
    N_STATES: int
    STIFF_STATES: tuple[int, ...]
    INPUTS: tuple
    JACOBIAN_OF_INPUTS: bool
    model_name: str
    states: list[float]
    time: float
    max_step: float
    jacobian_interval: float
    _derivatives: Callable[[list[float], list[float]], None]  # declared by the model (annotation only)
    _ros2: bool
    _xt: list[float]
    _k1: list[float]
    _k2: list[float]
    _k3: list[float]
    _k4: list[float]
    # ROS2 memory: (key, cols, minv), (time, gdt, cols, minv, inputs), (cols, rows of the other states)
    _w_memo: Any
    _jacobian: Any
    _rows_for: Any

    def integrate(self, h: float) -> None:
        """``self.states`` over h in ceil(h / max_step) equal sub-steps, inputs held (RK4 or ROS2)."""
        n = self.N_STATES
        if n == 0 or h == 0.0:
            return
        m = max(1, math.ceil(h / self.max_step - 1e-9))
        dt = h / m
        if self._ros2:
            self._integrate_ros2(m, dt)
            return
        x, xt, k1, k2, k3, k4 = self.states, self._xt, self._k1, self._k2, self._k3, self._k4
        f = self._derivatives
        r = range(n)
        for _ in range(m):
            f(x, k1)
            for i in r:
                xt[i] = x[i] + 0.5 * dt * k1[i]
            f(xt, k2)
            for i in r:
                xt[i] = x[i] + 0.5 * dt * k2[i]
            f(xt, k3)
            for i in r:
                xt[i] = x[i] + dt * k3[i]
            f(xt, k4)
            for i in r:
                x[i] += dt / 6.0 * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i])
        self._check_finite()

    def _first_stage(self, x, dx) -> None:
        """The derivatives at the state a step starts from, into ``dx``: ``_derivatives``. A model may keep
        what does not depend on its inputs there (the body): a master iterating a communication step
        restores the state and takes the step again with other inputs."""
        self._derivatives(x, dx)

    def _check_finite(self) -> None:
        if math.isfinite(sum(self.states)):  # one sum: finite unless a state is not (or all overflow)
            return
        for i, v in enumerate(self.states):
            if not math.isfinite(v):
                raise InputRangeError(f"{self.model_name}: state {i} became {v} (diverged)")

    def _ros2_matrices(self, x, gdt: float, f0, work, inputs) -> tuple[Any, Any]:
        """gamma dt J in the stiff columns (forward differences of the derivatives about ``x``, whose
        derivatives are ``f0``) and the inverse of the stiff block of W; remembered for the last ``x``:
        a master iterating a step restores the state and steps again from the same point."""
        key = (gdt, tuple(x), inputs)
        if self._w_memo is not None and self._w_memo[0] == key:
            return self._w_memo[1], self._w_memo[2]
        columns = self._stiff_columns(x, gdt, list(f0), work)
        stiff = self.STIFF_STATES
        minv = inverse(
            [[(1.0 if r == c else 0.0) - columns[c][i] for c in range(len(stiff))] for r, i in enumerate(stiff)]
        )
        cols = tuple(columns)
        self._w_memo = (key, cols, minv)
        return cols, minv

    def _stiff_columns(self, x, gdt: float, f0, work) -> list[tuple[float, ...]]:
        """``columns[c][i]`` = gamma dt df_i/dx_j for j = STIFF_STATES[c]: forward differences of the
        derivatives about ``x`` (left as it was), whose derivatives are ``f0``; ``work`` is scratch. A model
        may override this with a cheaper evaluation of the same differences (the body: bit for bit)."""
        columns = []
        for j in self.STIFF_STATES:
            d = 1e-7 * (1.0 + abs(x[j]))
            xj = x[j]
            x[j] = xj + d
            self._derivatives(x, work)
            x[j] = xj
            s = gdt / d
            columns.append(tuple([(a - b) * s for a, b in zip(work, f0)]))
        return columns

    def _integrate_ros2(self, m: int, dt: float) -> None:
        """m sub-steps of ROS2 (Verwer, Spee, Blom, Hundsdorfer 1999, SIAM J. Sci. Comput. 20):

            W k1 = f(x_n),  W k2 = f(x_n + dt k1) - 2 k1,  x_n+1 = x_n + dt (3/2 k1 + 1/2 k2),
            W = I - gamma dt J,  gamma = 1 + 1/sqrt(2).

        It is of order 2 for any W (a W-method), and L-stable where J is the exact Jacobian. J here is
        df/dx in the columns of the stiff states only (``STIFF_STATES``: the states the stiff modes live
        on and those coupled to them strongly), by forward differences, kept for
        ``integrator.jacobian_interval`` of simulated time: a few derivative evaluations per Jacobian, a
        small dense solve for the stiff states and a substitution for the others. The columns must cover the stiff
        coupling both ways: with the drivers' own rows only, the stiff error term drops the order to 1.
        Without stiff states it is Heun's method.
        """
        x, xt, k1, k2 = self.states, self._xt, self._k1, self._k2
        f = self._derivatives
        stiff = self.STIFF_STATES
        gdt = _ROS2_GAMMA * dt
        self._first_stage(x, k1)
        # W is kept for jacobian_interval of simulated time (a W-method stays of order 2 with any W; the
        # stiff modes change with the slips, slowly), so communication steps do not pay for a Jacobian
        # each. It is part of the model's state: a restored state steps again with the same W.
        inputs = tuple(getattr(self, v.name) for v in self.INPUTS) if self.JACOBIAN_OF_INPUTS else ()
        jac = self._jacobian
        # The step is compared exactly. A master's integer clock gives it as t(n+1) - t(n), which differs in
        # its last bits from step to step, so in practice the Jacobian is evaluated again at most steps:
        # compared to a relative 1e-9 the paper's run is 10 % faster with the same errors, but the error
        # estimate on the slipping regimes gets worse (README, where the "twice as fast" issue stands).
        if (
            jac is None
            or jac[1] != gdt
            or self.time - jac[0] >= self.jacobian_interval * (1.0 - 1e-9)
            or tuple(jac[4]) != inputs
        ):
            cols, minv = self._ros2_matrices(x, gdt, k1, k2, inputs)
            self._jacobian = jac = (self.time, gdt, cols, minv, inputs)
        cols, minv = jac[2], jac[3]
        if self._rows_for is None or self._rows_for[0] is not cols:  # once per Jacobian, not per step
            others = [i for i in range(self.N_STATES) if i not in stiff]
            coefficients = (*(v for row in minv for v in row), *(col[i] for i in others for col in cols))
            self._rows_for = (cols, coefficients, ros2_stages(tuple(stiff), self.N_STATES))
        _, coefficients, (first, second) = self._rows_for

        for step in range(m):
            if step:
                f(x, k1)
            first(k1, coefficients, x, dt, xt)  # k1 <- W^-1 k1, xt <- x + dt k1
            f(xt, k2)
            second(k1, k2, coefficients, x, dt)  # k2 <- W^-1 (k2 - 2 k1), x <- x + dt (3/2 k1 + 1/2 k2)
        self._check_finite()
