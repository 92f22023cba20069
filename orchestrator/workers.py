"""The one worker pool: co-simulations run in parallel worker *processes* (the sweeps and the step study).

pythonfmu FMUs execute in their host's interpreter, so parallel cases need processes, never threads. The
pool is a dask.distributed cluster: a local one of single-threaded worker processes made here, or one the
caller has (an address or a Client), used as it is. Results come back as they finish
(:meth:`WorkerPool.as_completed`) or in submission order (:meth:`WorkerPool.map`); a task whose worker
died comes back as that exception, so one lost case never ends the others.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

from .errors import OrchestratorError
from .fmi.extraction import drop_fmu_resource_paths

T = TypeVar("T")


def default_workers() -> int:
    """One worker per core this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def local_cluster(workers: int | None = None, **kwargs):
    """A dask LocalCluster of ``workers`` (default :func:`default_workers`) single-threaded processes."""
    from dask.distributed import LocalCluster

    kwargs.setdefault("dashboard_address", ":0")  # a free port: pools side by side do not fight over 8787
    drop_fmu_resource_paths()  # the workers start with this process's sys.path
    # CRITICAL, not ERROR: a worker that loses its scheduler as the cluster closes logs its heartbeat's
    # failure at ERROR, chatter under the user's progress lines (a case's own failure is in its results row)
    kwargs.setdefault("silence_logs", logging.CRITICAL)
    return LocalCluster(n_workers=workers or default_workers(), threads_per_worker=1, processes=True, **kwargs)


@dataclass(frozen=True)
class Need:
    """A task others need the result of (:meth:`WorkerPool.as_completed`): ``fn(*args)``, once per ``key``."""

    key: str
    fn: Callable[..., Any]
    args: tuple = ()


class WorkerPool:
    """Worker processes for the duration of a ``with`` block.

    ``client`` (a dask.distributed Client) is used and left open; else ``scheduler`` (an address) is
    connected to; else a local cluster of ``workers`` processes is started. Whatever the pool started, it
    closes at the end of the block. The cluster is only started when the first task is submitted.
    """

    def __init__(
        self,
        workers: int | None = None,
        *,
        scheduler: str | None = None,
        client=None,
        interrupt: Callable[[], None] | None = None,
    ):
        self.workers, self.scheduler = workers, scheduler
        # called while waiting for results (a few times a second): raising there (a signal's
        # RunInterrupted) stops the waiting and cancels the tasks not finished
        self.interrupt = interrupt
        self._client = client
        self._own_client: Any = None  # what the pool started, and so closes
        self._own_cluster: Any = None

    def __enter__(self) -> WorkerPool:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def client(self):
        if self._client is None:
            from dask.distributed import Client

            if self.scheduler is not None:
                try:
                    self._own_client = self._client = Client(self.scheduler)
                except (OSError, ValueError, TypeError) as exc:  # not there, not answering, not an address
                    raise OrchestratorError(
                        f"--scheduler {self.scheduler!r}: no Dask scheduler to use there "
                        f"({' '.join(str(exc).split()) or type(exc).__name__}); expected the address of a "
                        "running one, such as tcp://host:8786"
                    ) from None
            else:
                self._own_cluster = local_cluster(self.workers)
                self._own_client = self._client = Client(self._own_cluster)
        # a local cluster's nannies restart dead workers from this process: with its sys.path as it is then
        drop_fmu_resource_paths()
        return self._client

    def as_completed(
        self,
        fn: Callable[..., Any],
        tasks: Sequence[T],
        *,
        key: Callable[[T], str] | None = None,
        retries: int = 0,
        needs: Callable[[T], Need | None] | None = None,
    ) -> Iterator[tuple[T, Any, BaseException | None]]:
        """``(task, fn(task), None)`` for each task as it finishes, or ``(task, None, exception)`` where it
        raised or its worker was lost. Leaving the loop early (an exception, Ctrl-C) cancels what is left.
        ``key`` names each task on the cluster (it must be unique there). ``needs(task)``: a :class:`Need`
        (a task of its own, run once for every task that names its key, on any worker), whose result is then
        fn's second argument: ``fn(task, result)``."""
        for i, value, error in self._finished(fn, tasks, key, retries, needs):
            yield tasks[i], value, error

    def map(self, fn: Callable[[Any], Any], tasks: Iterable[T]) -> Iterator[Any]:
        """``fn(task)`` for each task, in the tasks' order; the first exception is raised."""
        done: dict[int, Any] = {}
        following = 0
        for i, value, error in self._finished(fn, list(tasks), None, 0):
            if error is not None:
                raise error
            done[i] = value
            while following in done:
                yield done.pop(following)
                following += 1

    def _finished(
        self, fn, tasks: Sequence[T], key, retries: int, needs=None
    ) -> Iterator[tuple[int, Any, BaseException | None]]:
        if not tasks:
            return
        from dask.distributed import wait

        client = self.client
        token = os.urandom(4).hex()  # the same task of another run on a shared cluster must not share its key
        futures = {}
        needed: dict[str, Any] = {}  # Need key -> its future
        for i, task in enumerate(tasks):
            name = f"{key(task) if key else f'traverse-task-{i}'}-{token}"
            need = needs(task) if needs is not None else None
            if need is None:
                fut = client.submit(fn, task, key=name, pure=False, retries=retries)
            else:
                if need.key not in needed:
                    needed[need.key] = client.submit(
                        need.fn, *need.args, key=f"{need.key}-{token}", pure=False, retries=retries
                    )
                fut = client.submit(fn, task, needed[need.key], key=name, pure=False, retries=retries)
            futures[fut.key] = (fut, i)
        try:
            pending = [f for f, _ in futures.values()]
            while pending:
                try:
                    done, not_done = wait(pending, timeout=0.25, return_when="FIRST_COMPLETED")
                except TimeoutError:
                    done, not_done = set(), pending
                if self.interrupt is not None:
                    self.interrupt()
                pending = list(not_done)
                for fut in sorted(done, key=lambda f: futures[f.key][1]):
                    i = futures[fut.key][1]
                    try:
                        value, error = fut.result(), None
                    except Exception as exc:  # noqa: BLE001 - KilledWorker, a lost scheduler: this task's, not the pool's
                        value, error = None, exc
                    fut.release()
                    yield i, value, error
        finally:
            for fut in [f for f, _ in futures.values()] + list(needed.values()):
                if not fut.done():
                    fut.cancel()

    def close(self) -> None:
        if self._own_client is not None:
            self._own_client.close()
        if self._own_cluster is not None:
            self._own_cluster.close()
        self._own_client = self._own_cluster = self._client = None
