"""A run's error estimate (orchestrator/estimate.py, companion.py, estimated.py): step doubling against a
companion run at twice the step.

Checked here: the estimate's arithmetic on series made by hand; its invariants over random series
(hypothesis); that it converges at first order as the step is halved (the method's premise, on the paper
scenario); what ``traverse run`` writes, prints and exits with (warnings over the budget, a tolerance met
and one that is not, a companion that diverges, bad input); and that the companion's process never
outlives the run. Its ratio to the true error on every regime scenario is in tests/test_regimes.py.
"""

from __future__ import annotations

import csv
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from orchestrator.api import load_experiment
from orchestrator.cli import main
from orchestrator.companion import CompanionRun
from orchestrator.estimate import FACTOR, NoEstimate, Series, estimate_error, plan_estimate
from orchestrator.study_budget import DEFAULT_BUDGET

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "scenarios" / "leader_follower.toml"
SWEDEN = ROOT / "scenarios" / "regimes" / "snow_sweden.toml"


@pytest.fixture(scope="module")
def paper():
    return load_experiment(PAPER, stop=1.0)


@pytest.fixture(scope="module")
def plan(paper):
    return plan_estimate(paper)


def series(plan, step: float, stop: float, value=0.0) -> Series:
    t = np.round(np.arange(0.0, stop + step / 2, step), 9)
    return Series(t, {c: np.full(len(t), value, dtype=float) for c in plan.columns})


# --- the plan and the arithmetic -------------------------------------------------------------------------


def test_the_companion_is_the_same_experiment_at_twice_the_step_recorded_where_both_runs_have_points(paper, plan):
    assert plan.companion.step == 0.04 and plan.companion.algorithm == paper.algorithm
    assert plan.companion.stop == paper.stop and plan.companion.structure is paper.structure
    assert plan.companion.output_interval == 0.04 and plan.companion_interval == 1  # 20 ms rows, 40 ms steps
    assert {lim.signal for lim in plan.budget} == {lim.signal for lim in DEFAULT_BUDGET}
    assert plan.roles == {"leader": "leader", "follower": "follower"}
    assert "leader.body.x" in plan.columns and "follower.steering.pressure" in plan.columns
    # rows every 0.1 s: the companion records where both have a point, every 0.2 s (lcm of 0.1 and 0.04)
    coarse = plan_estimate(paper.replace(output_interval=0.1))
    assert coarse.companion.output_interval == pytest.approx(0.2) and coarse.companion_interval == 5


def test_a_run_of_an_odd_number_of_steps_is_compared_to_its_last_doubled_step_and_one_without_a_tractor_not(
    paper, tmp_path
):
    odd = plan_estimate(paper.replace(stop=0.98))  # 49 steps of 20 ms: the companion takes 24 of 40 ms
    assert odd.companion.stop == pytest.approx(0.96) and odd.companion.step == 0.04
    run, companion = series(odd, 0.02, 0.98), series(odd, 0.04, 0.96)
    assert estimate_error(odd, run, companion, step=0.02, stop=0.98).complete
    assert not estimate_error(odd, run, series(odd, 0.04, 0.8), step=0.02, stop=0.98).complete
    with pytest.raises(NoEstimate, match="shorter than twice its step"):
        plan_estimate(paper.replace(stop=0.02))
    relay = tmp_path / "relay.toml"  # a system of one example FMU: none of the budget's signals
    relay.write_text(
        '[simulation]\nstop = 1.0\nstep = 0.1\n[components.r]\nfmu = "' + str(ROOT / "fmus" / "engine.fmu") + '"\n'
    )
    with pytest.raises(NoEstimate, match="no tractor body"):
        plan_estimate(load_experiment(relay))


