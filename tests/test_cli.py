"""The `traverse` command line end to end: run, expand, validate, inspect, plot, reference; bad input."""

from __future__ import annotations

import csv
import hashlib
import json
import math
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from orchestrator.cli import main
from orchestrator.plots import read_results

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "scenarios" / "leader_follower.toml"


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    code = main(["run", str(PAPER), "--out", str(out), "--stop", "0.5", "-q"])
    return code, out


@pytest.fixture(scope="module")
def short_reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("ref")
    code = main(["reference", str(PAPER), "--out", str(out), "--stop", "0.5", "-q", "--no-plots"])
    return code, out


def _scenario(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "scenario.toml"
    path.write_text(text)
    return path


def test_run_writes_results_plots_and_a_completed_status(short_run):
    code, out = short_run
    assert code == 0
    col = read_results(out / "results.csv")
    t = col["time"]
    # Integer time: the 0.02 s output grid lands exactly on the stop time.
    assert len(t) == 26 and t[-1] == 0.5 and np.allclose(np.diff(t), 0.02, atol=1e-12)
    for name in (
        "leader.body.x",
        "follower.engine.speed_rpm",
        "leader.clutch_transmission.locked",
        "follower.steering.pressure",
        "leader.controller.throttle",
        "follower.controller.longitudinal_error",
    ):
        assert name in col
    assert (out / "paths.png").stat().st_size > 10_000 and (out / "signals.png").stat().st_size > 10_000
    assert (out / "replay.html").stat().st_size > 10_000  # tests/test_replay*.py look at it
    status = json.loads((out / "results.csv.status.json").read_text())
    assert status["completed"] is True and "replay.html" in status["files"]
    # the run's record names the scenario and every FMU by content, and what only the experiment knows
    run = status["run"]
    sha = lambda p: hashlib.sha256(Path(p).read_bytes()).hexdigest()  # noqa: E731
    assert run["source"] == str(PAPER) and run["source_sha256"] == sha(PAPER)
    assert {c["sha256"] for c in run["components"].values()} == {sha(c["fmu"]) for c in run["components"].values()}
    assert len(run["components"]) == 10 and all(len(c["sha256"]) == 64 for c in run["components"].values())
    assert (run["output_interval"], run["sample_time"], run["algorithm"]) == (0.02, 0.1, "gauss-seidel-iterative")


def test_the_summary_line_says_a_short_runs_wall_time_as_it_is(tmp_path, capsys):
    """The wall time and the real-time factor it prints agree with the span simulated: a run shorter
    than a second is not said to take "0.0 s"."""
    argv = ["run", str(PAPER), "--stop", "0.2", "-q", "--no-plots", "--no-estimate", "--out", str(tmp_path / "o")]
    assert main(argv) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("wrote "))
    found = re.search(r"0.2 s simulated in ([0-9.e-]+) s wall \(([0-9.]+)x real time\)", line)
    assert found, line
    wall, factor = float(found[1]), float(found[2])
    assert wall > 0 and 0.2 / wall == pytest.approx(factor, rel=0.1)


def test_rtol_is_the_iterated_masters_tolerance_and_refused_where_nothing_iterates(tmp_path, capsys):
    """``--rtol`` becomes the master's option (the run's record holds the options the master was made
    with), and is bad input before anything runs for a master that does not iterate or a value outside
    (0, 1)."""
    out = tmp_path / "fine"
    argv = ["run", str(PAPER), "--stop", "0.2", "-q", "--no-plots", "--no-estimate"]
    assert main([*argv, "--out", str(out), "--rtol", "1e-5"]) == 0
    run = json.loads((out / "results.csv.status.json").read_text())["run"]
    assert run["algorithm_options"] == {"rtol": 1e-5}
    zoh = tmp_path / "zoh"
    assert main([*argv, "--out", str(zoh), "--rtol", "1e-5", "--algorithm", "jacobi"]) == 2
    err = capsys.readouterr().err
    assert "master option 'rtol': the master jacobi does not take it" in err and "Traceback" not in err
    assert "gauss-seidel-iterative take it" in err and not (zoh.exists() and any(zoh.iterdir()))
    assert not (zoh / "results.csv").exists()
    for value in ("1", "0", "-1e-3", "nan", "fine"):
        assert main([*argv, "--out", str(tmp_path / "bad"), f"--rtol={value}"]) == 2
        assert "argument --rtol: expected a number between 0 and 1" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()


def test_the_reference_writes_a_status_file_with_its_record(short_reference):
    code, out = short_reference
    assert code == 0
    status = json.loads((out / "reference.csv.status.json").read_text())
    rows = len((out / "reference.csv").read_text().splitlines()) - 1
    assert status["completed"] is True and status["rows"] == rows == 26 and status["stopped_at"] == 0.5
    run = status["run"]
    assert run["format"] == "traverse-run/1" and run["kind"] == "monolithic reference"
    assert run["source_sha256"] == hashlib.sha256(PAPER.read_bytes()).hexdigest() and run["stop"] == 0.5
    assert run["stats"]["shifts"] >= 0 and run["versions"]["python"]


