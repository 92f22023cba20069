"""The coupling iteration's least squares (orchestrator.algorithms.coupling.secant_coefficients): the same
solution as LAPACK's where the problem is well posed, the same choice where it is not, and the same bits
on every CPU.

numpy.linalg.lstsq gave results whose last bits depend on the BLAS kernel OpenBLAS selects for the CPU;
on Swedish snow at 80 ms the slipping follower's coupling sits at the edge of convergence, and a last-bit
difference decided whether it converged (it did on one machine and diverged at 3.2 s on another).
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from orchestrator.algorithms.coupling import secant_coefficients

ROOT = Path(__file__).resolve().parents[1]


def _columns(m: np.ndarray) -> list[list[float]]:
    return [m[:, j].tolist() for j in range(m.shape[1])]


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), rows=st.integers(1, 14), data=st.data())
def test_well_posed_problems_have_lapacks_solution(seed, rows, data):
    """Full column rank, moderately conditioned (as the secant pairs of a converging iteration): the
    coefficients agree with LAPACK's to the conditioning's accuracy, and the residual is as small."""
    cols = data.draw(st.integers(1, rows))
    rng = np.random.default_rng(seed)
    v = rng.standard_normal((rows, cols)) * 10.0 ** rng.uniform(-6, 3)
    b = rng.standard_normal(rows)
    cond = np.linalg.cond(v)
    if cond > 1e6:
        return
    want = np.linalg.lstsq(v, b, rcond=1e-12)[0]
    got = np.array(secant_coefficients(_columns(v), b.tolist()))
    scale = np.abs(want).max() + 1e-300
    assert np.abs(got - want).max() <= 1e-12 * cond * scale * rows
    # as small a residual, to the rounding of V alpha (an exactly solvable square system leaves ~1e-15 both ways)
    rounding = 1e-13 * (np.linalg.norm(v) * np.linalg.norm(want) + np.linalg.norm(b))
    assert np.linalg.norm(v @ got - b) <= np.linalg.norm(v @ want - b) * (1 + 1e-9) + rounding


def test_a_column_that_repeats_earlier_ones_is_left_out():
    """The newest pairs come first: an older pair that is a combination of them gets coefficient 0, and the
    fit is LAPACK's minimum (the residual of the rank-deficient problem)."""
    rng = np.random.default_rng(7)
    a, c = rng.standard_normal(12), rng.standard_normal(12)
    v = np.column_stack([a, c, 2.0 * a - 0.5 * c])
    b = rng.standard_normal(12)
    got = secant_coefficients(_columns(v), b.tolist())
    assert got[2] == 0.0
    best = np.linalg.lstsq(v, b, rcond=1e-12)[0]
    assert np.linalg.norm(v @ np.array(got) - b) == pytest.approx(np.linalg.norm(v @ best - b), rel=1e-12)


def test_a_column_below_rcond_of_the_longest_is_left_out_as_lapack_drops_its_singular_value():
    """An independent column of 1e-13 the length of the others: LAPACK's rcond of 1e-12 drops the singular
    value it brings; so does this (a cutoff relative to its own length would keep it, and a secant step
    along it is a wild one: the downshift regime diverged at 40 ms that way)."""
    rng = np.random.default_rng(3)
    big = rng.standard_normal((12, 2))
    tiny = rng.standard_normal(12) * 1e-13
    v = np.column_stack([big, tiny])
    b = rng.standard_normal(12)
    got = secant_coefficients(_columns(v), b.tolist())
    assert got[2] == 0.0
    np.testing.assert_allclose(got[:2], np.linalg.lstsq(big, b, rcond=1e-12)[0], rtol=1e-12)
    _, s, _ = np.linalg.svd(v)
    assert s[-1] < 1e-12 * s[0]  # LAPACK's own cutoff drops it too


def test_nothing_to_fit_and_columns_that_are_not_finite():
    assert secant_coefficients([], [1.0, 2.0]) == []
    assert secant_coefficients([[0.0, 0.0]], [1.0, 2.0]) == [0.0]
    got = secant_coefficients([[1.0, 0.0], [float("nan"), 1.0]], [3.0, 4.0])
    assert got[1] == 0.0 and got[0] == pytest.approx(3.0)


@pytest.mark.slow
def test_results_do_not_depend_on_the_blas_kernel_the_cpu_selects(tmp_path):
    """The same run under two of OpenBLAS's kernels that this CPU can run (the generic SSE3 one and the
    AVX2 one): byte-identical CSVs. Swedish snow at 40 ms is where the last bits once decided whether the
    coupling converged."""
    outputs = []
    for kernel in ("Prescott", "Haswell"):
        out = tmp_path / kernel
        env = {**os.environ, "OPENBLAS_CORETYPE": kernel}
        argv = ["run", "scenarios/regimes/snow_sweden.toml", "--out", str(out), "--stop", "8", "--step", "0.04"]
        argv += ["--output-interval", "0.04"]
        command = [sys.executable, "-m", "orchestrator.entry", *argv, "-q", "--no-plots", "--no-estimate"]
        subprocess.run(command, cwd=ROOT, env=env, check=True, capture_output=True)
        outputs.append((out / "results.csv").read_bytes())
    assert outputs[0] == outputs[1] and len(outputs[0]) > 10_000


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=14))
def test_the_largest_residual_is_numpys_nan_and_ties_included(r):
    """The iteration's convergence test on Python lists (orchestrator.algorithms.coupling.largest): the
    value and index numpy's abs(r).max() and argmax give, a NaN winning (an iteration with one must never
    pass for converged)."""
    from orchestrator.algorithms.coupling import largest

    err, worst = largest(r)
    if not r:
        assert (err, worst) == (0.0, 0)
        return
    a = np.abs(np.array(r, dtype=float))
    want = float(a.max())
    assert (err == want or (np.isnan(err) and np.isnan(want))) and worst == int(np.argmax(a))