def test_the_estimate_is_three_times_the_difference_to_the_companion_left_out_at_the_sample_instants(plan):
    run, companion = series(plan, 0.02, 1.0), series(plan, 0.04, 1.0)
    x, rpm, speed = run.data["leader.body.x"], run.data["follower.engine.speed_rpm"], run.data["leader.body.speed"]
    t = run.time
    x[:] = 0.001
    x[np.isclose(t, 0.52)] = 0.003  # the largest position difference, at a compared point
    x[np.isclose(t, 0.50)] = 9.0  # a controller sample instant: a sampled command changes there, left out
    x[np.isclose(t, 0.54)] = 5.0  # not a companion point (its step is 0.04 s)
    rpm[:] = 2.0  # one vehicle's engine 2 rpm off everywhere: RMS over both vehicles' points is 2 / sqrt(2)
    speed[np.isclose(t, 0.84)] = 0.01
    est = estimate_error(plan, run, companion, step=0.02, stop=1.0)
    by = {s.signal: s for s in est.signals}
    assert by["leader_position"].value == pytest.approx(FACTOR * 0.003) and by["leader_position"].time == 0.52
    assert by["engine_speed"].metric == "rms" and by["engine_speed"].value == pytest.approx(FACTOR * 2.0 / np.sqrt(2))
    assert by["speed"].value == pytest.approx(FACTOR * 0.01) and by["speed"].time == 0.84
    assert by["follower_position"].value == 0.0 and by["heading"].value == 0.0
    # the largest: the speed, 0.03 of a 0.02 budget (1.5) over the position's 0.009 of 0.1
    assert est.largest.signal == "speed" and est.largest.ratio == pytest.approx(1.5)
    assert [s.signal for s in est.over(1.0)] == ["speed"] and est.over(2.0) == []
    assert est.complete and est.until == 1.0
    # the compared points: every 0.04 s but the sample instants k * 0.1 s (0, 0.2, ..., 1.0: 6 of the 26)
    assert len(est.time) == 26 - 6 and not np.any(np.isclose(est.time % 0.1, 0.0) | np.isclose(est.time % 0.1, 0.1))
    assert est.points["leader_position"][np.isclose(est.time, 0.52)][0] == pytest.approx(FACTOR * 0.003)


def test_a_system_without_one_of_the_budgets_signals_is_estimated_on_the_others(plan):
    """A swapped steering FMU without a hose-pressure output: the pressure is left out of the plan, and the
    estimate compares only what both runs recorded (it once asked the budget's every signal: KeyError)."""
    import dataclasses

    lacking = dataclasses.replace(
        plan,
        budget=tuple(lim for lim in plan.budget if lim.signal != "pressure"),
        columns=tuple(c for c in plan.columns if not c.endswith(".steering.pressure")),
        left_out=("pressure",),
    )
    run, companion = series(lacking, 0.02, 1.0), series(lacking, 0.04, 1.0)
    run.data["leader.body.speed"][:] = 0.001
    est = estimate_error(lacking, run, companion, step=0.02, stop=1.0)
    assert [s.signal for s in est.signals] == [lim.signal for lim in lacking.budget]
    assert est.largest.signal == "speed" and est.largest.value == pytest.approx(FACTOR * 0.001)
    assert est.record()["left_out"] == ["pressure"]


def test_a_companion_that_stopped_early_leaves_an_estimate_that_says_so(plan):
    run, companion = series(plan, 0.02, 1.0), series(plan, 0.04, 0.6)
    est = estimate_error(plan, run, companion, step=0.02, stop=1.0, companion_error="did not converge")
    assert not est.complete and est.until == pytest.approx(0.6) and est.time[-1] <= 0.6
    record = est.record()
    assert record["complete"] is False and record["companion_error"] == "did not converge"
    with pytest.raises(NoEstimate, match="compared no point"):
        estimate_error(plan, run, series(plan, 0.04, 0.0), step=0.02, stop=1.0)