def test_cosimulation_matches_the_monolithic_reference_over_half_a_second(short_run, short_reference):
    (c1, run), (c2, ref) = short_run, short_reference
    assert c1 == 0 and c2 == 0
    a, b = read_results(run / "results.csv"), read_results(ref / "reference.csv")
    assert np.array_equal(a["time"], b["time"])
    # Both start in the same trim and drive straight: the trim holds exactly, in the co-simulation too. The
    # controllers step first and sample both tractors at t_n, as the reference does; the follower's
    # controller sampling the leader at t_n+1 and itself at t_n would see a 6 cm gap at 20 ms and
    # change its throttle from the first sample (1.2 mm after 0.5 s).
    for name in ("leader.body.x", "follower.body.x"):
        assert np.max(np.abs(a[name] - b[name])) < 1e-9
    # The co-simulation names every plant signal the reference has.
    plant = [n for n in b if n != "time" and ".controller." not in n]
    assert set(plant) <= set(a)


def test_expand_prints_the_tractor_wiring(capsys):
    assert main(["expand", str(PAPER)]) == 0
    text = capsys.readouterr().out
    assert "leader.engine" in text and "follower.controller" in text
    assert "engine_speed" in text and "leader_throttle" in text


def test_validate_reports_every_problem_with_its_key(tmp_path, capsys):
    bad = _scenario(
        tmp_path,
        """
[simulation]
stop = 1.0
[vehicles.leader]
controller = "leader_drivr"
positon = [0.0, 0.0]
[vehicles.follower]
controller = "follower"
leader = "leadr"
position = [0.0, 0.0]
""",
    )
    assert main(["validate", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "vehicles.leader.positon" in err and "did you mean 'position'" in err
    assert "vehicles.leader.controller" in err and "'leader_driver'" in err
    assert "vehicles.follower.leader" in err and "did you mean 'leader'" in err


def test_an_override_no_fmu_uses_is_named_with_a_suggestion(tmp_path, capsys):
    text = PAPER.read_text().replace(
        "[vehicles.follower]\n", '[vehicles.follower.parameters]\n"terrain.phi_dge" = 20.0\n\n[vehicles.follower]\n', 1
    )
    path = _scenario(tmp_path, text)
    assert main(["validate", str(path)]) == 2
    err = capsys.readouterr().err
    assert "terrain.phi_dge" in err and "phi_deg" in err


def test_a_failing_run_keeps_the_completed_steps_and_says_where_it_stopped(tmp_path, capsys):
    # A tunable parameter set to a value the body FMU refuses at 0.2 s (an unknown integrator: a String,
    # so no declared range can catch it before the run) makes it fail mid-run.
    text = PAPER.read_text() + '\n[[events]]\ntime = 0.2\nset = "leader.body.integrator.method"\nvalue = "euler"\n'
    path = _scenario(tmp_path, text)
    out = tmp_path / "out"
    assert main(["run", str(path), "--out", str(out), "--stop", "0.5", "-q", "--no-plots"]) == 1
    err = capsys.readouterr().err
    assert "leader.body" in err and "integrator.method" in err
    with open(out / "results.csv") as f:
        rows = list(csv.reader(f))
    data = [r for r in rows[1:] if not r[0].startswith("#")]
    assert float(data[-1][0]) == pytest.approx(0.18) or float(data[-1][0]) == pytest.approx(0.2)
    assert rows[-1][0].startswith("# run stopped at t = 0.2")
    status = json.loads((out / "results.csv.status.json").read_text())
    assert status["completed"] is False and math.isclose(status["stopped_at"], 0.2)


def test_an_event_value_outside_the_declared_range_is_bad_input_before_the_run(tmp_path, capsys):
    text = PAPER.read_text() + '\n[[events]]\ntime = 0.2\nset = "leader.body.integrator.max_step"\nvalue = -1.0\n'
    out = tmp_path / "out"
    assert main(["run", str(_scenario(tmp_path, text)), "--out", str(out), "--stop", "0.5", "-q"]) == 2
    assert "-1.0 is below its declared min 1e-09" in capsys.readouterr().err
    assert not (out / "results.csv").exists()


def test_inspect_lists_variables_with_units(capsys):
    assert main(["inspect", str(ROOT / "fmus" / "engine.fmu"), "--causality", "output"]) == 0
    text = capsys.readouterr().out
    assert "speed_rpm" in text and "rpm" in text and "throttle" not in text


@pytest.mark.slow
def test_plot_regenerates_the_figures_from_a_csv(short_run, tmp_path):
    _, out = short_run
    csv_copy = tmp_path / "copy.csv"
    shutil.copy(out / "results.csv", csv_copy)
    assert main(["plot", str(csv_copy), "--out", str(tmp_path / "plots")]) == 0
    assert (tmp_path / "plots" / "signals.png").exists()


def test_a_missing_scenario_is_a_one_line_error(capsys):
    assert main(["run", "no/such/scenario.toml", "-q"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no/such/scenario.toml" in err[0] and "not found" in err[0]
