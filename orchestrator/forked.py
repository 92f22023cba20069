"""Helper processes forked from a run: the error estimate's companion (:mod:`orchestrator.companion`) and
the figure drawers (:mod:`orchestrator.figures`). What they share is here: how a helper is forked (a pipe
back to its parent, its own code never returning into the caller's), how it keeps quiet (deaf to the
terminal's signals, since the parent decides; no output; not the run's stop request or progress record),
and how the parent kills and reaps it.
"""

from __future__ import annotations

import logging
import os
import signal
import sys
import tempfile
from collections.abc import Callable
from multiprocessing.connection import Connection, Pipe

from .interrupt import STOP_REQUEST
from .row_writer import forget_in_helper


def quiet_child(tmp: str | None = None) -> None:
    """In a helper's process: ignore SIGINT, default SIGTERM, silence stdout, stderr and logging, and put
    temporary files (FMU extractions) into ``tmp`` where given."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    STOP_REQUEST.armed = False
    STOP_REQUEST.progress = STOP_REQUEST.supervisor = None
    STOP_REQUEST.limit(None)
    devnull = open(os.devnull, "w")
    sys.stdout = sys.stderr = devnull
    logging.disable(logging.CRITICAL)
    if tmp is not None:
        tempfile.tempdir = tmp


def fork_helper(body: Callable[[Connection, int], None], *, duplex: bool = False) -> tuple[int, Connection]:
    """Fork a quiet helper that runs ``body(its end of the pipe, the parent's pid)`` and exits; returns its
    pid and the parent's end (read-only unless ``duplex``). The parent's pid is taken before the fork: by
    the time the helper asks, its parent may be gone. Whatever the helper raises, it exits without
    returning into the caller's code (the parent sees a helper without an answer)."""
    mine, theirs = Pipe(duplex=duplex)  # one-way: (reader, writer)
    sys.stdout.flush()
    sys.stderr.flush()
    parent = os.getpid()
    pid = os.fork()
    if pid == 0:
        try:
            mine.close()
            forget_in_helper()  # the run's CSV rows are its parent's to send (row_writer.py)
            body(theirs, parent)
        except BaseException:  # noqa: BLE001 - whatever it was, the parent sees a helper without an answer
            pass
        finally:
            os._exit(0)
    theirs.close()
    return pid, mine


def kill_and_reap(pid: int | None) -> None:
    """SIGKILL a helper (gone already is fine) and wait for it, so that it leaves no zombie."""
    if pid is None:
        return
    try:
        os.kill(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    reap(pid)


def reap(pid: int) -> None:
    try:
        os.waitpid(pid, 0)
    except ChildProcessError:
        pass
