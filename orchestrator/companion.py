"""The error estimate's companion run (:mod:`orchestrator.estimate`): the same experiment at twice the step,
in a forked process of its own so that it runs on the other core while the run itself goes on.

It costs the run no wall time on an idle two-core machine (it has half the steps, so it is done first) and
about half again its CPU time. It runs at a lower priority (:data:`NICE`): the run's own process is what the
wall time waits for, and the companion shares the other core with the supervisor, which writes the CSV's
rows. The companion is a helper, never the result: it records only the
estimate's columns into memory, writes nothing, prints nothing (its FMUs' logging is off; a companion that
diverges is a finding of the estimate, not an error of the run), and sends what it recorded back through
a pipe. :meth:`CompanionRun.cancel` kills it when the run fails or is interrupted; a supervised run killed
for a hang is killed with its process group, the companion in it; and a companion whose parent died
anyway stops at its next communication point. Its FMU extractions go into a temporary folder of the
parent's, removed whatever happened to the child.

Where ``os.fork`` is missing it runs when its result is asked for, after the run.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from dataclasses import dataclass
from multiprocessing.connection import Connection

import numpy as np

from components.errors import TraverseError

from .estimate import EstimatePlan, Series
from .forked import fork_helper, kill_and_reap, quiet_child, reap
from .interrupt import STOP_REQUEST
from .observers import Observer

# The companion's niceness above the run's. At the same priority the run's process waited on the run queue for
# 1.6-6.7 s of convoy_8's 30-37 s (/proc/PID/schedstat, in a slow spell of this VM): the supervisor's rows and
# the companion often shared its core. At +5 it waited 0.6-1.5 s, the companion still done before the loop;
# the whole run 0.82 (3 alternating pairs) and 0.967 (bench_commits.py, 5 pairs). +5, not more: a machine busy
# with other work still gives the companion a quarter of a core's share, where +10 would leave it a tenth
# and the run waiting for it at its end.
NICE = 5


def _behind_the_run() -> None:
    try:
        os.nice(NICE)
    except OSError:  # not allowed here: at the run's priority, as before
        pass


@dataclass(frozen=True)
class CompanionResult:
    series: Series
    error: str | None  # why it stopped before its stop time (a coupling that did not converge at 2h)
    cpu_time: float


class _ParentWatch(Observer):
    """Ends the companion's process at the first communication point after its parent died (an orphan
    would run on, unseen, to its stop time)."""

    def __init__(self, parent: int) -> None:
        self.parent = parent  # taken before the fork: the parent may be gone by the time the child asks

    def on_step(self, n: int, t: float) -> None:
        if os.getppid() != self.parent:
            os._exit(1)


def _record(plan: EstimatePlan, *, parent: int | None = None) -> CompanionResult:
    from .experiment import run_experiment
    from .observers import MemoryRecorder

    rec = MemoryRecorder(plan.columns, interval=plan.companion_interval)
    cpu = time.process_time()
    error = None
    try:
        watch = [] if parent is None else [_ParentWatch(parent)]
        run_experiment(plan.companion, [rec, *watch], logging_on=False)
    except TraverseError as exc:
        error = str(exc)
    series = Series(rec.time, {c: np.asarray(rec[c], float) for c in plan.columns})
    return CompanionResult(series, error, time.process_time() - cpu)


class CompanionRun:
    """``start()`` forks the companion; ``result()`` waits for what it recorded; ``cancel()`` kills it."""

    def __init__(self, plan: EstimatePlan):
        self.plan = plan
        self.pid: int | None = None
        self._conn: Connection | None = None
        self._tmp: str | None = None
        self._result: CompanionResult | None = None

    def start(self) -> CompanionRun:
        if not hasattr(os, "fork"):
            return self
        self._tmp = tmp = tempfile.mkdtemp(prefix="traverse_companion_")

        def companion(writer: Connection, parent: int) -> None:
            quiet_child(tmp)
            _behind_the_run()
            if os.getppid() != parent:  # it died already
                os._exit(1)
            writer.send(_record(self.plan, parent=parent))

        self.pid, self._conn = fork_helper(companion)
        return self

    def result(self, *, poll: float = 0.1) -> CompanionResult:
        """What the companion recorded (running it now where it could not fork). While it waits, a signal
        to this process stops the wait (:class:`orchestrator.interrupt.RunInterrupted`), the companion
        killed. A companion that died without a result, or had none when the run's ``--timeout`` ran out,
        raises :class:`CompanionLost`."""
        if self._result is not None:
            return self._result
        if self.pid is None:
            self._result = _record(self.plan)
            return self._result
        assert self._conn is not None
        try:
            while not self._conn.poll(poll):
                STOP_REQUEST.check()
                if STOP_REQUEST.deadline is not None and time.monotonic() > STOP_REQUEST.deadline:
                    raise CompanionLost(
                        f"the error estimate's companion run had not ended when --timeout {STOP_REQUEST.timeout:g} s "
                        "ran out (the run's own results are complete)"
                    )
                done, _ = os.waitpid(self.pid, os.WNOHANG)
                if done:
                    self.pid = None
                    if not self._conn.poll(0):
                        raise CompanionLost("the error estimate's companion run died without a result")
                    break
            try:
                self._result = self._conn.recv()
            except (EOFError, OSError):
                raise CompanionLost("the error estimate's companion run died without a result") from None
        except BaseException:
            self.cancel()
            raise
        self._reap()
        return self._result

    def cancel(self) -> None:
        kill_and_reap(self.pid)
        self.pid = None
        self._reap()

    def _reap(self) -> None:
        if self.pid is not None:
            reap(self.pid)
            self.pid = None
        if self._conn is not None:
            self._conn.close()
            self._conn = None
        if self._tmp is not None:
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None

    def __enter__(self) -> CompanionRun:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.cancel()


class CompanionLost(TraverseError):
    """The companion's process died without sending what it recorded (killed from outside, out of memory)."""
