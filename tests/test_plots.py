"""The results file: its rows as written, the figures' reader, line thinning (observers.py, plots.py)."""

from __future__ import annotations

import csv
import io
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from orchestrator.observers import csv_line
from orchestrator.plots import read_results, thinned


def test_chosen_columns_are_the_full_reads_columns(tmp_path):
    path = tmp_path / "results.csv"
    rng = np.random.default_rng(3)
    data = rng.normal(size=(50, 4))
    lines = ["time,a.body.x,a.body.y,b.other"] + [",".join(repr(float(v)) for v in row) for row in data]
    path.write_text("\n".join(lines) + "\n# run stopped at t = 1 s (step 50): because\n", encoding="utf-8")
    full = read_results(path)
    some = read_results(path, lambda header: [n for n in header if n.startswith("a.")])
    assert list(some) == ["time", "a.body.x", "a.body.y"] and list(full) == ["time", "a.body.x", "a.body.y", "b.other"]
    for name, values in some.items():
        np.testing.assert_array_equal(values, full[name])
    np.testing.assert_array_equal(full["b.other"], data[:, 3])
    # a non-number in a column nobody draws does not stop the figures; in a drawn one it is named with its line
    path.write_text(path.read_text().replace(repr(float(data[7, 3])), "oops", 1), encoding="utf-8")
    assert len(read_results(path, lambda header: ["a.body.x"])["time"]) == 50
    with pytest.raises(Exception, match="line 9: 'oops' is not a number"):
        read_results(path)


def _thinned_by_loop(x: np.ndarray, y: np.ndarray, buckets: int) -> tuple[np.ndarray, np.ndarray]:
    """The thinning written as a loop over the buckets (what plots.thinned computes with arrays)."""
    if len(x) <= 4 * buckets:
        return x, y
    edges = np.linspace(0, len(x), buckets + 1).astype(int)
    picks: list[int] = []
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        seg = y[a:b]
        picks += sorted({a, b - 1, a + int(np.argmin(seg)), a + int(np.argmax(seg))})
    i = np.asarray(picks)
    return x[i], y[i]


@settings(max_examples=80, deadline=None)
@given(
    st.lists(
        st.one_of(st.floats(-1e6, 1e6, allow_nan=False), st.sampled_from([0.0, 1.0, np.inf, -np.inf, np.nan])),
        min_size=1,
        max_size=3000,
    ),
    st.integers(min_value=1, max_value=200),
)
def test_thinning_picks_the_points_the_bucket_loop_picks(values, buckets):
    """Ties (a flat stretch), infinities and NaN included: the same points, in the same order."""
    y = np.asarray(values)
    x = np.arange(len(y)) * 0.02
    tx, ty = thinned(x, y, buckets)
    ex, ey = _thinned_by_loop(x, y, buckets)
    assert tx.tobytes() == ex.tobytes() and ty.tobytes() == ey.tobytes()


@pytest.mark.parametrize("n", [2401, 3001, 3599, 30001])
def test_thinning_a_runs_line_as_the_bucket_loop_does(n):
    """The figures' case, 600 buckets of a few points each (unequal by one), positive and signed lines,
    a flat one and one with a NaN."""
    rng = np.random.default_rng(n)
    x = np.arange(n) * 0.02
    for y in (
        rng.uniform(1.0, 2.0, n),
        rng.normal(size=n),
        np.full(n, 3.0),
        np.where(np.arange(n) == n // 3, np.nan, x),
    ):
        tx, ty = thinned(x, y, 600)
        ex, ey = _thinned_by_loop(x, y, 600)
        assert tx.tobytes() == ex.tobytes() and ty.tobytes() == ey.tobytes()


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.floats(-1e6, 1e6, allow_nan=False), min_size=1, max_size=3000),
    st.integers(min_value=1, max_value=200),
)
def test_a_thinned_line_keeps_its_ends_and_every_buckets_extremes(values, buckets):
    y = np.asarray(values)
    x = np.arange(len(y)) * 0.02
    tx, ty = thinned(x, y, buckets)
    assert len(tx) == len(ty) <= max(len(y), 4 * buckets)
    assert tx[0] == x[0] and tx[-1] == x[-1] and np.all(np.diff(tx) > 0)  # the ends, in time order
    assert ty.max() == y.max() and ty.min() == y.min()
    # every kept point is a point of the line
    np.testing.assert_array_equal(ty, y[np.searchsorted(x, tx)])
    if len(y) > 4 * buckets:  # each of the buckets keeps its own highest and lowest point
        edges = np.linspace(0, len(y), buckets + 1).astype(int)
        for a, b in zip(edges[:-1], edges[1:], strict=True):
            if b > a:
                inside = ty[(tx >= x[a]) & (tx <= x[b - 1])]
                assert inside.max() == y[a:b].max() and inside.min() == y[a:b].min()


