"""``traverse run``'s simulation in a process of its own, so that a crash or a hang inside an FMU still
leaves marked results.

An FMU's native code runs inside the process that steps it: a segfault there kills that process before
any Python code can mark the CSV, and an endless loop inside ``fmi2DoStep`` never returns to the
interpreter, where the signal handlers and the wall-time limit are checked. So :func:`run_supervised`
forks the validated experiment into a child process (its own process group: the terminal's Ctrl-C
reaches only this supervisor) and waits for it:

* the child runs the command's work under the same error boundary as the command line
  (:func:`orchestrator.boundary.guarded`); its stdout and stderr come back through a pipe and are written
  here (so the progress bar, messages and logging look as they do in one process); at every communication
  point it publishes the step and time reached (:class:`orchestrator.interrupt.StopOnRequest`) into
  shared memory;
* the CSV's rows come back through a pipe of their own and are written here (:mod:`orchestrator.row_writer`:
  their text is a few per cent of the child's work, and this process is idle), in batches every ``_POLL``
  seconds, each run's CSV closed before the child goes on;
* a signal received here is passed on to the child, which stops at its next communication point; if it
  does not within ``GRACE`` seconds (a call that does not return), or on a second Ctrl-C, it is killed,
  with its process group (the error estimate's companion run, :mod:`orchestrator.companion`);
* a supervisor that is killed leaves a child that notices at its next communication point and stops
  there, its results marked (as interrupted by SIGHUP); a child that does not reach one within ``GRACE``
  seconds of the supervisor's death (hung inside an FMU call, where nobody is left to kill it) marks its
  results itself from a watchdog thread (ctypes releases the interpreter lock during the call) and exits;
* ``--timeout``: the child stops itself at the first communication point past the limit; one still
  inside a call ``GRACE`` seconds later is killed;
* when the child dies (a signal: SIGSEGV, SIGABRT, SIGKILL, the kill above), the CSV gets the marker
  after its last row and its status file (written ``running`` at set-up) says where and why, through
  :func:`orchestrator.observers.mark_abandoned`; the exit code is 1 (130 / 143 for a signal that stopped
  it); the child's temporary folders (its FMU extractions) are removed.

Where ``os.fork`` is missing (Windows), or with ``traverse run --in-process`` (debuggers, profilers), the
work runs in this process: everything above holds except surviving a crash or a hang.
"""

from __future__ import annotations

import logging
import mmap
import os
import shutil
import signal
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from multiprocessing.connection import Connection, Pipe
from pathlib import Path

from components.errors import SimulationError

from .boundary import guarded
from .exit_codes import (
    EXIT_BAD_INPUT,
    EXIT_FAILED,
    EXIT_INTERNAL,
    EXIT_OK,
    EXIT_SIGINT,
    EXIT_SIGPIPE,
    EXIT_SIGTERM,
)
from .interrupt import PROGRESS, STOP_REQUEST, RunInterrupted, RunTimedOut
from .observers import mark_abandoned
from .row_writer import RowPipe, RowWriter, install, take_over_if_sent

GRACE = 3.0  # seconds a stopped child gets to reach its next communication point before it is killed
_POLL = 0.05
_LOG = logging.getLogger("traverse.supervise")

CAN_SUPERVISE = hasattr(os, "fork")


class _Forwarded:
    """The child's sys.stdout / sys.stderr: text sent to the supervisor, which writes it to its own."""

    def __init__(self, conn: Connection, tag: str, like: object):
        self._conn, self._tag = conn, tag
        self._tty = bool(getattr(like, "isatty", lambda: False)())
        self.encoding = getattr(like, "encoding", None) or "utf-8"
        self.errors = getattr(like, "errors", None) or "strict"

    def isatty(self) -> bool:
        return self._tty

    def writable(self) -> bool:
        return True

    def write(self, text: str) -> int:
        if text:
            self._conn.send((self._tag, text))
        return len(text)

    def flush(self) -> None:
        pass


_ORPHAN_POLL = 0.5  # seconds between the watchdog's looks at its parent


