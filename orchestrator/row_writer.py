"""A supervised run's CSV rows turned into text and written by the supervising process.

Why: a row's text is each value's shortest repr (about 1 us a float; 315 values a row on ``convoy_8``, a
few per cent of its step loop), and the run's process is the one that bounds a run's wall time, while the
supervisor (:mod:`orchestrator.supervise`) sits idle beside it and the error estimate's companion leaves
part of the other core free. So under supervision the run's :class:`~orchestrator.observers.CsvRecorder`
sends each row as it was read (pickled: 7 us) through a pipe, and the supervisor writes it; the text is
byte for byte what the recorder writes itself (tests/test_row_writer.py).

The guarantee that every row of a run that fails is kept holds whichever process dies:

* the run's process dies (a crash, a kill): what it sent is still in the pipe; the supervisor writes all of
  it before it marks the CSV;
* the supervisor dies: the run's process keeps every row it sent until the supervisor says it wrote it
  (a counter in shared memory, after each write); at its next send, or when its watchdog marks a hung run,
  it takes the file over: it counts the complete rows there, cuts a row the supervisor left half written,
  writes the rows that are missing and goes on writing itself.

Frames on the pipe: a kind byte, the payload's length (4 bytes) and the payload: ``H`` the header line
(the file is truncated to it: a run at a finer step writes the same CSV again), ``R`` a pickled
``(t, values, text)`` (:func:`csv_line`'s arguments; ``text`` None: a row the csv
module quotes), ``E`` the text that ends the file (possibly empty), after which the file is closed and the
supervisor answers with one byte on a second pipe: the run's process goes on (its status file, the
figures read the CSV) only once the CSV is complete.
"""

from __future__ import annotations

import collections
import csv
import io
import mmap
import os
import pickle
import struct
from collections.abc import Sequence
from pathlib import Path
from typing import Any

_FRAME = struct.Struct("<cI")
_SERIAL = struct.Struct("<q")  # the last frame the supervisor wrote (shared memory)
_F_SETPIPE_SZ = 1031  # Linux: a pipe of 1 MB holds about 300 rows of 315 values (the default 64 kB: 20)
_ENOUGH = 1 << 19  # the least pipe the run sends through: half a MB holds a batch of convoy_8 rows (about 150)


def _close_all(*fds: int) -> None:
    for fd in fds:
        try:
            os.close(fd)
        except OSError:  # closed already
            pass


def csv_line(t: float, values: Sequence[Any], text: bool = True) -> str:
    """The row ``t, *values`` as ``csv.writer(f, lineterminator="\n")`` writes it, for values that need no
    quoting (numbers, hexadecimal text). ``text=False`` promises Python numbers only (the buffers are
    ctypes arrays): their repr is their str, a third cheaper to call (315 values a row on convoy_8)."""
    if not values:
        return f"{t!r}\n"
    return f"{t!r},{','.join(map(str if text else repr, values))}\n"


def row_text(t: float, values: list, text: bool | None) -> str:
    """A row as the recorder writes it: :func:`csv_line` (``text`` its flag), or the csv module's quoting."""
    if text is not None:
        return csv_line(t, values, text)
    out = io.StringIO()
    csv.writer(out, lineterminator="\n").writerow([t, *values])
    return out.getvalue()


class RowPipe:
    """The two pipes and the shared counter, made by the supervisor before it forks the run's process."""

    def __init__(self, csv_path: Path):
        self.csv_path = Path(csv_path)
        self.rows_r, self.rows_w = os.pipe()
        self.ack_r, self.ack_w = os.pipe()
        # Rows are written in batches (supervise._POLL apart): a pipe that cannot hold a batch would stall the
        # run until the next one, so with a smaller pipe the run writes its rows itself
        self.capacity = 0
        try:
            import fcntl

            self.capacity = fcntl.fcntl(self.rows_w, _F_SETPIPE_SZ, 1 << 20)
        except (ImportError, OSError):  # another system, or a lower limit
            pass
        self.written = mmap.mmap(-1, _SERIAL.size)
        _SERIAL.pack_into(self.written, 0, -1)

    def sender(self) -> RemoteRows | None:
        """In the run's process (after the fork): its ends, the supervisor's closed; None where the pipe is
        too small (the run writes its rows itself)."""
        os.close(self.rows_r)
        os.close(self.ack_w)
        if self.capacity < _ENOUGH:
            os.close(self.rows_w)
            os.close(self.ack_r)
            return None
        return RemoteRows(self.csv_path, self.rows_w, self.ack_r, self.written)

    def writer(self) -> RowWriter:
        """In the supervisor (after the fork): its ends; the run's closed."""
        os.close(self.rows_w)
        os.close(self.ack_r)
        os.set_blocking(self.rows_r, False)
        return RowWriter(self.csv_path, self.rows_r, self.ack_w, self.written)


