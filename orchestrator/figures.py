"""A run's two figures drawn at once in a forked drawer, matplotlib imported there while the run steps.

``traverse run`` used to spend 1.3 s after its last step on the figures: matplotlib's import (0.4-0.5 s)
and the two figures one after the other (0.4-0.6 s each). :meth:`FigureDrawers.start` forks a drawer
before the run steps (before its FMUs are instantiated: the drawer holds none of them), which, in the
idle scheduling class (it gets a core only when the step loop and the companion leave one idle), imports
matplotlib, builds the signals figure without its data (:class:`orchestrator.plots.PreparedSignals`)
and reads the results file as the run writes it (:class:`orchestrator.results_tail.ResultsTail`).
:meth:`FigureDrawers.ask` hands it the finished CSV; it draws the signals figure and forks itself for
each other one (matplotlib imported already), while the run writes its replay page;
:meth:`FigureDrawers.collect` waits for the files. On two cores the head start goes beside the step loop
and the figures beside each other.

The drawer is deaf to the terminal's signals (the parent decides, :func:`orchestrator.forked.quiet_child`);
one whose parent died finds its pipe closed and exits; :meth:`FigureDrawers.cancel` (a failed or
interrupted run) kills it. A figure whose drawer (or fork of it) died, or where ``os.fork`` is missing,
is drawn in this process: a figure is never lost to its drawer. A figure that cannot be drawn (a results
file without a tractor's path) raises the same :class:`~components.errors.TraverseError` as
:func:`orchestrator.plots.draw_figure` in this process would.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from multiprocessing.connection import Connection
from pathlib import Path

from components.errors import TraverseError

from .forked import fork_helper, kill_and_reap, quiet_child, reap
from .interrupt import STOP_REQUEST

_TAIL_EVERY = 0.1  # s between the drawer's looks at the results file while the run writes it


def _lowest_priority() -> None:
    """While the run steps: the CPU only when the step loop and the companion leave it idle (SCHED_IDLE;
    at nice 10, the drawer's head start took a tenth of a core from a convoy's loop and companion). Only
    where the process may leave the idle class again to draw (:func:`can_leave_idle`): an idle-class
    drawer on a machine busy with other work would wait for its CPU for minutes. Else nice 10."""
    try:
        nice = os.nice(10)
    except OSError:
        return
    if hasattr(os, "sched_setscheduler") and can_leave_idle(nice):
        try:
            os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
        except OSError:
            pass


def _drawing_priority() -> None:
    """The run has ended and waits for the figures: back to the normal class at nice 10."""
    if hasattr(os, "sched_getscheduler") and os.sched_getscheduler(0) == os.SCHED_IDLE:
        try:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        except OSError:
            pass


_CAP_SYS_NICE = 23  # linux/capability.h


def can_leave_idle(nice: int) -> bool:
    """Whether this process may switch from SCHED_IDLE back to SCHED_OTHER at ``nice`` (sched(7): with
    CAP_SYS_NICE, or where RLIMIT_NICE allows that nice value, 20 - nice <= its soft limit)."""
    try:
        import resource

        soft, _ = resource.getrlimit(resource.RLIMIT_NICE)
        if soft == resource.RLIM_INFINITY or 20 - nice <= soft:
            return True
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("CapEff:"):
                    return bool(int(line.split()[1], 16) >> _CAP_SYS_NICE & 1)
    except (ImportError, AttributeError, OSError, ValueError, IndexError):
        pass
    return False


def _answer(kind: str, csv_path: str, out_dir: str, prepared=None, columns=None) -> tuple[str, str, str]:
    from .plots import draw_figure

    try:
        return ("ok", kind, str(draw_figure(kind, csv_path, out_dir, prepared=prepared, columns=columns)))
    except TraverseError as exc:
        return ("error", kind, str(exc))


def _drawer(
    conn: Connection, parent: int, vehicles: list[str] | None = None, span=(0.0, 1.0), results: str | None = None
) -> None:
    """The drawer's process: matplotlib imported at a low priority (beside the step loop and the companion
    it only takes what they leave) and, where the run's ``vehicles`` are known, the signals figure built
    ahead (:class:`orchestrator.plots.PreparedSignals`); while it waits, the ``results`` file read as the
    run writes it (:class:`orchestrator.results_tail.ResultsTail`); then the slowest figure here and each
    other one in a fork of this process, matplotlib imported already."""
    quiet_child()
    _lowest_priority()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot  # noqa: F401 - the import is the work done ahead

    prepared = None
    if vehicles:
        from .plots import PreparedSignals

        try:
            prepared = PreparedSignals(vehicles, span)
        except Exception:  # noqa: BLE001 - only a head start: the figure is drawn from scratch instead
            prepared = None
    tail = None
    if results is not None:
        from .plots import _plotted
        from .results_tail import ResultsTail

        tail = ResultsTail(results, _plotted)
    try:
        while not conn.poll(_TAIL_EVERY):  # the pipe is readable at the job, and at the parent's end
            if tail is not None:
                tail.advance()
        kinds, csv_path, out_dir = conn.recv()
    except (EOFError, OSError):  # the parent is gone, or drew without us
        return
    _drawing_priority()
    columns = tail.columns() if tail is not None and Path(csv_path) == tail.path else None

    def other(kind: str) -> Callable[[Connection, int], None]:
        return lambda writer, _: writer.send(_answer(kind, csv_path, out_dir, prepared, columns))

    if prepared is not None and "signals" in kinds:  # the slowest figure here, the others in forks
        kinds = ("signals", *(k for k in kinds if k != "signals"))

    others = [fork_helper(other(kind)) for kind in kinds[1:]]
    answers = [_answer(kinds[0], csv_path, out_dir, prepared, columns)]
    for pid, reader in others:
        try:
            answers.append(reader.recv())
        except (EOFError, OSError):  # that fork died: the parent draws its figure
            pass
        reap(pid)
    conn.send(answers)


class FigureDrawers:
    """``start()`` forks the drawer; ``ask(csv, out_dir)`` hands it the finished results, ``collect()``
    returns the figures' paths in the order of ``kinds`` (``draw`` is both); ``cancel()`` kills the drawer
    if it still runs. A context manager."""

    def __init__(
        self,
        kinds: tuple[str, ...],
        *,
        vehicles: list[str] | None = None,
        span: tuple[float, float] = (0.0, 1.0),
        results: str | Path | None = None,
    ):
        """``vehicles`` (in the results' column order) and ``span`` (the run's start and stop): the run the
        signals figure is built for ahead, while it steps; ``results``: the file it writes, read meanwhile."""
        self.kinds = kinds
        self._prepare = (vehicles, span) if vehicles and "signals" in kinds else (None, span)
        self._results = None if results is None else str(results)
        self._drawer: tuple[int, Connection] | None = None
        self._job: tuple[tuple[str, ...], str, str] | None = None

    def start(self) -> FigureDrawers:
        if self.kinds and hasattr(os, "fork"):
            vehicles, span = self._prepare
            results = self._results
            self._drawer = fork_helper(lambda conn, parent: _drawer(conn, parent, vehicles, span, results), duplex=True)
        return self

    def ask(self, csv_path: str | Path, out_dir: str | Path) -> None:
        """Hand the drawer its job (``collect`` waits for it): the caller can do other work meanwhile."""
        self._job = (self.kinds, str(csv_path), str(out_dir))
        if self._drawer is not None:
            try:
                self._drawer[1].send(self._job)
            except OSError:  # it died: its figures are drawn here
                self.cancel()

    def draw(self, csv_path: str | Path, out_dir: str | Path, *, poll: float = 0.05) -> list[Path]:
        """Every figure of ``csv_path`` into ``out_dir``: ``ask`` and ``collect``."""
        self.ask(csv_path, out_dir)
        return self.collect(poll=poll)

    def collect(self, *, poll: float = 0.05) -> list[Path]:
        """The figures asked for, in the order of ``kinds``. While it waits, a signal to this process stops
        the wait (:class:`orchestrator.interrupt.RunInterrupted`), the drawer killed."""
        from .plots import draw_figure

        assert self._job is not None, "collect() before ask()"
        _, csv_path, out_dir = self._job
        answers: list[tuple[str, str, str]] = []
        try:
            if self._drawer is not None:
                answers = self._answers(*self._drawer, poll)
        finally:
            self.cancel()
        errors = [text for status, _, text in answers if status == "error"]
        if errors:
            raise TraverseError(errors[0])
        drawn = {kind: Path(text) for _, kind, text in answers}
        return [drawn[k] if k in drawn else draw_figure(k, csv_path, out_dir) for k in self.kinds]

    @staticmethod
    def _answers(pid: int, conn: Connection, poll: float) -> list[tuple[str, str, str]]:
        try:
            while not conn.poll(poll):
                STOP_REQUEST.check()
                if os.waitpid(pid, os.WNOHANG)[0] and not conn.poll(0):
                    return []
            return conn.recv()
        except (EOFError, OSError):  # it died: its figures are drawn here
            return []

    def cancel(self) -> None:
        if self._drawer is not None:
            pid, conn = self._drawer
            conn.close()
            kill_and_reap(pid)
            self._drawer = None

    def __enter__(self) -> FigureDrawers:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.cancel()