def test_a_bounded_signal_whose_time_at_its_limit_moves_with_the_step_is_a_caveat(plan):
    """The throttles feed engine inputs declared in [0, 1]: both runs record them, and a share of compared
    points at a limit that differs by 3 % or more between the run and its companion is named."""
    assert ("follower.controller.throttle", 0.0, 1.0) in plan.limited
    run, companion = series(plan, 0.02, 1.0, 0.5), series(plan, 0.04, 1.0, 0.5)
    est = estimate_error(plan, run, companion, step=0.02, stop=1.0)
    assert est.caveats == () and est.record()["caveats"] == []
    throttle = "follower.controller.throttle"
    run.data[throttle][run.time >= 0.5] = 1.0  # at the limit from 0.5 s on in the run, from 0.7 s in the companion
    companion.data[throttle][companion.time >= 0.7] = 1.0
    (caveat,) = estimate_error(plan, run, companion, step=0.02, stop=1.0).caveats
    n = len(est.time)  # 20 compared points; at the limit: 0.52..0.96 (10) in the run, 0.72..0.96 (6) in the companion
    assert (caveat.variable, caveat.run_share, caveat.companion_share) == (throttle, 10 / n, 6 / n)
    assert (
        "follower.controller.throttle is at its limit (0 or 1) at 50 % of the compared points, 30 %"
        in caveat.describe()
    )
    companion.data[throttle][:] = run.data[throttle][::2]  # the same share: no caveat
    assert estimate_error(plan, run, companion, step=0.02, stop=1.0).caveats == ()


def test_a_signal_during_the_half_step_check_stops_the_command_a_failed_check_keeps_the_estimate(
    paper, plan, monkeypatch
):
    from components.errors import SimulationError
    from orchestrator import estimated
    from orchestrator.interrupt import RunInterrupted

    run, companion = series(plan, 0.02, 1.0, 0.5), series(plan, 0.04, 1.0, 0.5)
    est = estimate_error(plan, run, companion, step=0.02, stop=1.0)

    def interrupted(*args, **kwargs):
        raise RunInterrupted(signal.SIGINT, 0.5, 50)

    monkeypatch.setattr(estimated, "run_experiment", interrupted)
    with pytest.raises(RunInterrupted):
        estimated._checked_at_half_step(est, plan, run, paper)

    def diverged(*args, **kwargs):
        raise SimulationError("coupling iteration did not converge")

    monkeypatch.setattr(estimated, "run_experiment", diverged)
    assert estimated._checked_at_half_step(est, plan, run, paper) is est


