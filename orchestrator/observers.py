"""Observers: told about a run at its set-up, after every communication point, at its end and on failure.

They record (a CSV file, arrays in memory) or report progress through a callback; none prints. An observer
reads the values the master has published at the communication point (see ``Algorithm``: a slow
component's outputs are those of its last communication point) through the reader it gets at set-up.
"""

from __future__ import annotations

import abc
import csv
import io
import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from time import perf_counter
from typing import Any

import numpy as np

from .errors import OrchestratorError
from .row_writer import csv_line, sender_for


@dataclass(frozen=True)
class RunInfo:
    """What an observer learns at set-up."""

    structure: Any  # SystemStructure
    algorithm: str
    start_time: float
    stop_time: float
    step_size: float
    n_stop: int
    output_names: tuple[str, ...]  # every output, "<instance>.<variable>"
    reader: Callable[[Sequence[str]], Callable[[], list]]  # names -> function returning their values
    output_type: Callable[[str], str]  # name -> "Real" | "Integer" | "Boolean" | "String" | "Binary"
    context: Mapping[str, Any] | None = None  # what the caller adds to the run's record (its experiment)
    # what the master found out while it ran (the switches it resolved, ...): Algorithm.diagnostics
    diagnostics: Callable[[], Mapping[str, Any]] | None = None


class Observer:
    """Base class; every method does nothing unless overridden.

    ``on_step(n, t)`` follows communication point n (n = 0 right after initialization) with t = t_n;
    ``on_end`` follows the last one; ``on_failure(n, t, error)`` is called instead when the run stops
    early, with the point at which it stopped (the step that failed starts at t_n, or the exchange at
    t_n failed), after which the error is raised to the caller. When FMUs end the run themselves (FMI
    termination), ``on_ended_by(n, t, instances)`` precedes ``on_end`` at that point: no failure.

    ``every``: a simulation calls ``on_step`` only at the points n with n % every == 0 (a recorder's
    interval: a call per point it does not record costs as much as a C FMU's call).
    """

    every = 1

    def on_setup(self, run: RunInfo) -> None:
        pass

    def on_step(self, n: int, t: float) -> None:
        pass

    def on_end(self, n: int, t: float) -> None:
        pass

    def on_ended_by(self, n: int, t: float, instances: tuple[str, ...]) -> None:
        pass

    def on_failure(self, n: int, t: float, error: BaseException) -> None:
        pass


def _interval(value) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise OrchestratorError(f"recording interval {value!r}: expected a positive integer number of base steps")
    return value


def _reason(error: BaseException) -> str:
    return " ".join(str(error).split()) or type(error).__name__


def _not_set_up() -> list:
    raise RuntimeError("a recorder reads values only between on_setup and the end of the run")


class _Recorder(Observer, abc.ABC):
    def __init__(self, variables: Sequence[str] | None, interval: int):
        self.variables = None if variables is None else list(variables)
        self.interval = _interval(interval)
        self.columns: list[str] = []
        self._read: Callable[[], list] = _not_set_up
        self._last = -1
        self.completed: bool | None = None

    @property
    def every(self) -> int:  # type: ignore[override]  # read at each run's start: the interval may change
        return self.interval

    def on_setup(self, run: RunInfo) -> None:
        self.columns = list(run.output_names if self.variables is None else self.variables)
        self._read = run.reader(self.columns)
        self._last = -1
        self.completed = None

    def on_step(self, n: int, t: float) -> None:
        if n % self.interval == 0:
            self._row(n, t)

    def on_end(self, n: int, t: float) -> None:
        if self._last != n:  # the end is recorded even off the recording interval
            self._row(n, t)
        self.completed = True

    @abc.abstractmethod
    def _row(self, n: int, t: float) -> None:
        """Record the values of step ``n`` at time ``t``."""


