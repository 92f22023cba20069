"""Stopping a run cleanly on SIGINT (Ctrl-C) and SIGTERM.

pythonfmu runs an FMU's code in this interpreter, inside the FMI call: an exception raised there by a
signal handler (Python's default KeyboardInterrupt) becomes a failure of that FMU, and the run would be
reported as an FMU error. So while :func:`stop_on_signals` is active the handlers only record the signal;
the run stops at its next communication point, where :class:`StopOnSignal` (an observer) raises
:class:`RunInterrupted` outside any FMU call. The recorders then mark the CSV as interrupted and the
status file says so; the command exits 128 + the signal number (130 for SIGINT, 143 for SIGTERM). A
second SIGINT while the first is pending aborts at once (KeyboardInterrupt), for a run stuck in a call.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager

from components.errors import SimulationError

from .observers import Observer

_HANDLED = (signal.SIGINT, signal.SIGTERM)


class RunInterrupted(SimulationError):
    """The run was stopped by a signal at a communication point (``signal_name``, ``time``, ``step``)."""

    def __init__(self, signum: int, time: float | None = None, step: int | None = None):
        self.signum = signum
        self.signal_name = signal.Signals(signum).name
        self.time, self.step = time, step
        where = "" if time is None else f" at t = {time!r} s (step {step})"
        super().__init__(f"run interrupted by {self.signal_name}{where}")

    @property
    def exit_code(self) -> int:
        return 128 + self.signum


class StopRequest:
    """The signal received, if any (set by the handlers of :func:`stop_on_signals`)."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self.armed = False  # inside stop_on_signals: every run in this process must watch the request

    def check(self, time: float | None = None, step: int | None = None) -> None:
        """Raise :class:`RunInterrupted` if a signal came."""
        if self.signum is not None:
            raise RunInterrupted(self.signum, time, step)


STOP_REQUEST = _REQUEST = StopRequest()  # the process's one request: signals are process-wide


@contextmanager
def stop_on_signals() -> Iterator[StopRequest]:
    """While active, SIGINT and SIGTERM set the request instead of raising (restored on exit). Only the
    main thread can install handlers: elsewhere this does nothing (the caller's handlers stay)."""
    _REQUEST.signum = None
    if threading.current_thread() is not threading.main_thread():
        yield _REQUEST
        return

    def handler(signum, frame):
        if _REQUEST.signum == signal.SIGINT and signum == signal.SIGINT:
            raise KeyboardInterrupt  # the second Ctrl-C: abort now
        _REQUEST.signum = signum

    previous = {s: signal.signal(s, handler) for s in _HANDLED}
    _REQUEST.armed = True
    try:
        yield _REQUEST
    finally:
        _REQUEST.armed = False
        _REQUEST.signum = None  # a later run in this process (an API call) starts afresh
        for s, h in previous.items():
            signal.signal(s, h)


class StopOnSignal(Observer):
    """Stops the run at the first communication point after a signal (see :func:`stop_on_signals`)."""

    def __init__(self, request: StopRequest = _REQUEST):
        self.request = request

    def on_setup(self, run) -> None:
        self.request.check(run.start_time, 0)

    def on_step(self, n: int, t: float) -> None:
        if self.request.signum is not None:
            raise RunInterrupted(self.request.signum, t, n)