@pytest.mark.slow
def test_swedish_snow_checks_its_estimate_at_half_the_step_where_the_followers_throttle_saturates(tmp_path, capsys):
    """The slipping follower's throttle sits at its limit 1 for a share of the points that moves with the
    step (over the first 35 s: 3 % at 20 ms against 0 % at 40 ms; over 50 s: 32 % against 26 %). There the
    difference to the 40 ms run underestimates the follower position's error (1.05 of it over 35 s, 0.88
    over 50 s, against the monolithic reference; README, "How sure a run is": that reference costs too
    much for the suite), so the estimate is checked against a run at 10 ms, which raises the follower
    position's estimate to 3.0 of its true error (2.9-fold here) and leaves none lower."""
    out = tmp_path / "out"
    assert main(["run", str(SWEDEN), "--out", str(out), "-q", "--no-plots", "--stop", "35"]) == 0
    captured = capsys.readouterr()
    est = json.loads((out / "results.csv.status.json").read_text())["error_estimate"]
    assert [c["variable"] for c in est["caveats"]] == ["follower.controller.throttle"]
    assert abs(est["caveats"][0]["companion_share"] - est["caveats"][0]["run_share"]) >= 0.03
    assert est["checked_at_half_step"] == 0.01 and "checked against a run at half the step (0.01 s)" in captured.out
    assert "checking the error estimate against a run at half the step (0.01 s)" in captured.err
    before, after = est["before_check"], {name: s["value"] for name, s in est["signals"].items()}
    assert all(after[name] >= before[name] for name in before)
    assert after["follower_position"] > 2.5 * before["follower_position"], (before, after)


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    scale=st.floats(0.01, 100.0),
)
def test_the_estimate_is_a_norm_of_the_difference(plan, seed, scale):
    """Over random differences: zero for identical runs, the same with the runs swapped, scaled with the
    difference, and never below the difference at any compared point."""
    rng = np.random.default_rng(seed)
    run, companion = series(plan, 0.02, 1.0), series(plan, 0.04, 1.0)
    for c in plan.columns:
        run.data[c][:] = rng.normal(size=len(run.time))
        companion.data[c][:] = rng.normal(size=len(companion.time))
    est = estimate_error(plan, run, companion, step=0.02, stop=1.0)
    swapped = estimate_error(plan, Series(companion.time, companion.data), run, step=0.02, stop=1.0)
    same = estimate_error(plan, run, run, step=0.02, stop=1.0)
    scaled_run = Series(run.time, {c: scale * v for c, v in run.data.items()})
    scaled_companion = Series(companion.time, {c: scale * v for c, v in companion.data.items()})
    scaled = estimate_error(plan, scaled_run, scaled_companion, step=0.02, stop=1.0)
    for a, b, z, k in zip(est.signals, swapped.signals, same.signals, scaled.signals, strict=True):
        assert a.value == pytest.approx(b.value) and z.value == 0.0
        assert k.value == pytest.approx(scale * a.value, rel=1e-9)
        assert a.value >= 0 and (a.metric == "rms" or a.value == pytest.approx(np.max(est.points[a.signal])))


# --- the method's premise: first order ------------------------------------------------------------------


@pytest.mark.slow  # three runs of 4 s, the last at 5 ms
def test_the_estimate_halves_with_the_step_on_the_paper_scenario(tmp_path):
    """Step doubling assumes the error is proportional to the step: asking for a tolerance below the
    estimate at 20 ms halves the step twice, and each halving must halve the estimate (0.5 for first
    order; within 0.4-0.7 measured on every signal's largest)."""
    out = tmp_path / "out"
    code = main(["run", str(PAPER), "--out", str(out), "--stop", "4", "-q", "--no-plots", "--tolerance", "0.05"])
    status = json.loads((out / "results.csv.status.json").read_text())
    steps = [a["step"] for a in status["error_estimate"]["attempts"]]
    ratios = [a["largest_ratio"] for a in status["error_estimate"]["attempts"]]
    assert code == 0 and steps[:3] == [0.02, 0.01, 0.005], steps
    for coarse, fine in zip(ratios, ratios[1:]):
        assert 0.4 < fine / coarse < 0.7, ratios
    assert status["error_estimate"]["within_tolerance"] is True and ratios[-1] <= 0.05 < ratios[-2]
    assert status["run"]["step"] == steps[-1] and status["completed"] is True  # the kept results are the last run's
    assert status["run"]["tolerance"] == 0.05


# --- traverse run ---------------------------------------------------------------------------------------


def test_a_run_writes_its_estimate_beside_the_csv_and_in_its_status(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["run", str(PAPER), "--out", str(out), "--stop", "1", "-q", "--no-plots"]) == 0
    printed = capsys.readouterr().out
    status = json.loads((out / "results.csv.status.json").read_text())
    est = status["error_estimate"]
    assert est["complete"] is True and est["companion_step"] == 0.04 and est["factor"] == FACTOR
    assert set(est["signals"]) == {lim.signal for lim in DEFAULT_BUDGET}
    assert est["largest_ratio"] == max(s["ratio"] for s in est["signals"].values())
    assert "results.csv.estimate.csv" in status["files"]
    assert f"error estimate: largest {est['largest_ratio']:.2f} of the budget" in printed
    with open(out / "results.csv.estimate.csv", newline="") as f:
        rows = [r for r in csv.reader(f) if not r[0].startswith("#")]
    assert rows[0] == ["time", *est["signals"]]
    table = np.array(rows[1:], dtype=float)
    for j, name in enumerate(rows[0][1:], start=1):
        if est["signals"][name]["metric"] == "max":
            assert np.max(table[:, j]) == pytest.approx(est["signals"][name]["value"])
    # its time column: the companion's points in the run but the controller samples
    assert table[-1, 0] == pytest.approx(0.96) and np.allclose(np.diff(table[:4, 0]), 0.04)