class CsvRecorder(_Recorder):
    """Rows ``time, <instance>.<variable>, ...`` every ``interval`` base steps (and at the end), flushed
    as written; in a supervised run's process sent to the supervisor, which writes them
    (:mod:`orchestrator.row_writer`: the same text). Booleans are written 0/1, Binary values (FMI 3.0) as
    hexadecimal digits.

    The sidecar ``<path>.status.json`` says how the run ended: ``{"completed": true, "stopped_at": t,
    ...}``; after a failure the CSV keeps every row written, then a line ``# run stopped at t = ... s (step
    n): <reason>``, and the sidecar says ``"completed": false`` with the reason. Under ``"run"`` it holds
    the run's metadata (:mod:`orchestrator.run_metadata`). It is written atomically: at set-up with
    ``"running": true`` (a process killed mid-run leaves a status that never says complete, and what
    :func:`mark_abandoned` completes), and again once the run ended.
    """

    def __init__(self, path: str | Path, variables: Sequence[str] | None = None, interval: int = 1):
        super().__init__(variables, interval)
        self.path = Path(path)
        from .run_metadata import status_path

        self.status_path = status_path(self.path)
        self._file: Any = None  # the open CSV file and its csv.writer, while the run lasts
        self._writer: Any = None
        self._remote: Any = None  # the supervisor's writer (row_writer.RemoteRows), when it writes the rows
        self.rows = 0
        self._run: dict = {}
        self._ended_by: tuple[str, ...] = ()
        self._diagnostics: Callable[[], Mapping[str, Any]] | None = None

    def on_setup(self, run: RunInfo) -> None:
        from .run_metadata import run_metadata

        super().on_setup(run)
        self._run = run_metadata(run)
        self._diagnostics = run.diagnostics
        self._bools = [i for i, c in enumerate(self.columns) if run.output_type(c) == "Boolean"]
        self._binaries = [i for i, c in enumerate(self.columns) if run.output_type(c) == "Binary"]
        # Numbers, 0/1 and hexadecimal digits never need the csv module's quoting, and joined by hand a row
        # costs three quarters of writerow (the same text: the csv module writes numbers as str() does)
        self._joined = all(run.output_type(c) != "String" for c in self.columns)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.status_path.exists():
            self.status_path.unlink()  # a sidecar from an earlier run would describe the wrong file
        header = io.StringIO()
        csv.writer(header, lineterminator="\n").writerow(["time"] + self.columns)
        # Under supervision the supervisor writes the rows (orchestrator/row_writer.py), this process sends them
        self._remote = sender_for(self.path)
        if self._remote is not None and self._remote.header(header.getvalue()):
            self._file = None
        else:
            self._remote = None
            self._file = open(self.path, "w", newline="", encoding="utf-8")
            self._file.write(header.getvalue())
            self._file.flush()
        self._writer = None if self._file is None else csv.writer(self._file, lineterminator="\n")
        self.rows = 0
        self._ended_by = ()
        self._status(
            False, -1, run.start_time, "the run has not ended: if no process runs it, it was killed", running=True
        )

    def _row(self, n: int, t: float) -> None:
        values = self._read()
        for i in self._bools:
            values[i] = int(values[i])
        for i in self._binaries:
            values[i] = values[i].hex()
        if self._remote is not None:
            if not self._remote.row(t, values, bool(self._binaries) if self._joined else None, self.rows):
                self._take_over()  # the supervisor is gone: this row and those it had not written, here
        else:
            if self._joined:
                self._file.write(csv_line(t, values, bool(self._binaries)))
            else:
                self._writer.writerow([t] + values)
            self._file.flush()
        self._last = n
        self.rows += 1

    def _take_over(self) -> None:
        """The supervisor that wrote the rows is gone: the file, with every row sent, written here on."""
        assert self._remote is not None
        self._file = self._remote.take_over()
        self._writer = csv.writer(self._file, lineterminator="\n")
        self._remote = None

    def _finish(self, text: str) -> None:
        """The file's last ``text`` (a marker, or nothing) and the file closed, by whichever process writes it."""
        if self._remote is not None:
            if self._remote.end(text):
                self._remote = None
                return
            self._take_over()
        if self._file is not None and not self._file.closed:
            self._file.write(text)
            self._file.close()

    def _status(
        self,
        completed: bool,
        n: int,
        t: float,
        reason: str | None,
        interrupted: str | None = None,
        *,
        running: bool = False,
    ) -> None:
        from .run_metadata import write_json

        status = {
            "completed": completed,
            "running": running,
            "stopped_at": t,
            "step": n,
            "rows": self.rows,
            "reason": reason,
            "interrupted": interrupted,  # the signal that stopped the run (SIGINT, SIGTERM), if one did
            "ended_by": list(self._ended_by),  # the instances that ended the run before its stop time, if any
            "csv": self.path.name,
            "run": self._run,
        }
        diagnostics = dict(self._diagnostics()) if self._diagnostics is not None else {}
        if diagnostics:  # what the master found out (iterated masters: the switches they resolved)
            status["diagnostics"] = diagnostics
        write_json(self.status_path, status)

    def on_ended_by(self, n: int, t: float, instances: tuple[str, ...]) -> None:
        self._ended_by = tuple(instances)

    def on_end(self, n: int, t: float) -> None:
        super().on_end(n, t)
        text = ""
        if self._ended_by:
            who = ", ".join(f"'{name}'" for name in self._ended_by)
            text = f"# run ended at t = {t!r} s (step {n}): instance {who} requested termination\n"
        self._finish(text)
        self._status(True, n, t, None)

    def on_failure(self, n: int, t: float, error: BaseException) -> None:
        self.completed = False
        reason = _reason(error)
        signal_name = getattr(error, "signal_name", None)  # orchestrator.interrupt.RunInterrupted
        if self._remote is not None or (self._file is not None and not self._file.closed):
            self._finish(failure_marker(n, t, reason, signal_name) + "\n")
        self._status(False, n, t, reason, signal_name)


