"""A supervised run's CSV rows written by the supervisor (orchestrator/row_writer.py): the same bytes as the
recorder writes itself, every row kept whichever side dies, none twice."""

from __future__ import annotations

import csv
import math
import mmap
import os
import threading
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from orchestrator.observers import csv_line
from orchestrator.row_writer import _SERIAL, RemoteRows, RowWriter, row_text

_value = st.one_of(
    st.sampled_from([0.0, -0.0, math.inf, -math.inf, math.nan, 1e-300, 5e-324]),
    st.floats(allow_nan=False),
    st.integers(-(2**31), 2**31 - 1),
)


def _pair(path):
    """The two sides over real pipes in this process: (sender, writer)."""
    rows_r, rows_w = os.pipe()
    ack_r, ack_w = os.pipe()
    os.set_blocking(rows_r, False)
    written = mmap.mmap(-1, _SERIAL.size)
    _SERIAL.pack_into(written, 0, -1)
    return RemoteRows(path, rows_w, ack_r, written), RowWriter(path, rows_r, ack_w, written)


def _rows(n: int, width: int = 3) -> list[tuple[float, list]]:
    return [(0.02 * k, [k + 0.1 * j for j in range(width)]) for k in range(n)]


@settings(max_examples=60, deadline=None)
@given(st.lists(st.lists(_value, min_size=4, max_size=4), min_size=0, max_size=20), st.sampled_from([True, False]))
def test_the_supervisors_text_is_the_recorders(tmp_path_factory, rows, text):
    """Header, rows and end as the recorder writes them in one process (csv_line, both of its modes)."""
    path = tmp_path_factory.mktemp("rw") / "results.csv"
    sender, writer = _pair(path)
    header = "time,a,b,c,d\n"
    assert sender.header(header)
    for i, values in enumerate(rows):
        assert sender.row(0.02 * i, list(values), text, i)
        if i % 7 == 3:
            writer.pump()
    sender._send(b"E", b"# the end\n", -1)
    writer.finish()
    want = header + "".join(csv_line(0.02 * i, v, text) for i, v in enumerate(rows)) + "# the end\n"
    assert path.read_text() == want


def test_rows_the_csv_module_quotes_are_written_as_it_writes_them(tmp_path):
    values = ['a "quoted", text', 1.5, "plain"]
    with open(tmp_path / "direct.csv", "w", newline="") as f:
        csv.writer(f, lineterminator="\n").writerow([0.5, *values])
    assert row_text(0.5, values, None) == (tmp_path / "direct.csv").read_text()


def test_the_end_waits_for_the_supervisors_answer(tmp_path):
    path = tmp_path / "results.csv"
    sender, writer = _pair(path)
    sender.header("time,x\n")
    sender.row(0.0, [1.0], False, 0)
    writer.pump()  # what a supervisor does while the run goes on, then the end:
    assert sender._send(b"E", b"", -1)
    writer.pump()
    assert os.read(sender.ack_fd, 1) == b"1"
    assert path.read_text() == "time,x\n0.0,1.0\n"


def test_a_supervisor_that_dies_before_answering_the_end_leaves_it_written_once(tmp_path):
    """Killed between writing the end and answering: the run sees no answer, but the count the supervisor
    published says the end is on disk, so the run does not end the file again (the recorder would write
    its marker a second time after taking over)."""
    path = tmp_path / "results.csv"
    sender, writer = _pair(path)
    sender.header("time,x\n")
    sender.row(0.0, [1.0], False, 0)
    answer, writer.ack_fd = writer.ack_fd, os.open(os.devnull, os.O_RDONLY)  # its answer cannot be written

    def supervisor():
        time.sleep(0.05)  # the run waits for the answer meanwhile
        writer.pump()  # writes the end, publishes the count, fails to answer
        os.close(answer)  # and dies: the run's read ends

    dying = threading.Thread(target=supervisor)
    dying.start()
    assert sender.end("# run interrupted by SIGTERM\n") and sender.ended and sender.broken
    dying.join()
    os.close(writer.ack_fd)
    assert path.read_text() == "time,x\n0.0,1.0\n# run interrupted by SIGTERM\n"


def test_a_supervisor_that_dies_before_writing_the_end_leaves_it_to_the_run(tmp_path):
    path = tmp_path / "results.csv"
    sender, writer = _pair(path)
    sender.header("time,x\n")
    sender.row(0.0, [1.0], False, 0)
    writer.pump()
    os.close(writer.ack_fd)  # killed before it read the end
    assert not sender.end("# run interrupted by SIGTERM\n") and not sender.ended
    f = sender.take_over()
    f.write("# run interrupted by SIGTERM\n")  # as the recorder's _finish does then
    f.close()
    assert path.read_text() == "time,x\n0.0,1.0\n# run interrupted by SIGTERM\n"