def test_a_signal_over_its_budget_is_a_warning_naming_it_and_when(tmp_path, capsys):
    out = tmp_path / "out"
    argv = ["run", str(PAPER), "--out", str(out), "--stop", "3.6", "-q", "--no-plots"]  # past the 3 s shift
    code = main([*argv, "--budget", "speed=1e-9"])
    err = capsys.readouterr().err
    est = json.loads((out / "results.csv.status.json").read_text())["error_estimate"]
    when = est["signals"]["speed"]["time"]
    assert code == 0 and "warning: the estimated error of speed is over its budget" in err
    assert f"largest at {when:.2f} s" in err and est["largest"]["signal"] == "speed"
    assert err.count("warning: the estimated error of") == 1  # only the signal over its budget


@pytest.mark.slow  # five runs, down to 1.25 ms
def test_a_tolerance_not_met_at_a_sixteenth_of_the_step_exits_1_with_the_finest_results_kept(tmp_path, capsys):
    out = tmp_path / "out"
    argv = ["run", str(PAPER), "--out", str(out), "--stop", "3.2", "-q", "--no-plots"]  # past the 3 s shift
    code = main([*argv, "--budget", "speed=1e-12", "--tolerance", "1"])
    err = capsys.readouterr().err
    status = json.loads((out / "results.csv.status.json").read_text())
    steps = [a["step"] for a in status["error_estimate"]["attempts"]]
    assert code == 1 and steps == [0.02, 0.01, 0.005, 0.0025, 0.00125]
    assert status["completed"] is True and status["error_estimate"]["within_tolerance"] is False
    assert "the tolerance 1 was not met down to step 0.00125 s" in err and "Traceback" not in err
    assert err.count("again at") == 4


def test_the_scenario_can_ask_for_a_tolerance_and_bad_ones_are_named(tmp_path, capsys):
    base = PAPER.read_text()
    good = tmp_path / "good.toml"
    good.write_text(base.replace("\n[simulation]\n", "\n[simulation]\ntolerance = 2.0\n", 1))
    assert load_experiment(good).tolerance == 2.0
    for value in ("0", "-1", '"half"', "nan", "true"):
        bad = tmp_path / "bad.toml"
        bad.write_text(base.replace("\n[simulation]\n", f"\n[simulation]\ntolerance = {value}\n", 1))
        assert main(["run", str(bad), "--out", str(tmp_path / "o"), "-q", "--no-plots"]) == 2
        err = capsys.readouterr().err
        assert "simulation.tolerance" in err and "Traceback" not in err, (value, err)
    assert main(["run", str(good), "--out", str(tmp_path / "o"), "-q", "--no-estimate"]) == 2
    assert "simulation.tolerance asks for the error estimate that --no-estimate turns off" in capsys.readouterr().err
    for value in ("0", "-0.5", "inf", "nan", "x"):
        assert main(["run", str(PAPER), "--tolerance", value]) == 2
        assert "--tolerance" in capsys.readouterr().err
    assert main(["run", str(PAPER), "--budget", "speeed=1"]) == 2
    assert "unknown signal 'speeed'" in capsys.readouterr().err


