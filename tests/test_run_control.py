"""A run a user can trust when it does not end normally: signals mid-run and during set-up, two runs into
one directory, a killed run's lock, the files of an earlier run, and the CLI's one error boundary."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from orchestrator import commands
from orchestrator.cli import main
from orchestrator.exit_codes import EXIT_BAD_INPUT, EXIT_INTERNAL, EXIT_OK, EXIT_SIGINT
from orchestrator.outputs import LOCK_NAME, process_alive

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "scenarios" / "leader_follower.toml"


def start_run(out: Path, *extra: str) -> subprocess.Popen:
    """`traverse run` of the paper scenario (60 s: long enough to be interrupted) in its own process."""
    return subprocess.Popen(
        [sys.executable, "-m", "orchestrator.entry", "run", str(PAPER), "--out", str(out), "-q", "--no-plots", *extra],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def wait_for(predicate, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError("timed out waiting")
        time.sleep(0.05)


def rows(csv: Path) -> int:
    return len(csv.read_text().splitlines()) - 1 if csv.exists() else 0


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_mid_run_stops_it_at_a_communication_point_marked_and_kept(tmp_path, sig):
    csv = tmp_path / "results.csv"
    proc = start_run(tmp_path)
    wait_for(lambda: rows(csv) > 20)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    name = signal.Signals(sig).name
    assert proc.returncode == 128 + sig, err
    assert "Traceback" not in err and f"run interrupted by {name}" in err
    lines = csv.read_text().splitlines()
    assert lines[-1].startswith(f"# run interrupted by {name} at t = ")
    last_row_time = float(lines[-2].split(",")[0])
    status = json.loads((tmp_path / "results.csv.status.json").read_text())
    assert status["completed"] is False and status["interrupted"] == name
    # the marker's time is the last recorded point (the recorder writes the row of the point it stops at)
    assert status["stopped_at"] == pytest.approx(last_row_time, abs=0.02) and 0.0 < last_row_time < 60.0
    assert f"t = {status['stopped_at']!r} s" in lines[-1]
    assert status["rows"] == len(lines) - 2 and not (tmp_path / LOCK_NAME).exists()


@pytest.mark.slow
def test_a_killed_command_leaves_a_simulation_that_stops_at_its_next_point_and_marks_its_results(tmp_path):
    """SIGKILL reaches only the supervising process; the simulation's process (orchestrator/supervise.py)
    notices its supervisor is gone at the next communication point and ends the results there."""
    csv = tmp_path / "results.csv"
    proc = start_run(tmp_path)
    wait_for(lambda: rows(csv) > 20)
    proc.kill()
    proc.communicate(timeout=60)
    status_file = tmp_path / "results.csv.status.json"
    wait_for(lambda: not json.loads(status_file.read_text()).get("running", True))
    status = json.loads(status_file.read_text())
    assert status["completed"] is False and status["interrupted"] == "SIGHUP"
    lines = csv.read_text().splitlines()
    assert lines[-1] == f"# run interrupted by SIGHUP at t = {status['stopped_at']!r} s (step {status['step']})"
    assert status["rows"] == len(lines) - 2 < 3001


def test_a_signal_during_set_up_ends_the_command_without_a_traceback_or_a_file(tmp_path, monkeypatch, capsys):
    from orchestrator import api

    real = api.load_experiment

    def load_then_ctrl_c(*args, **kwargs):  # the signal arrives while the scenario is being set up
        experiment = real(*args, **kwargs)
        os.kill(os.getpid(), signal.SIGINT)
        return experiment

    monkeypatch.setattr(api, "load_experiment", load_then_ctrl_c)
    before = signal.getsignal(signal.SIGINT)
    code = main(["run", str(PAPER), "--out", str(tmp_path), "--stop", "0.2", "-q", "--no-plots"])
    err = capsys.readouterr().err
    assert code == EXIT_SIGINT and "run interrupted by SIGINT" in err and "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # no CSV, no status, no lock left
    assert signal.getsignal(signal.SIGINT) is before  # the handlers are restored


@pytest.mark.slow
def test_a_signal_while_the_command_line_starts_is_no_traceback(tmp_path):
    proc = subprocess.Popen(
        [sys.executable, "-m", "orchestrator.entry", "run", str(PAPER), "--out", str(tmp_path), "-q"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    # inside the imports (they take a few tenths of a second) or just after them: once numpy's library is
    # mapped the command line's import is under way, and with it the start-up's own handlers (a fixed
    # sleep could land before the interpreter reached them on a slow machine: a KeyboardInterrupt traceback)
    maps = Path(f"/proc/{proc.pid}/maps")
    wait_for(lambda: proc.poll() is not None or (maps.exists() and "numpy" in maps.read_text()), timeout=30)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == EXIT_SIGINT and "Traceback" not in err and "interrupted by SIGINT" in err


@pytest.mark.slow
def test_a_second_run_into_the_same_directory_fails_at_once_and_a_killed_runs_lock_is_stale(tmp_path, capsys):
    first = start_run(tmp_path)
    try:
        wait_for(lambda: rows(tmp_path / "results.csv") > 0)
        t0 = time.monotonic()
        code = main(["run", str(PAPER), "--out", str(tmp_path), "--stop", "0.2", "-q", "--no-plots"])
        err = capsys.readouterr().err
        assert code == EXIT_BAD_INPUT and f"process {first.pid}" in err and time.monotonic() - t0 < 5.0
    finally:
        first.kill()  # SIGKILL: no handler runs, the lock stays behind (and a failed test leaves no run)
        first.communicate(timeout=30)  # reaped, its pipes closed
    assert (tmp_path / LOCK_NAME).exists()
    # its simulation's process holds the lock too until it has ended the results (as interrupted)
    status = tmp_path / "results.csv.status.json"
    wait_for(lambda: json.loads(status.read_text())["interrupted"] == "SIGHUP")
    wait_for(lambda: not any(map(process_alive, json.loads((tmp_path / LOCK_NAME).read_text())["also"])))
    code = main(["run", str(PAPER), "--out", str(tmp_path), "--stop", "0.2", "-q", "--no-plots"])
    assert code == EXIT_OK and json.loads((tmp_path / "results.csv.status.json").read_text())["completed"]
    assert not (tmp_path / LOCK_NAME).exists()


@pytest.mark.slow
def test_a_run_removes_the_files_the_previous_run_listed_and_nothing_else(tmp_path):
    assert main(["run", str(PAPER), "--out", str(tmp_path), "--stop", "0.2", "-q"]) == EXIT_OK
    status = json.loads((tmp_path / "results.csv.status.json").read_text())
    listed = ["paths.png", "replay.html", "results.csv", "results.csv.estimate.csv", "results.csv.status.json"]
    assert status["files"] == [*listed, "signals.png"]
    (tmp_path / "notes.txt").write_text("mine")
    argv = ["run", str(PAPER), "--out", str(tmp_path), "--stop", "0.2", "-q", "--no-plots", "--no-estimate"]
    assert main(argv) == EXIT_OK
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt", "results.csv", "results.csv.status.json"]
    # bad input leaves the last results alone: they are removed only when a new run is about to write
    assert main(["run", str(PAPER), "--out", str(tmp_path), "--stop", "-1", "-q"]) == EXIT_BAD_INPUT
    assert (tmp_path / "results.csv").exists()


def test_an_output_path_that_is_a_file_is_bad_input(tmp_path, capsys):
    target = tmp_path / "taken"
    target.write_text("x")
    assert main(["run", str(PAPER), "--out", str(target), "--stop", "0.2", "-q"]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert f"{target}: exists and is not a directory" in err and "Traceback" not in err


def test_an_internal_error_is_one_line_and_exit_3_and_debug_shows_the_traceback(monkeypatch, capsys):
    def broken(args):
        return 1 / 0

    monkeypatch.setattr(commands, "cmd_build", broken)
    import orchestrator.cli as cli

    monkeypatch.setattr(cli, "cmd_build", broken)
    assert main(["build"]) == EXIT_INTERNAL
    err = capsys.readouterr().err
    assert "internal error (ZeroDivisionError: division by zero)" in err and "--debug" in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert main(["--debug", "build"]) == EXIT_INTERNAL
    assert "Traceback (most recent call last)" in capsys.readouterr().err


def test_an_os_error_says_its_file_or_only_what_it_is(monkeypatch, capsys):
    """A file's error names the file; a socket's or a timeout's (no file) is said as it is, without the
    "a file:" it once had in front."""
    import orchestrator.cli as cli

    def timed_out(args):
        raise TimeoutError("Timed out trying to connect to tcp://127.0.0.1:1 after 30 s")

    def unreadable(args):
        raise PermissionError(13, "Permission denied", "/somewhere/results.csv")

    monkeypatch.setattr(cli, "cmd_build", timed_out)
    assert main(["build"]) == EXIT_BAD_INPUT
    assert (
        capsys.readouterr().err
        == "traverse build: error: Timed out trying to connect to tcp://127.0.0.1:1 after 30 s\n"
    )
    monkeypatch.setattr(cli, "cmd_build", unreadable)
    assert main(["build"]) == EXIT_BAD_INPUT
    assert capsys.readouterr().err == "traverse build: error: /somewhere/results.csv: Permission denied\n"


def test_bad_option_values_are_exit_2_without_a_traceback(capsys):
    assert main(["run", str(PAPER), "--stop", "soon"]) == EXIT_BAD_INPUT
    assert main(["no-such-command"]) == EXIT_BAD_INPUT
    assert main(["--help"]) == EXIT_OK
    assert "Traceback" not in capsys.readouterr().err


def test_a_diverging_run_stops_at_the_last_point_in_range_and_says_what_to_try(tmp_path, capsys):
    """The issue's example: plain Gauss-Seidel at 0.25 s is past its stability limit; at the turn the
    steering pressure explodes. The run stops at the first point where a value leaves its declared range:
    exit 1, the CSV ends with the last point in range, the marker and the status name variable, value,
    bound and time, and say what to try."""
    argv = ["run", str(PAPER), "--stop", "30", "--step", "0.25", "--output-interval", "0.25"]
    argv += ["--algorithm", "gauss-seidel", "--out", str(tmp_path), "-q", "--no-plots"]
    assert main(argv) == 1
    err = capsys.readouterr().err
    lines = (tmp_path / "results.csv").read_text().splitlines()
    status = json.loads((tmp_path / "results.csv.status.json").read_text())
    t_stop = status["stopped_at"]
    assert 20.0 < t_stop < 30.0 and status["completed"] is False
    assert lines[-1].startswith(f"# run stopped at t = {t_stop!r} s") and "left its declared range" in lines[-1]
    assert float(lines[-2].split(",")[0]) == pytest.approx(t_stop - 0.25)  # the last point in range
    assert "declared [-1e+08, 1e+08]" in status["reason"] and "traverse study-step" in status["reason"]
    assert "simulation failed" in err and "Traceback" not in err
    header = lines[0].split(",")
    for line in lines[1:-1]:  # every recorded pressure inside the range
        row = dict(zip(header, line.split(",")))
        assert (
            abs(float(row["leader.steering.pressure"])) <= 1e8 and abs(float(row["follower.steering.pressure"])) <= 1e8
        )


@pytest.mark.slow
def test_the_reference_stops_on_a_signal_too_and_writes_nothing_half_done(tmp_path):
    proc = subprocess.Popen(
        [sys.executable, "-m", "orchestrator.entry", "reference", str(PAPER), "--out", str(tmp_path), "-q"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    wait_for(lambda: (tmp_path / LOCK_NAME).exists())
    time.sleep(1.5)  # inside the solve (15 s for the 60 s scenario)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == EXIT_SIGINT and "run interrupted by SIGINT at t = " in err and "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # the reference CSV is written whole or not at all


def test_the_reference_lists_its_files_for_the_next_run(tmp_path):
    assert main(["reference", str(PAPER), "--out", str(tmp_path), "--stop", "0.3", "-q", "--no-plots"]) == EXIT_OK
    status = json.loads((tmp_path / "reference.csv.status.json").read_text())
    assert status["files"] == ["reference.csv", "reference.csv.status.json", "waypoints.json"]


@pytest.mark.slow
@pytest.mark.dask
def test_an_interrupted_sweep_keeps_the_finished_rows_and_leaves_none_for_the_cases_in_flight(tmp_path):
    sweep = tmp_path / "long.toml"
    sweep.write_text(
        f"""