class RowWriter:
    """The supervisor's side: :meth:`pump` writes what has arrived, :meth:`finish` the rest once the run's
    process ended."""

    def __init__(self, csv_path: Path, rows_fd: int, ack_fd: int, written: mmap.mmap):
        self.csv_path, self.fd, self.ack_fd, self.written = csv_path, rows_fd, ack_fd, written
        self._buffer = bytearray()
        self._file: int | None = None
        self._serial = -1
        self._eof = False
        self.failed = False  # a write failed: the pipes closed, the rows left to the run's process

    def pump(self) -> None:
        """Read what the pipe holds and write its complete frames. If this process cannot write (a full
        disk), it stops reading: the run's next send fails, and it writes (or fails) itself."""
        if self.failed:
            return
        try:
            self._pump()
        except Exception:  # noqa: BLE001 - whatever it was, the rows stay with the run's process
            self.failed = True
            self._close()
            _close_all(self.fd, self.ack_fd)

    def _pump(self) -> None:
        while not self._eof:
            try:
                chunk = os.read(self.fd, 1 << 20)
            except BlockingIOError:
                break
            if not chunk:
                self._eof = True
                break
            self._buffer += chunk
        self._apply()

    def finish(self) -> None:
        """After the run's process ended: everything it sent written, the file closed (a frame it did not
        finish sending is left out: it never was a row)."""
        self.pump()
        self._close()
        if not self.failed:  # closed already if it did
            _close_all(self.fd, self.ack_fd)

    def _apply(self) -> None:
        """Write the complete frames, then say which was the last written (never one not yet on disk)."""
        buffer, pending = self._buffer, []
        at = 0
        while len(buffer) - at >= _FRAME.size:
            kind, size = _FRAME.unpack_from(buffer, at)
            if len(buffer) - at - _FRAME.size < size:
                break
            payload = bytes(buffer[at + _FRAME.size : at + _FRAME.size + size])
            at += _FRAME.size + size
            if kind == b"R":
                pending.append(row_text(*pickle.loads(payload)))
                continue
            self._write(pending)  # the rows before this frame, and said written
            pending = []
            if kind == b"H":
                self._close()
                self._file = os.open(self.csv_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            self._write([payload.decode("utf-8")])
            if kind == b"E":
                self._close()
                try:
                    os.write(self.ack_fd, b"1")
                except OSError:  # the run's process died waiting: nobody to answer
                    pass
        self._write(pending)
        del buffer[:at]

    def _write(self, texts: list[str]) -> None:
        """The frames' texts written, then the count of frames written published (the run's process forgets
        a frame only once it is on disk)."""
        if not texts:
            return
        if self._file is not None:
            data = "".join(texts).encode("utf-8")
            while data:  # one write in practice: whole rows, never one cut by this process
                data = data[os.write(self._file, data) :]
        self._serial += len(texts)
        _SERIAL.pack_into(self.written, 0, self._serial)

    def _close(self) -> None:
        if self._file is not None:
            fd, self._file = self._file, None
            _close_all(fd)


class RemoteRows:
    """The run's side: each frame kept until the supervisor wrote it. ``broken`` once the supervisor is
    gone: :meth:`take_over` then gives the recorder the file, its missing rows written."""

    def __init__(self, csv_path: Path, rows_fd: int, ack_fd: int, written: mmap.mmap):
        self.csv_path, self.fd, self.ack_fd, self.written = csv_path, rows_fd, ack_fd, written
        self.broken = False
        self.ended = False  # the file's end written and closed by the supervisor
        self._header = b""  # the current file's header line
        self._serial = -1
        self._kept: collections.deque = collections.deque()  # (serial, kind, payload, row index)

    def owns(self, path: Path) -> bool:
        return not self.broken and Path(path) == self.csv_path

    def header(self, text: str) -> bool:
        self.ended = False
        self._header = text.encode("utf-8")
        return self._send(b"H", self._header, -1)

    def row(self, t: float, values: list, text: bool | None, index: int) -> bool:
        return self._send(b"R", pickle.dumps((t, values, text), pickle.HIGHEST_PROTOCOL), index)

    def end(self, text: str) -> bool:
        """The file's last text, then wait until the supervisor closed it. False: it is gone (take over)."""
        if not self._send(b"E", text.encode("utf-8"), -1):
            return False
        return self._answered()

    def _answered(self) -> bool:
        """The supervisor's answer to the end just sent. Without one it is gone, but the end may be on disk
        all the same (it died between writing it and answering): the count it publishes after each write
        says so, and the run must not end the file a second time."""
        try:
            answered = os.read(self.ack_fd, 1)
        except OSError:
            answered = b""
        if not answered:
            self.broken = True
            if _SERIAL.unpack_from(self.written, 0)[0] < self._serial:
                return False
        self._kept.clear()
        self.ended = True
        return True

    def _send(self, kind: bytes, payload: bytes, index: int) -> bool:
        if self.broken:
            return False
        self._serial += 1
        written = _SERIAL.unpack_from(self.written, 0)[0]
        kept = self._kept
        while kept and kept[0][0] <= written:
            kept.popleft()
        kept.append((self._serial, kind, payload, index))
        data = _FRAME.pack(kind, len(payload)) + payload
        try:
            while data:
                data = data[os.write(self.fd, data) :]
        except OSError:  # EPIPE: the supervisor is gone
            self.broken = True
            return False
        return True

    def take_over(self) -> Any:
        """The supervisor is gone: the CSV as an open text file (append), holding every frame sent. From the
        last header not known written on, or else the rows after those the file has complete."""
        self.broken = True
        frames = list(self._kept)
        self._kept.clear()
        headers = [i for i, f in enumerate(frames) if f[1] == b"H"]
        if headers or not self.csv_path.exists():
            frames = frames[headers[-1] :] if headers else [(-1, b"H", self._header, -1), *frames]
            f = open(self.csv_path, "w", newline="", encoding="utf-8")
        else:
            with open(self.csv_path, "rb+") as raw:  # bytes: a column's name may not be ASCII
                data = raw.read()
                end = data.rfind(b"\n") + 1  # what follows the last newline was cut mid-row
                raw.truncate(end)
            done = sum(1 for line in data[:end].split(b"\n")[1:-1] if not line.startswith(b"#"))
            f = open(self.csv_path, "a", newline="", encoding="utf-8")
            frames = [fr for fr in frames if fr[1] != b"R" or fr[3] >= done]
        for _, kind, payload, _ in frames:
            if kind == b"R":
                f.write(row_text(*pickle.loads(payload)))
            elif kind == b"H":
                f.write(payload.decode("utf-8"))
            else:  # an end not known written: the recorder ends the file itself
                continue
        f.flush()
        return f

    def close_in_helper(self) -> None:
        """A helper forked from the run's process holds no end of these pipes."""
        _close_all(self.fd, self.ack_fd)


_SENDER: RemoteRows | None = None  # set in a supervised run's process (supervise._child)


def install(sender: RemoteRows | None) -> None:
    global _SENDER
    _SENDER = sender


def sender_for(path: Path) -> RemoteRows | None:
    """The supervisor's writer for the CSV at ``path``, if this is a supervised run's process writing it."""
    return _SENDER if _SENDER is not None and _SENDER.owns(path) else None


def forget_in_helper() -> None:
    """In a helper forked from the run's process (forked.fork_helper): no ends of the pipes, no writer."""
    global _SENDER
    if _SENDER is not None:
        _SENDER.close_in_helper()
        _SENDER = None


def take_over_if_sent(path: Path) -> None:
    """Before marking a hung run whose supervisor died (supervise._orphan_watch): the rows sent but not
    written put in the file, which is then closed."""
    sender = _SENDER
    if sender is not None and Path(path) == sender.csv_path and not sender.ended and sender._serial >= 0:
        sender.take_over().close()