@st.composite
def _units_and_steps(draw):
    n = draw(st.integers(1, 12))
    unit = draw(st.lists(st.integers(0, 3), min_size=n, max_size=n))  # each source's unit, by number
    same_unit = [tuple(i for i in range(n) if unit[i] == unit[j]) for j in range(n)]
    value = st.floats(allow_nan=True, allow_infinity=False, width=64) | st.sampled_from([0.0, -0.0, 1.0, -1.0])
    steps = draw(st.lists(st.lists(value, min_size=n, max_size=n), min_size=1, max_size=8))
    return same_unit, steps


@settings(max_examples=200, deadline=None)
@given(_units_and_steps())
def test_the_residual_scales_are_each_sources_largest_magnitude_floored_by_its_units(case):
    """ResidualScales.update over a run of steps against the definition, one source at a time: a source's
    scale is the largest of 1 and its magnitudes so far (a NaN counting as none) and a hundredth of the
    largest such of the sources with its unit; the same floats, and a new list only when one grew."""
    from orchestrator.algorithms.coupling import ResidualScales

    same_unit, steps = case
    scales = ResidualScales(same_unit)
    seen: list[list[float]] = [[1.0] for _ in same_unit]
    last = None
    for y in steps:
        before = [max(s) for s in seen]
        for j, v in enumerate(y):
            if not math.isnan(v):
                seen[j].append(abs(v))
        now = [max(s) for s in seen]
        want = [max(now[j], 1e-2 * max(now[i] for i in same)) for j, same in enumerate(same_unit)]
        got = scales.update(y)
        assert [repr(v) for v in got] == [repr(v) for v in want]
        assert (got is not last) == (last is None or now != before)
        last = got


_FINITE = st.floats(allow_nan=False, allow_infinity=False) | st.sampled_from([0.0, -0.0, 1.0, -1.0])


@settings(max_examples=300, deadline=None)
@given(_FINITE, _FINITE, _FINITE)
def test_equal_sources_convert_to_the_same_float_so_a_refresh_compares_the_sources(x, gain, offset):
    """A Gauss-Seidel refresh skips a set whose sources equal those it sent last (SetOp.current): that
    holds only if x * gain + offset of two equal sources is the same float, both zeros included, which
    an offset of -0.0 breaks (+0.0 + -0.0 is +0.0, -0.0 + -0.0 is -0.0); such a set compares the
    set is sent every time instead."""
    from types import SimpleNamespace

    from orchestrator.algorithms.plan import PlainLink, RealLink, SetOp

    y = -x if x == 0.0 else x  # every float equal to x: itself, and the other zero
    if math.copysign(1.0, offset) > 0:
        assert repr(x * gain + offset) == repr(y * gain + offset)
    batch = SimpleNamespace(instance=None, fn=None, component=None, vrs=[0, 1], n=2, values=[0.0, 0.0], call="")
    source = [x, 7]
    op = SetOp(batch, 0, (RealLink(0, source, 0, gain, offset, None),), (PlainLink(1, source, 1),))
    before = op.current()
    source[0] = y
    sent_again = op.current() != before
    converted_differ = repr(x * gain + offset) != repr(y * gain + offset)
    assert not converted_differ or sent_again  # never skipped where the set would send another float
    assert (op.reads is not None) == (math.copysign(1.0, offset) > 0)  # the sources compared wherever they can be


_finite_or_not = st.one_of(
    st.sampled_from([0.0, -0.0, 1.0, math.inf, -math.inf, math.nan]), st.floats(-1e300, 1e300, allow_nan=False)
)


@settings(max_examples=150, deadline=None)
@given(st.integers(0, 14), st.data())
def test_a_groups_generated_residual_is_the_comprehensions_it_replaced(n, data):
    """An iterated group's residual (``CouplingGroup.residual``, straight.compile_residual): f = source /
    scale, us = u / scale and r = f - us, the same floats as the three comprehensions the master ran
    (signed zeros, infinities, NaN and scales of both signs drawn), its sources read from several buffers."""
    from orchestrator.algorithms.straight import compile_residual

    buffers = [data.draw(st.lists(_finite_or_not, min_size=3, max_size=3)) for _ in range(2)]
    pairs = [(buffers[data.draw(st.integers(0, 1))], data.draw(st.integers(0, 2))) for _ in range(n)]
    u = data.draw(st.lists(_finite_or_not, min_size=n, max_size=n))
    scale = data.draw(st.lists(st.one_of(st.floats(1.0, 1e6), st.floats(-1e6, -1.0)), min_size=n, max_size=n))
    f = [a / b for a, b in zip([buffer[k] for buffer, k in pairs], scale)]
    us = [a / b for a, b in zip(u, scale)]
    r = [a - b for a, b in zip(f, us)]
    got = compile_residual(pairs)(u, scale)
    assert [[v.hex() for v in x] for x in got] == [[v.hex() for v in x] for x in (f, us, r)]
