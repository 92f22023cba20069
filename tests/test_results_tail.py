"""The results file read while it is written (orchestrator/results_tail.py): whatever was written, in whatever
pieces, its columns are those the plots' own reader gives for the finished file, or None (read it then)."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from components.errors import TraverseError
from orchestrator.plots import _plotted, read_results
from orchestrator.results_tail import ResultsTail

HEADER = "time,leader.body.x,leader.body.y,leader.body.heading,leader.body.speed,leader.note"

numbers = st.floats(allow_nan=True, allow_infinity=True, width=64).map(repr)
oddities = st.sampled_from(["", "#", "# run stopped at t = 1 s", "x", '"a,b"', '"two\nlines"', "1e400", "nan", " 3"])
notes = st.one_of(numbers, st.sampled_from(["a", '"a,b"', "", '"two\nlines"', '"say ""hi"""']))
good_rows = st.tuples(st.lists(numbers, min_size=5, max_size=5), notes).map(lambda p: ",".join([*p[0], p[1]]))
bad_rows = st.lists(st.one_of(numbers, oddities), min_size=4, max_size=7).map(",".join)
rows = st.one_of(*[good_rows] * 12, bad_rows, st.sampled_from(["", "#", "# stopped"]))  # mostly good
texts = st.tuples(
    st.sampled_from([HEADER, HEADER, HEADER, "# comment\n" + HEADER, "t,leader.body.x", ""]),
    st.lists(rows, max_size=12),
    st.sampled_from(["\n", "\r\n"]),
    st.sampled_from([True, True, True, False]),  # a last newline
).map(lambda p: p[2].join([p[0], *p[1]]) + (p[2] if p[3] else ""))


def _expected(path):
    try:
        return read_results(path, _plotted)
    except TraverseError:
        return None


def _same(a, b) -> bool:
    return a.keys() == b.keys() and all(
        len(a[k]) == len(b[k]) and all(x == y or (math.isnan(x) and math.isnan(y)) for x, y in zip(a[k], b[k]))
        for k in a
    )


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(text=texts, cuts=st.lists(st.integers(0, 2000), max_size=6), rewrite=st.none() | texts)
def test_the_tail_gives_the_readers_columns_or_none(tmp_path, text, cuts, rewrite):
    """Written in pieces (cut anywhere, mid-line and mid-character too), read after each piece; and maybe
    rewritten from the start (a retried run) before the last look."""
    path = tmp_path / "results.csv"
    path.unlink(missing_ok=True)
    data = text.encode("utf-8")
    tail = ResultsTail(path, _plotted)
    tail.advance()  # no file yet
    done = 0
    for cut in sorted(min(c, len(data)) for c in cuts) + [len(data)]:
        with open(path, "ab") as f:
            f.write(data[done:cut])
        done = max(done, cut)
        tail.advance()
    if rewrite is not None:
        path.write_text(rewrite, encoding="utf-8")
    got, want = tail.columns(), _expected(path)
    if got is not None:
        assert want is not None and _same(got, want)


def test_a_run_written_row_by_row_is_read_by_the_tail(tmp_path):
    """The case it exists for: a clean file, each row flushed as the run writes it."""
    path = tmp_path / "results.csv"
    tail = ResultsTail(path, _plotted)
    t = np.arange(0.0, 2.0, 0.02)
    with open(path, "w", encoding="utf-8", newline="") as f:
        f.write(HEADER + "\n")
        for k, v in enumerate(t):
            f.write(f"{float(v)!r},{float(np.sin(v))!r},{float(np.cos(v))!r},0.5,3.3,note {k}\n")
            f.flush()
            if k % 7 == 0:
                tail.advance()
    got = tail.columns()
    assert got is not None and _same(got, read_results(path, _plotted))
    assert list(got) == ["time", "leader.body.x", "leader.body.y", "leader.body.heading", "leader.body.speed"]


def test_a_rewritten_file_is_not_the_one_read(tmp_path):
    """A retried run writes the same header and rows that differ in a last digit: not read as the tail's."""
    path = tmp_path / "results.csv"
    path.write_text(HEADER + "\n0.0,1.0,2.0,0.0,3.0,a\n0.02,1.0000001,2.0,0.0,3.0,a\n", encoding="utf-8")
    tail = ResultsTail(path, _plotted)
    tail.advance()
    path.write_text(HEADER + "\n0.0,1.0,2.0,0.0,3.0,a\n0.02,1.0000002,2.0,0.0,3.0,a\n0.04,1,2,0,3,a\n")
    assert tail.columns() is None