@settings(max_examples=200, deadline=None)
@given(
    st.floats(allow_nan=True, allow_infinity=True),
    st.lists(
        st.one_of(
            st.floats(allow_nan=True, allow_infinity=True),
            st.integers(min_value=-(2**70), max_value=2**70),
            st.sampled_from([0, 1, -0.0, 5e-324, 1e308]),
            st.binary(max_size=8).map(bytes.hex),
        ),
        max_size=12,
    ),
)
def test_a_results_row_is_the_text_csv_writer_writes(t, values):
    """The recorder joins a row of numbers (and Binary values' hexadecimal digits) itself: the same text."""
    out = io.StringIO()
    csv.writer(out, lineterminator="\n").writerow([t, *values])
    assert csv_line(t, values) == out.getvalue()
    if not any(isinstance(v, str) for v in values):  # numbers only: written by repr, the same text
        assert csv_line(t, values, text=False) == out.getvalue()


_PATH_HEADER = "time,leader.body.x,leader.body.y,leader.body.heading\n"


def test_values_no_axis_can_span_are_bad_input_naming_each_column(tmp_path):
    """matplotlib's limits overflow to inf beyond about 1e300 ("Axis limits cannot be NaN or Inf", once an
    internal error of ``traverse plot``): every such column is named, the others drawn as usual."""
    from components.errors import TraverseError
    from orchestrator.plots import draw_figure

    path = tmp_path / "results.csv"
    path.write_text(_PATH_HEADER + "0,1e308,1,0\n0.1,-1e308,-1e301,0\n")
    with pytest.raises(TraverseError) as caught:
        draw_figure("paths", path, tmp_path)
    assert caught.value.problems == [
        "leader.body.x reaches 1e+308, beyond what a figure's axis can span",
        "leader.body.y reaches 1e+301, beyond what a figure's axis can span",
    ]
    path.write_text(_PATH_HEADER + "0,0,1,0\n0.1,5,nan,0\n0.2,1e6,2,0\n")  # a NaN left out of the line
    assert draw_figure("paths", path, tmp_path).stat().st_size > 0


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("{bad", "not a way points file (not JSON"),
        ("[[1, 2]]", "expected an object of vehicle"),
        ('{"leader": [[1, 2], [3]], "f": 3}', "leader: expected a list of [X, Y] pairs"),
        ('{"leader": [[1, NaN]]}', "leader: expected a list of [X, Y] pairs"),
        ('{"leader": [[1, true]]}', "leader: expected a list of [X, Y] pairs"),
    ],
)
def test_a_damaged_waypoints_file_is_bad_input_naming_it(tmp_path, text, expected):
    from components.errors import TraverseError
    from orchestrator.plots import draw_figure, read_waypoints

    path = tmp_path / "results.csv"
    path.write_text(_PATH_HEADER + "0,0,0,0\n0.1,1,0,0\n")
    (tmp_path / "waypoints.json").write_text(text)
    with pytest.raises(TraverseError, match=str(tmp_path / "waypoints.json")) as caught:
        draw_figure("paths", path, tmp_path)
    assert expected in str(caught.value)
    (tmp_path / "waypoints.json").write_text('{"leader": [[1.5, 2], [3, -4.0]]}')
    assert read_waypoints(tmp_path / "waypoints.json") == {"leader": [[1.5, 2], [3, -4.0]]}
    assert draw_figure("paths", path, tmp_path).stat().st_size > 0