def _orphan_watch(supervisor: int, csv_path: Path, progress: mmap.mmap) -> None:
    """The child's watchdog thread: once the supervisor died, give the run ``GRACE`` seconds to stop at its
    next communication point (which ends this process); a run still marked running then is hung inside a
    call: mark its results at the last point reached, and exit."""
    while os.getppid() == supervisor:
        time.sleep(_ORPHAN_POLL)
    time.sleep(GRACE)
    n, t = PROGRESS.unpack_from(progress, 0)
    reason = (
        f"the supervising process died and the simulation did not reach its next communication point within "
        f"{GRACE:g} s (a call into an FMU that does not return?)"
    )
    take_over_if_sent(csv_path)  # the rows the supervisor had not written yet, into the file first
    if mark_abandoned(csv_path, n, t if n >= 0 else None, reason, "SIGHUP") is not None:
        os._exit(EXIT_FAILED)  # still running: hung (a run that has ended, drawing its plots, goes on)


def _child(
    work: Callable[[], int],
    name: str,
    debug: bool,
    conn: Connection,
    progress: mmap.mmap,
    tmp: str,
    csv_path: Path,
    rows: RowPipe,
) -> int:
    install(rows.sender())  # the CSV's rows go to the supervisor, which writes them (row_writer.py)
    try:
        os.setpgid(0, 0)  # the terminal's Ctrl-C goes to the supervisor only; it passes it on once
    except OSError:
        pass
    STOP_REQUEST.supervisor = os.getppid()  # if it dies, the run stops at its next point (as on SIGHUP)
    threading.Thread(
        target=_orphan_watch, args=(STOP_REQUEST.supervisor, csv_path, progress), name="orphan-watch", daemon=True
    ).start()
    tempfile.tempdir = tmp  # FMU extractions go where the supervisor removes them, whatever happens here
    old = {"out": sys.stdout, "err": sys.stderr}
    sys.stdout = _Forwarded(conn, "out", old["out"])
    sys.stderr = _Forwarded(conn, "err", old["err"])
    for handler in logging.getLogger().handlers:  # logging's stream handlers wrote to the old streams
        if isinstance(handler, logging.StreamHandler):
            for tag, stream in old.items():
                if handler.stream is stream:
                    handler.setStream(sys.stdout if tag == "out" else sys.stderr)
    STOP_REQUEST.progress = memoryview(progress)
    return guarded(name, work, debug=debug)


def run_supervised(
    work: Callable[[], int],
    *,
    csv_path: Path,
    name: str,
    debug: bool = False,
    timeout: float | None = None,
    started: Callable[[int], None] | None = None,
) -> int:
    """Run ``work()`` (which returns an exit code, or raises what :func:`guarded` turns into one) in a
    child process and return its exit code; ``started(pid)`` is told the child's process id (to share the
    output directory's lock with it). See the module docstring."""
    progress = mmap.mmap(-1, PROGRESS.size)  # anonymous and shared with the child
    PROGRESS.pack_into(progress, 0, -1, float("nan"))
    tmp = tempfile.mkdtemp(prefix="traverse_run_")
    reader, writer = Pipe(duplex=False)
    rows = RowPipe(csv_path)
    sys.stdout.flush()
    sys.stderr.flush()
    pid = os.fork()
    if pid == 0:  # the child: never returns into the caller's code
        code = EXIT_FAILED
        try:
            reader.close()
            code = _child(work, name, debug, writer, progress, tmp, csv_path, rows)
        finally:
            try:
                sys.stdout.flush()
                sys.stderr.flush()
                writer.close()
            finally:
                os._exit(code)
    writer.close()
    row_writer = rows.writer()
    try:
        if started is not None:
            started(pid)
        watch = _Watch(pid, reader, timeout, row_writer)
        status = watch.wait()
        killed_for = watch.killed_for
        n, t = PROGRESS.unpack_from(progress, 0)  # the last communication point it reached
    finally:
        row_writer.finish()  # every row the simulation sent, before any marker
        reader.close()
        progress.close()
        shutil.rmtree(tmp, ignore_errors=True)
    code = os.waitstatus_to_exitcode(status)
    if code in _CHILD_EXITS:
        return code  # the child ended on its own: its results and messages are complete
    at, step = (t, n) if n >= 0 else (None, None)
    error: SimulationError
    if isinstance(killed_for, int):  # a signal that the child did not stop for in time
        error = RunInterrupted(killed_for, at, step)
    elif killed_for == "timeout":
        error = RunTimedOut(timeout or 0.0, at, step, killed=True)
    else:
        where = (
            f"after its communication point at t = {t!r} s (step {n})"
            if n >= 0
            else "before its first communication point"
        )
        how = (
            f"died of {signal.Signals(-code).name}"
            if code < 0
            # not an exit of ours: the dynamic loader refusing a damaged library exits 127, native code may exit
            else f"exited with code {code}, not one of Traverse's,"
        )
        error = SimulationProcessDied(f"the simulation process {how} {where} (a crash inside an FMU's native code?)")
    if mark_abandoned(csv_path, n, t, str(error), getattr(error, "signal_name", None)) is None:
        _LOG.debug("%s: the run's own recorder had ended it", csv_path)
    return guarded(name, lambda: _raise(error), debug=debug)