def failure_marker(n: int, t: float, reason: str, signal_name: str | None = None) -> str:
    """The CSV's last line after a run that stopped early at communication point ``n`` (time ``t``)."""
    if signal_name:
        return f"# run interrupted by {signal_name} at t = {t!r} s (step {n})"
    if n < 0:
        return f"# run stopped before its first communication point: {reason}"
    return f"# run stopped at t = {t!r} s (step {n}): {reason}"


def mark_abandoned(csv_path: Path, n: int, t: float | None, reason: str, signal_name: str | None = None) -> dict | None:
    """End the results of a run whose process died or was killed (see :mod:`orchestrator.supervise`): the
    marker after the CSV's last row, and its status file (written with ``"running": true`` at set-up)
    saying where and why it stopped; a status file of its own if it died before setting them up. Returns the
    status written (None: the run's own recorder had ended it)."""
    from .run_metadata import status_path, write_json

    sidecar = status_path(csv_path)
    reason = " ".join(reason.split())
    if not sidecar.exists() and not csv_path.exists():
        # it died before it set up its results (loading or instantiating an FMU): still a status saying so
        fresh: dict[str, Any] = {"completed": False, "running": False, "stopped_at": None, "step": None, "rows": 0}
        fresh.update(reason=reason, interrupted=signal_name, ended_by=[], csv=csv_path.name, run=None)
        sidecar.parent.mkdir(parents=True, exist_ok=True)
        write_json(sidecar, fresh)
        return fresh
    try:
        status = json.loads(sidecar.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(status, dict) or not status.get("running"):
        return None  # the run's own recorder ended it: nothing abandoned
    with open(csv_path, "r+", encoding="utf-8", newline="") as f:
        text = f.read()
        rows = sum(1 for line in text.splitlines()[1:] if line and not line.startswith("#"))
        if text and not text.endswith("\n"):  # a row cut in the middle: the process died while writing it
            f.write("\n")
        f.write(failure_marker(n, t if t is not None else math.nan, reason, signal_name) + "\n")
    status.update(
        completed=False,
        running=False,
        stopped_at=t if n >= 0 else None,
        step=n if n >= 0 else None,
        rows=rows,
        reason=reason,
        interrupted=signal_name,
    )
    write_json(sidecar, status)
    return status


class MemoryRecorder(_Recorder):
    """The same rows in memory: ``recorder["A.y"]`` and ``recorder.time`` are numpy arrays."""

    def __init__(self, variables: Sequence[str] | None = None, interval: int = 1):
        super().__init__(variables, interval)
        self._rows: list[list] = []
        self.error: BaseException | None = None

    def on_setup(self, run: RunInfo) -> None:
        super().on_setup(run)
        self._rows = []
        self.error = None

    def _row(self, n: int, t: float) -> None:
        self._rows.append([t] + self._read())
        self._last = n

    def on_failure(self, n: int, t: float, error: BaseException) -> None:
        self.completed = False
        self.error = error

    @property
    def time(self) -> np.ndarray:
        return np.array([r[0] for r in self._rows], dtype=float)

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            j = self.columns.index(name) + 1
        except ValueError:
            raise KeyError(name) from None
        return np.array([r[j] for r in self._rows])

    @property
    def data(self) -> dict[str, np.ndarray]:
        return {name: self[name] for name in self.columns}

    def __len__(self) -> int:
        return len(self._rows)


@dataclass(frozen=True)
class Progress:
    time: float  # simulated time reached
    start_time: float
    stop_time: float
    wall_time: float  # since initialization started
    real_time_factor: float  # simulated seconds per wall second
    eta: float  # wall seconds left at the current pace
    done: bool

    @property
    def fraction(self) -> float:
        span = self.stop_time - self.start_time
        return (self.time - self.start_time) / span if span > 0 else 1.0


class ProgressObserver(Observer):
    """Calls ``callback(Progress)`` at most every ``min_interval`` wall seconds, and at the end."""

    def __init__(self, callback: Callable[[Progress], None], min_interval: float = 0.5):
        self.callback = callback
        self.min_interval = float(min_interval)

    def on_setup(self, run: RunInfo) -> None:
        self.start, self.stop = run.start_time, run.stop_time
        self.t0 = perf_counter()
        self.last = -math.inf

    def _report(self, t: float, done: bool) -> None:
        wall = perf_counter() - self.t0
        simulated = t - self.start
        rtf = simulated / wall if wall > 0 else math.inf
        eta = 0.0 if done else ((self.stop - t) / rtf if rtf > 0 else math.inf)
        self.callback(Progress(t, self.start, self.stop, wall, rtf, eta, done))

    def on_step(self, n: int, t: float) -> None:
        now = perf_counter()
        if now - self.last >= self.min_interval:
            self.last = now
            self._report(t, False)

    def on_end(self, n: int, t: float) -> None:
        self._report(t, True)