def test_a_system_without_a_tractor_runs_and_says_it_has_nothing_to_estimate(tmp_path, capsys):
    engine = tmp_path / "engine.toml"  # one engine FMU, throttle held: none of the budget's signals
    engine.write_text(
        f'[simulation]\nstop = 0.4\nstep = 0.02\n[components.e]\nfmu = "{ROOT / "fmus" / "engine.fmu"}"\n'
    )
    assert main(["run", str(engine), "--out", str(tmp_path / "o"), "-q", "--no-plots"]) == 0
    out, err = capsys.readouterr()
    assert "no error estimate: the system has no tractor body" in out and "warning" not in err
    status = json.loads((tmp_path / "o" / "results.csv.status.json").read_text())
    assert status["completed"] is True and status["error_estimate"]["complete"] is False
    # asked for a tolerance it cannot check: the run is kept, the command says so and exits 1
    assert main(["run", str(engine), "--out", str(tmp_path / "o"), "-q", "--no-plots", "--tolerance", "1"]) == 1
    assert "warning: no error estimate" in capsys.readouterr().err


@pytest.mark.slow
def test_an_ssp_export_of_the_convoy_finds_its_tractors_by_their_fmus(tmp_path, capsys):
    """An SSP system has no [vehicles]: the tractors are the ``<v>.body`` components, a leader the one whose
    controller is the leader driver's FMU; the estimate is the same kind as the scenario's."""
    ssp = tmp_path / "lf.ssp"
    assert main(["export-ssp", str(PAPER), str(ssp), "--stop", "1.2"]) == 0
    out = tmp_path / "out"
    assert main(["run", str(ssp), "--out", str(out), "-q", "--no-plots"]) == 0
    est = json.loads((out / "results.csv.status.json").read_text())["error_estimate"]
    assert set(est["signals"]) == {lim.signal for lim in DEFAULT_BUDGET} and est["complete"] is True
    assert "error estimate: largest" in capsys.readouterr().out
    # the controllers' sample instants are left out as in a scenario's run: Ts from their scenario.Ts
    times = [float(r.split(",")[0]) for r in (out / "results.csv.estimate.csv").read_text().splitlines()[2:]]
    assert times and not any(abs(t / 0.1 - round(t / 0.1)) < 1e-6 for t in times)


def test_no_estimate_writes_none(tmp_path):
    out = tmp_path / "out"
    assert main(["run", str(PAPER), "--out", str(out), "--stop", "0.4", "-q", "--no-plots", "--no-estimate"]) == 0
    assert "error_estimate" not in json.loads((out / "results.csv.status.json").read_text())
    assert not (out / "results.csv.estimate.csv").exists()


@pytest.mark.slow
def test_a_companion_that_diverges_leaves_the_run_with_an_estimate_marked_short(tmp_path, capsys):
    """Swedish snow at 60 ms: its companion at 120 ms does not converge at 20.52 s (the same on every CPU: the
    coupling's least squares are scalar Python, tests/test_coupling_numerics.py). The run is fine; the
    estimate covers it up to there, and says so. (At 40 ms the 80 ms companion stopped at 14.6 s until an
    iteration kept its best guess through a flipped decision that went far off: it converges now.)"""
    out = tmp_path / "out"
    argv = ["run", str(SWEDEN), "--out", str(out), "--stop", "24", "--step", "0.06", "--output-interval", "0.06"]
    code = main([*argv, "-q", "--no-plots"])
    err = capsys.readouterr().err
    status = json.loads((out / "results.csv.status.json").read_text())
    est = status["error_estimate"]
    assert code == 0 and status["completed"] is True
    assert est["complete"] is False and re.search("did not converge|diverged", est["companion_error"])
    assert est["until"] == pytest.approx(20.52, abs=1e-9)  # the last point both runs reached
    assert f"the error estimate covers the run only to {est['until']:g} s of 24 s" in err
    assert (out / "results.csv.estimate.csv").read_text().splitlines()[-1].startswith("# estimate ends at t = ")


# --- the companion's process ------------------------------------------------------------------------------