def test_a_column_named_twice_is_bad_input_for_the_figures_and_the_replay(tmp_path):
    """Both readers took the first of the two silently; which one a figure showed was a guess."""
    from components.errors import TraverseError
    from orchestrator.replay_csv import ResultsCsvError, read_columns

    path = tmp_path / "results.csv"
    path.write_text(_PATH_HEADER.rstrip("\n") + ",leader.body.x,a,a\n0,0,0,0,5,1,2\n")
    expected = "the column(s) leader.body.x, a named more than once"
    with pytest.raises(TraverseError, match=re.escape(expected)):
        read_results(path)
    with pytest.raises(ResultsCsvError, match=re.escape(expected)):
        read_columns(path, lambda header: ["leader.body.y"])
    path.write_text(_PATH_HEADER + "0,0,0,0\n")
    assert list(read_results(path)) == ["time", "leader.body.x", "leader.body.y", "leader.body.heading"]


def _sweep(tmp_path: Path, metric) -> Path:
    """A sweep's results table over Kp (4 values) x eta (3 values), ``metric(kp, eta)`` its metric 'm'."""
    rows = ["case_id,status,error,Kp,eta,m"]
    for i, kp in enumerate((1.0, 2.0, 3.0, 4.0)):
        for j, eta in enumerate((0.08, 0.1, 0.12)):
            rows.append(f"c{i}{j},ok,,{kp!r},{eta!r},{metric(kp, eta)!r}")
    (tmp_path / "results.csv").write_text("\n".join(rows) + "\n", encoding="utf-8")
    meta = {"name": "s", "axes": ["Kp", "eta"], "metrics": [{"name": "m"}]}
    (tmp_path / "sweep.json").write_text(json.dumps(meta), encoding="utf-8")
    return tmp_path


@pytest.mark.parametrize("moving, size", [(False, 3.0), (True, 3.0), (True, 1e-4)])
def test_a_sweep_metric_the_same_in_every_case_is_drawn_the_same(tmp_path, monkeypatch, moving, size):
    """A metric that differs between cases only by round-off (1e-12 of it) is a flat line and one colour
    of the map, not that noise stretched over the axis or the colour map; one that moves fills them, also
    when it is small (an error of 1e-4 m moving by a third of itself)."""
    import matplotlib.pyplot as plt

    from orchestrator.plot_sweep import plot_sweep

    def metric(kp, eta):
        return size * (1.0 + ((0.5 * kp - 40 * eta) / 9 if moving else 1e-12 * math.sin(7 * kp + 100 * eta)))

    work = _sweep(tmp_path, metric)
    kept = []
    monkeypatch.setattr(plt, "close", kept.append)  # the figures, to look at after they are written
    plot_sweep(work, metric="m", x="Kp", out=tmp_path / "line.png")
    plot_sweep(work, metric="m", x="Kp", y="eta", out=tmp_path / "map.png")
    line_figure, map_figure = kept
    values = np.array([metric(kp, eta) for kp in (1.0, 2.0, 3.0, 4.0) for eta in (0.08, 0.1, 0.12)])
    lo, hi = line_figure.axes[0].get_ylim()
    (image,) = map_figure.axes[0].get_images()
    c_lo, c_hi = image.get_clim()
    texts = {t.get_color() for t in map_figure.axes[0].texts}
    if moving:
        line = [max(metric(kp, eta) for eta in (0.08, 0.1, 0.12)) for kp in (1.0, 2.0, 3.0, 4.0)]
        assert (max(line) - min(line)) / (hi - lo) > 0.8
        assert (c_lo, c_hi) == (values.min(), values.max()) and texts == {"black", "white"}
    else:
        assert lo < values.min() and values.max() < hi and (values.max() - values.min()) / (hi - lo) < 1e-6
        assert 1e-3 * size <= hi - lo < 1e-2 * size  # a flat line, its value readable
        assert c_lo < values.min() and values.max() < c_hi and (values.max() - values.min()) / (c_hi - c_lo) < 1e-6
        assert texts == {"white"}