def test_a_run_that_dies_leaves_every_row_it_sent_and_no_half_frame(tmp_path):
    """The run's process killed: the supervisor writes everything in the pipe, not a frame cut short."""
    path = tmp_path / "results.csv"
    sender, writer = _pair(path)
    sender.header("time,a,b,c\n")
    for i, (t, v) in enumerate(_rows(50)):
        sender.row(t, v, False, i)
    os.write(sender.fd, b"R\xff\x00\x00\x00partial")  # the process died in the middle of a send
    os.close(sender.fd)
    writer.finish()
    lines = path.read_text().splitlines()
    assert lines[1:] == [csv_line(t, v, False).rstrip("\n") for t, v in _rows(50)]


@pytest.mark.parametrize("header", ["time,a,b,c\n", "time,schlitten_ü.a,b,c\n"])
def test_a_supervisor_that_dies_leaves_its_rows_to_the_run_none_lost_none_twice(tmp_path, header):
    """The supervisor wrote some rows, was killed in the middle of the next one (a row cut short in the
    file) and never read the rest: the run's next send fails, it takes the file over, cuts the partial row
    (counted in bytes: a column's name may not be ASCII) and writes the missing ones from what it kept,
    then goes on itself."""
    path = tmp_path / "results.csv"
    sender, writer = _pair(path)
    rows = _rows(40)
    sender.header(header)
    for i, (t, v) in enumerate(rows[:25]):
        sender.row(t, v, False, i)
        if i == 9:
            writer.pump()  # rows 0-9 written and said written
    # the supervisor dies: it had read rows 10-24 but only written 10-11 and half of 12
    with open(path, "a") as f:
        f.write(csv_line(*rows[10], False) + csv_line(*rows[11], False) + csv_line(*rows[12], False)[:7])
    os.close(writer.fd)
    os.close(writer.ack_fd)
    assert not sender.row(*rows[25], False, 25)  # EPIPE: nobody reads
    f = sender.take_over()
    for t, v in rows[26:]:
        f.write(csv_line(t, v, False))
    f.close()
    assert path.read_text(encoding="utf-8") == header + "".join(csv_line(t, v, False) for t, v in rows)


def test_a_csv_removed_under_a_dead_supervisor_is_written_again_from_its_header(tmp_path):
    path = tmp_path / "results.csv"
    sender, writer = _pair(path)
    sender.header("time,a,b,c\n")
    sender.row(*_rows(1)[0], False, 0)
    writer.pump()
    os.close(writer.fd)
    path.unlink()
    assert not sender.row(*_rows(2)[1], False, 1)
    sender.take_over().close()
    assert path.read_text() == "time,a,b,c\n" + csv_line(*_rows(2)[1], False)


def test_a_supervisor_gone_before_it_wrote_the_header_leaves_the_run_to_write_it(tmp_path):
    path = tmp_path / "results.csv"
    path.write_text("time,old\n0.0,1.0\n")  # an earlier attempt's file (a run at a finer step starts again)
    sender, writer = _pair(path)
    sender.header("time,a,b,c\n")
    sender.row(*_rows(1)[0], False, 0)
    os.close(writer.fd)
    assert not sender.row(*_rows(2)[1], False, 1)
    sender.take_over().close()
    assert path.read_text() == "time,a,b,c\n" + "".join(csv_line(t, v, False) for t, v in _rows(2))


def test_a_supervisor_that_cannot_write_leaves_the_rows_to_the_run(tmp_path):
    """A write the supervisor cannot make (a full disk; here a file it may not write) closes its pipes: the
    run's next send fails and it writes every row itself, or fails with the error itself. The run never
    hears "written" for a row that is not."""
    path = tmp_path / "results.csv"
    sender, writer = _pair(path)
    sender.header("time,a,b,c\n")
    writer.pump()
    os.close(writer._file)
    writer._file = os.open(path, os.O_RDONLY)  # its next write fails (EBADF)
    rows = _rows(5)
    for i, (t, v) in enumerate(rows[:3]):
        assert sender.row(t, v, False, i)
    writer.pump()
    assert writer.failed
    assert not sender.row(*rows[3], False, 3)  # nobody reads any more
    f = sender.take_over()
    f.write(csv_line(*rows[4], False))
    f.close()
    assert path.read_text() == "time,a,b,c\n" + "".join(csv_line(t, v, False) for t, v in rows)