def gone(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ")[1].split()[0] == "Z"  # a zombie is gone (its parent reaps it)
    except FileNotFoundError:
        return True


def wait_until(predicate, timeout: float = 20.0) -> bool:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


@pytest.mark.skipif(not hasattr(os, "fork"), reason="the companion runs in a forked process")
def test_a_cancelled_companion_is_killed_and_reaped(paper):
    companion = CompanionRun(plan_estimate(paper.replace(stop=60.0))).start()
    pid = companion.pid
    assert pid is not None and not gone(pid)
    companion.cancel()
    assert companion.pid is None and wait_until(lambda: gone(pid), 5.0)
    with pytest.raises(ChildProcessError):
        os.waitpid(pid, os.WNOHANG)  # reaped: no zombie left to this process


@pytest.mark.skipif(not hasattr(os, "fork"), reason="the companion runs in a forked process")
def test_the_companion_runs_behind_the_run_at_a_lower_priority(paper):
    """The run's process is what the wall time waits for: the companion yields to it (and to the supervisor
    writing the rows) where they share a core."""
    from orchestrator.companion import NICE

    companion = CompanionRun(plan_estimate(paper.replace(stop=60.0))).start()
    try:
        pid = companion.pid
        assert pid is not None
        ours = os.getpriority(os.PRIO_PROCESS, 0)
        assert wait_until(lambda: os.getpriority(os.PRIO_PROCESS, pid) == min(19, ours + NICE), 5.0)
    finally:
        companion.cancel()
    assert NICE > 0


@pytest.mark.skipif(not hasattr(os, "fork"), reason="the companion runs in a forked process")
def test_a_companion_still_running_when_the_timeout_runs_out_is_given_up_and_killed(paper):
    from orchestrator.companion import CompanionLost
    from orchestrator.interrupt import STOP_REQUEST

    companion = CompanionRun(plan_estimate(paper.replace(stop=3600.0))).start()
    pid = companion.pid
    STOP_REQUEST.limit(0.3)
    try:
        t0 = time.monotonic()
        with pytest.raises(CompanionLost, match="--timeout 0.3 s ran out"):
            companion.result()
        assert time.monotonic() - t0 < 5.0
    finally:
        STOP_REQUEST.limit(None)
    assert pid is not None and wait_until(lambda: gone(pid), 5.0)


@pytest.mark.skipif(not hasattr(os, "fork"), reason="the companion runs in a forked process")
def test_a_companion_whose_parent_died_stops_on_its_own(paper):
    """The parent killed before it could cancel (SIGKILL of an in-process run): the orphan notices at its
    next communication point and exits, instead of running on unseen (here: an hour of simulated time)."""
    reader, writer = os.pipe()
    parent = os.fork()
    if parent == 0:
        try:
            companion = CompanionRun(plan_estimate(paper.replace(stop=3600.0))).start()
            os.write(writer, str(companion.pid).encode())
        finally:
            os._exit(0)  # without cancel()
    os.close(writer)
    pid = int(os.read(reader, 32))
    os.close(reader)
    os.waitpid(parent, 0)
    try:
        assert wait_until(lambda: gone(pid), 10.0), "the orphaned companion ran on"
    finally:
        if not gone(pid):
            os.kill(pid, signal.SIGKILL)


@pytest.mark.slow
def test_an_interrupted_run_leaves_no_companion(tmp_path):
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [sys.executable, "-m", "orchestrator.entry", "run", str(PAPER), "--out", str(out), "-q", "--no-plots"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    csv_path = out / "results.csv"
    assert wait_until(lambda: csv_path.exists() and len(csv_path.read_text().splitlines()) > 50, 60.0)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert wait_until(lambda: not processes_naming(out), 5.0), processes_naming(out)


def processes_naming(path: Path) -> list[int]:
    """The live processes whose command line names ``path`` (a forked companion keeps its parent's)."""
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit() and int(entry.name) != os.getpid():
            try:
                if str(path).encode() in (entry / "cmdline").read_bytes() and not gone(int(entry.name)):
                    found.append(int(entry.name))
            except OSError:
                continue
    return found
