"""The one worker pool (orchestrator/workers.py) on a local cluster of two processes: results in order
or as they finish, a failing task reported beside the others, and the step study run in it giving the
numbers of the study run in this process."""

from __future__ import annotations

import os
import time

import pytest

from orchestrator.study import run_step_study
from orchestrator.workers import WorkerPool

pytestmark = [pytest.mark.slow, pytest.mark.dask]


def slow_square(x: int) -> tuple[int, int]:
    time.sleep(0.05 * (4 - x) if x < 4 else 0.0)  # the first tasks finish last
    if x == 3:
        raise ValueError("three is refused")
    return x * x, os.getpid()


@pytest.fixture(scope="module")
def pool():
    with WorkerPool(2) as p:
        yield p


def test_map_keeps_the_order_and_raises_the_tasks_exception(pool):
    got = list(pool.map(slow_square, [0, 1, 2]))
    assert [v for v, _ in got] == [0, 1, 4]
    assert all(pid != os.getpid() for _, pid in got)  # in worker processes
    with pytest.raises(ValueError, match="three is refused"):
        list(pool.map(slow_square, [1, 3, 5]))


def test_as_completed_reports_a_failing_task_beside_the_others(pool):
    seen = {task: (value, error) for task, value, error in pool.as_completed(slow_square, [0, 3, 5, 6])}
    assert sorted(seen) == [0, 3, 5, 6]
    assert isinstance(seen[3][1], ValueError) and seen[3][0] is None
    assert {t: v[0] for t, (v, e) in seen.items() if e is None} == {0: 0, 5: 25, 6: 36}


def test_an_empty_task_list_starts_no_cluster():
    pool = WorkerPool(2)
    assert list(pool.map(slow_square, [])) == [] and pool._own_cluster is None


def test_the_step_study_in_two_workers_gives_the_in_process_numbers():
    kwargs = dict(steps=(0.01, 0.02), algorithms=("gauss-seidel",), stop=3.0)
    one = run_step_study("scenarios/leader_follower.toml", jobs=1, **kwargs)
    two = run_step_study("scenarios/leader_follower.toml", jobs=2, **kwargs)
    assert [(c.algorithm, c.step, c.status) for c in two.cases] == [(c.algorithm, c.step, c.status) for c in one.cases]
    assert [c.errors for c in two.cases] == [c.errors for c in one.cases]


def test_study_step_with_two_jobs_prints_its_progress_without_the_clusters_chatter(tmp_path):
    """Regression: `traverse study-step --jobs 2` printed dask.distributed's INFO lines (scheduler, nannies,
    "event loop was unresponsive") between its own progress lines."""
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "-c", "from orchestrator.entry import main; raise SystemExit(main())"]
        + ["study-step", "scenarios/leader_follower.toml", "--steps", "0.01", "0.02"]
        + ["--algorithms", "gauss-seidel-iterative", "--stop", "0.5", "--jobs", "2", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    assert "recommended: gauss-seidel-iterative" in out.stdout
    assert "gauss-seidel-iterative" in out.stderr  # the progress lines
    assert "INFO" not in out.stderr and "distributed" not in out.stderr, out.stderr


@pytest.mark.parametrize("address", ["garbage:::x", "", "tcp://"])
def test_a_scheduler_address_that_is_none_is_bad_input_naming_it(address, capsys, tmp_path):
    """Once an internal error (dask's ValueError); an address nothing answers at takes dask's 30 s connect
    timeout and is the same error (an OSError)."""
    from orchestrator.cli import main
    from orchestrator.errors import OrchestratorError

    with WorkerPool(2, scheduler=address) as p, pytest.raises(OrchestratorError, match="--scheduler") as caught:
        _ = p.client
    assert "expected the address of a running one" in str(caught.value)
    sweep = os.path.join(os.path.dirname(__file__), "..", "scenarios", "sweeps", "smoke.toml")
    assert main(["sweep", sweep, "--scheduler", address, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert f"--scheduler {address!r}" in err and "internal error" not in err