# the exits the simulation's process takes itself (through the command line's error boundary)
_CHILD_EXITS = frozenset({EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT, EXIT_INTERNAL, EXIT_SIGINT, EXIT_SIGTERM, EXIT_SIGPIPE})


class SimulationProcessDied(SimulationError):
    """The process running the simulation died of a signal, or exited with a code that is not one of ours (a
    crash in an FMU's native code, the dynamic loader refusing a damaged library): exit 1."""


def _raise(error: Exception) -> int:
    raise error


_FIRST_NAP = 1e-3  # s: the first wait for a child that closed its pipe, doubling up to _POLL


class _Watch:
    """The supervisor's side while the child runs: its output passed on, signals and the time limit
    enforced. ``killed_for`` says why the child was killed (a signal number, "timeout"; None: it was not)."""

    def __init__(self, pid: int, reader: Connection, timeout: float | None, rows: RowWriter | None = None):
        self.pid, self.reader, self.timeout, self.rows = pid, reader, timeout, rows
        self.killed_for: int | str | None = None

    def wait(self) -> int:
        """The child's wait status, once it ended."""
        started = time.monotonic()
        forwarded: int | None = None
        kill_at: float | None = None
        reason: int | str | None = None
        open_pipe = True
        nap = _FIRST_NAP
        while True:
            try:
                if open_pipe:
                    open_pipe = _relay(self.reader, self.rows)
                else:  # the child closed its end as it exits: look again soon (it took 50 ms a run)
                    time.sleep(nap)
                    nap = min(2.0 * nap, _POLL)
                    if self.rows is not None:  # a child still running waits for its CSV's end written
                        self.rows.pump()
                done, status = os.waitpid(self.pid, os.WNOHANG)
                if done:
                    while open_pipe:
                        open_pipe = _relay(self.reader, self.rows)
                    return status
                now = time.monotonic()
                signum = STOP_REQUEST.signum
                if signum is not None and signum != forwarded:
                    os.kill(self.pid, signum)  # the child stops at its next communication point
                    forwarded, reason, kill_at = signum, signum, now + GRACE
                if self.timeout is not None and kill_at is None and now > started + self.timeout + GRACE:
                    reason, kill_at = "timeout", now  # it did not stop itself at a communication point
                if kill_at is not None and now >= kill_at:
                    self._kill(reason)
                    kill_at = float("inf")
            except KeyboardInterrupt:  # a second Ctrl-C: kill the simulation now
                self._kill(signal.SIGINT)
                kill_at = float("inf")

    def _kill(self, reason: int | str | None) -> None:
        self.killed_for = reason
        try:  # its process group (its own, see _child): an error estimate's companion run goes with it
            os.killpg(self.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):  # it died before it made the group its own
            os.kill(self.pid, signal.SIGKILL)


def _relay(reader: Connection, rows: RowWriter | None = None) -> bool:
    """Write what the child sent, its output and its CSV rows (waiting up to _POLL seconds for either);
    False once the child closed its output's pipe."""
    try:
        # The rows are written in batches, every _POLL at the latest: woken by each row, the supervisor spent
        # 0.75 ms a row of convoy_8 (twice its text) and the simulation its wake-ups
        ready = reader.poll(_POLL)
        if rows is not None:
            rows.pump()
        if ready:
            while True:
                tag, text = reader.recv()
                (sys.stdout if tag == "out" else sys.stderr).write(text)
                if not reader.poll(0):
                    break
            sys.stdout.flush()
            sys.stderr.flush()
        return True
    except KeyboardInterrupt:
        raise
    except Exception:  # noqa: BLE001 - closed (the child ends), or a message cut by a signal: stop reading
        return False