[sweep]
scenario = "{PAPER}"
[sweep.overrides]
"simulation.stop" = 20.0
[[axes]]
name = "D_lat"
key = "vehicles.follower.parameters.control.D_lat"
values = [-1.0, -1.5, -2.0, -2.5, -3.0, -3.5, -4.0, -4.5]
[[metrics]]
name = "lat"
kind = "max_abs"
variable = "follower.controller.lateral_error"
"""
    )
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [sys.executable, "-m", "orchestrator.entry", "sweep", str(sweep), "--out", str(out), "--workers", "2", "-q"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    wait_for(lambda: rows(out / "results.csv") >= 1, timeout=120)
    proc.send_signal(signal.SIGINT)
    t0 = time.monotonic()
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == EXIT_SIGINT, err
    assert "interrupted by SIGINT" in err and "Traceback" not in err and time.monotonic() - t0 < 60
    import csv

    with open(out / "results.csv", newline="") as fh:
        statuses = [row["status"] for row in csv.DictReader(fh)]
    assert 1 <= len(statuses) < 8 and set(statuses) == {"ok"}  # the cases in flight left no row


@pytest.mark.slow
@pytest.mark.parametrize("phase", ["reference", "cases"])
def test_a_signal_ends_the_step_study_without_calling_a_case_unstable(tmp_path, phase):
    out = tmp_path / "study"
    argv = ["study-step", str(PAPER), "--steps", "0.02", "0.01", "--algorithms", "gauss-seidel-iterative"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "orchestrator.entry", *argv, "--stop", "20", "--out", str(out)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    lines: list[str] = []

    def seen(text: str) -> bool:
        lines.append(proc.stderr.readline())
        return text in lines[-1]

    wait_for(lambda: seen("reference: leader_follower.toml" if phase == "reference" else "reference: "), 60)
    if phase == "cases":
        wait_for(lambda: seen("s wall"), 120)  # the reference done: now inside the first case
    time.sleep(1.0)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    err = "".join(lines) + err
    assert proc.returncode == EXIT_SIGINT, err
    assert "interrupted by SIGINT" in err and "unstable" not in err and "Traceback" not in err
    assert not (out / "study.json").exists()


@pytest.mark.parametrize(
    "argv",
    [
        ["plot", "results.csv"],
        ["compare-followers", "--out", "."],
        ["study-step", str(PAPER), "--out", "."],
        ["reference", str(PAPER), "--out", "."],
    ],
)
def test_every_command_that_writes_results_refuses_a_directory_another_run_holds(tmp_path, capsys, argv):
    """The lock of `traverse run` (its process and its simulation's) is honoured by the other writers: a
    figure regenerated, a comparison or a study started into a directory a live run holds is exit 2 at once,
    naming the holder, and leaves the directory as it was."""
    import socket

    (tmp_path / LOCK_NAME).write_text(json.dumps({"pid": 1, "host": socket.gethostname(), "also": [os.getpid()]}))
    (tmp_path / "results.csv").write_text("time,x\n0.0,1.0\n")
    argv = [str(tmp_path / a) if a in ("results.csv", ".") else a for a in argv]
    before = sorted(p.name for p in tmp_path.iterdir())
    assert main(argv) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert "another run (process 1 on" in err and "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == before


@pytest.mark.slow
def test_a_reader_that_goes_away_is_no_error(tmp_path):
    """`traverse inspect SCENARIO | head -1`: the pipe closes while the command still writes; like a Unix
    tool it ends quietly (exit 0 or 141), not with "error: Broken pipe" (exit 2)."""
    with subprocess.Popen(
        [sys.executable, "-m", "orchestrator.entry", "inspect", str(PAPER)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    ) as proc:
        assert proc.stdout is not None and proc.stdout.readline().startswith("component leader.")
        proc.stdout.close()
        err = proc.stderr.read() if proc.stderr else ""
        proc.wait(timeout=60)
    assert proc.returncode in (0, 141) and "Broken pipe" not in err and "Traceback" not in err, err
