"""`traverse study-step` over several scenarios: the combined verdict from known errors (a case counts only
if it meets the budget on every scenario, its cost summed), steps off the output grid compared on the
reference's finer grid, every scenario's problems reported together, and a short real study of two
scenarios."""

from __future__ import annotations

import csv
import hashlib
import json
import logging
import math
from pathlib import Path

import numpy as np
import pytest

from orchestrator.cli import main
from orchestrator.exit_codes import EXIT_BAD_INPUT
from orchestrator.study import (
    DEFAULT_BUDGET,
    DEFAULT_STEPS,
    SIGNAL_KEYS,
    CaseResult,
    case_output_interval,
    combine,
    parse_budget,
    reference_interval,
    reference_rows,
    summarize,
)
from orchestrator.study_summary import CPU_TIE

ROOT = Path(__file__).resolve().parents[1]
PAPER = "scenarios/leader_follower.toml"
SWEDEN = "scenarios/regimes/snow_sweden.toml"
METRIC = {lim.signal: lim.metric for lim in DEFAULT_BUDGET}
LIMIT = {lim.signal: lim.value for lim in DEFAULT_BUDGET}
STEPS = (5e-3, 1e-2, 2e-2)


def run(scenario, algorithm, h, ratio, cpu, unstable_at=None):
    """A run whose every budgeted error is ``ratio`` of its limit, of ``cpu`` s."""
    if unstable_at is not None:
        return CaseResult(algorithm, h, "unstable", failed_at=unstable_at, scenario=scenario)
    errors = {s: {METRIC[s]: ratio * LIMIT[s]} for s in SIGNAL_KEYS}
    return CaseResult(
        algorithm,
        h,
        "ok",
        errors=errors,
        cpu_time=cpu,
        wall_time=2 * cpu,
        real_time_factor=30 / (2 * cpu),
        scenario=scenario,
    )


def two_scenarios():
    """A: everything within budget, b the cheaper; B: a only up to 10 ms (0.9 (h / 10 ms)), b unstable at
    20 ms and twice as dear as on A."""
    a_runs = [run("A", "a", h, 0.5 * h / 1e-2, 0.05 / h) for h in STEPS] + [
        run("A", "b", h, 0.2 * h / 1e-2, 0.04 / h) for h in STEPS
    ]
    b_runs = (
        [run("B", "a", h, 0.9 * h / 1e-2, 0.05 / h) for h in STEPS]
        + [run("B", "b", h, 0.3 * h / 1e-2, 0.08 / h) for h in STEPS[:2]]
        + [run("B", "b", 2e-2, 0, 0, unstable_at=21.5)]
    )
    parts = [
        summarize(s, 30.0, STEPS, ("a", "b"), DEFAULT_BUDGET, r, 1.0, 2.0) for s, r in (("A", a_runs), ("B", b_runs))
    ]
    return parts, combine(parts)


def test_a_case_counts_only_where_it_meets_the_budget_on_every_scenario_and_its_cost_is_summed():
    (alone_a, alone_b), both = two_scenarios()
    # on A alone: a and b within budget up to 20 ms; b there is the cheaper (2 s against 2.5 s)
    assert alone_a.recommended == {"a": 2e-2, "b": 2e-2}
    assert (alone_a.recommendation["algorithm"], alone_a.recommendation["step"]) == ("b", 2e-2)
    # on B alone: a within budget up to 10 ms (0.9), b unstable at 20 ms
    assert alone_b.recommended == {"a": 1e-2, "b": 1e-2}
    # together: both at 10 ms; a costs 5 + 5 = 10 s, b 4 + 8 = 12 s, so a, although A alone prefers b
    assert both.recommended == {"a": 1e-2, "b": 1e-2}
    rec = both.recommendation
    assert (rec["algorithm"], rec["step"]) == ("a", 1e-2)
    assert rec["cpu_time"] == pytest.approx(10.0) and rec["wall_time"] == pytest.approx(20.0)
    assert rec["budget_ratio"] == pytest.approx(0.9)
    assert rec["budget_ratios"] == pytest.approx({"A": 0.5, "B": 0.9})
    assert rec["real_time_factor"] == pytest.approx(60.0 / 20.0)  # 2 x 30 s simulated in 20 s of wall
    # stability: b unstable on B at 20 ms is unstable together, failing where B failed
    assert both.stability_limit["b"] == {"largest_stable": 1e-2, "smallest_unstable": 2e-2, "failed_at": 21.5}
    assert both.stability_limit["a"] == {"largest_stable": 2e-2, "smallest_unstable": None, "failed_at": None}
    ab20 = both.combined_case("a", 2e-2)
    assert ab20 is not None and ab20.status == "ok" and not ab20.meets(DEFAULT_BUDGET)
    assert ab20.ratios(DEFAULT_BUDGET) == pytest.approx({"A": 1.0, "B": 1.8})
    assert math.isinf(both.combined_case("b", 2e-2).budget_ratio(DEFAULT_BUDGET))
    assert len(both.cases) == 12 and both.scenarios == ["A", "B"] and both.reference_cpu_time == 4.0


def test_the_recommendation_is_the_fastest_case_within_budget_not_the_largest_step():
    """An iterated master whose evaluations per step grow with the step: 20 ms within budget on both
    scenarios but dearer than 10 ms (as the slipping clutch's regimes make gauss-seidel-iterative at 25-50 ms
    against 20 ms). The table keeps the largest step within budget; the recommendation is the cheapest."""
    cpu = {5e-3: 4.0, 1e-2: 1.0, 2e-2: 3.0}
    parts = [
        summarize(s, 30.0, STEPS, ("a",), DEFAULT_BUDGET, [run(s, "a", h, 0.5, cpu[h]) for h in STEPS], 1.0, 1.0)
        for s in ("A", "B")
    ]
    both = combine(parts)
    assert both.recommended == {"a": 2e-2}
    assert (both.recommendation["step"], both.recommendation["cpu_time"]) == (1e-2, pytest.approx(2.0))


def test_of_cases_costing_the_same_within_the_machines_spread_the_most_accurate_is_recommended():
    """20 and 40 ms as the regimes measured them on an idle machine: 11.2 and 11.1 s CPU (1 % apart, within
    run-to-run noise), 0.15 and 0.28 of the budget: the 40 ms step buys nothing measurable."""
    runs = [run("A", "a", 2e-2, 0.15, 11.2), run("A", "a", 4e-2, 0.28, 11.1), run("A", "a", 1e-2, 0.08, 20.5)]
    result = summarize("A", 30.0, (1e-2, 2e-2, 4e-2), ("a",), DEFAULT_BUDGET, runs, 1.0, 1.0)
    assert (result.recommendation["step"], result.recommendation["cpu_time"]) == (2e-2, 11.2)
    # a real difference in cost decides: 40 ms at 8 s is recommended
    runs[1] = run("A", "a", 4e-2, 0.28, 8.0)
    result = summarize("A", 30.0, (1e-2, 2e-2, 4e-2), ("a",), DEFAULT_BUDGET, runs, 1.0, 1.0)
    assert result.recommendation["step"] == 4e-2


def test_nothing_recommended_when_no_case_meets_the_budget_on_every_scenario():
    """A accepts only a at 5 ms, B only b at 5 ms: together nothing."""
    a = [run("A", "a", 5e-3, 0.5, 1.0), run("A", "b", 5e-3, 1.5, 1.0)]
    b = [run("B", "a", 5e-3, 1.5, 1.0), run("B", "b", 5e-3, 0.5, 1.0)]
    parts = [summarize(s, 30.0, (5e-3,), ("a", "b"), DEFAULT_BUDGET, r, 1.0, 1.0) for s, r in (("A", a), ("B", b))]
    assert parts[0].recommendation is not None and parts[1].recommendation is not None
    both = combine(parts)
    assert both.recommended == {"a": None, "b": None} and both.recommendation is None


def test_one_scenario_is_its_own_verdict():
    parts, _ = two_scenarios()
    assert combine(parts[:1]) is parts[0] and "budget_ratios" not in parts[0].recommendation


def test_the_report_of_several_scenarios_shows_them_side_by_side(tmp_path):
    from orchestrator.study_report import markdown, table_rows

    _, both = two_scenarios()
    md = markdown(both)
    assert md.startswith("# Step study: A, B, 0-30 s")
    assert "**Recommended: a at h = 10 ms** (10.0 s CPU and 20.0 s wall over the 2 scenarios" in md
    assert "| algorithm | h [ms] | A | B | every scenario | cpu [s] | wall [s] |" in md
    assert "| a | 20 | 1 | **1.8** | 1.8 (misses the budget) | 5.0 | 10.0 |" in md
    assert "| b | 20 | 0.4 | unstable at t = 21.500 s | unstable (misses the budget) |  |  |" in md
    assert "\n## A\n" in md and "\n## B\n" in md
    rows = table_rows(both)
    assert rows[0][:3] == ["scenario", "algorithm", "step_s"] and {r[0] for r in rows[1:]} == {"A", "B"}
    assert len(rows) == 1 + 12


def test_steps_off_the_output_grid_record_at_their_own_multiple_and_the_reference_holds_every_time():
    assert case_output_interval(0.02, 0.001) == 0.02  # a whole number of steps: the scenario's
    assert case_output_interval(0.02, 0.025) == 0.025 and case_output_interval(0.02, 0.05) == 0.05
    assert case_output_interval(0.02, 0.003) == pytest.approx(0.021)  # 7 steps
    assert reference_interval(0.02, DEFAULT_STEPS, 0.1) == 0.02
    assert reference_interval(0.02, (0.02, 0.025), 0.1) == pytest.approx(0.005)
    assert reference_interval(0.02, (0.05,), 0.1) == pytest.approx(0.05)  # no case records every 20 ms
    assert reference_interval(0.02, (0.02, 0.05), 0.1) == pytest.approx(0.01)
    ref = np.arange(0, 601) * 0.005
    run_times = np.arange(0, 121) * 0.025
    rows = reference_rows(ref, run_times)
    assert np.array_equal(rows, np.arange(0, 601, 5))
    with pytest.raises(Exception, match="no output at t = 0.01 s"):
        reference_rows(np.arange(0, 151) * 0.02, np.array([0.0, 0.01]))


def bad_files(tmp_path: Path) -> tuple[Path, Path, list[str]]:
    """Two bad scenario files and the problems each must be reported with."""
    bad_key = tmp_path / "bad_key.toml"
    bad_key.write_text(f'base = "{ROOT / PAPER}"\n[simulation]\nstep = -1\nstopp = 3\n')
    bad_base = tmp_path / "bad_base.toml"
    bad_base.write_text('base = "missing.toml"\n')
    return (
        bad_key,
        bad_base,
        [
            f"{bad_key}: simulation.step: expected a positive number, got -1",
            f"{bad_key}: simulation.stopp: unknown key",
            f"{bad_base}: base: {tmp_path / 'missing.toml'}: base scenario file not found",
        ],
    )


def study_errors(capsys, argv: list[str]) -> str:
    assert main([*argv, "-q"]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return err


def test_the_problems_of_every_bad_file_of_a_study_come_together(tmp_path, capsys):
    bad_key, bad_base, expected = bad_files(tmp_path)
    out = tmp_path / "study"
    err = study_errors(capsys, ["study-step", str(bad_key), str(bad_base), "--steps", "0.02", "--out", str(out)])
    assert "the study's 2 scenario files: " in err
    for message in expected:
        assert message in err, (message, err)
    assert not (out / "study.json").exists()
    # the study quietens the FMUs' loggers for its own run only: in a caller's process they are as before
    # (left at CRITICAL, they once hid every later run's FMU messages in this process)
    assert logging.getLogger("traverse.instance").level == logging.getLogger("traverse.fmu").level == logging.NOTSET


@pytest.mark.slow
def test_bad_files_among_good_ones_are_reported_together_before_anything_runs(tmp_path, capsys):
    bad_key, bad_base, expected = bad_files(tmp_path)
    out = tmp_path / "study"
    argv = ["study-step", PAPER, str(bad_key), str(bad_base), "--steps", "0.02", "--stop", "3.4", "--out", str(out)]
    err = study_errors(capsys, argv)
    for message in expected:
        assert message in err, (message, err)
    assert PAPER + ":" not in err and not (out / "study.json").exists()
    # a window the steps do not divide, and a scenario given twice: named, nothing run
    argv = ["study-step", PAPER, SWEDEN, PAPER, "--steps", "0.03", "--stop", "3.4", "--out", str(out)]
    err = study_errors(capsys, argv)
    assert f"{PAPER}: given twice" in err
    assert f"{SWEDEN}: the window 0-3.4 s is not a whole number of steps of [0.03] s" in err
    assert not (out / "study.json").exists()


def sha(path: str) -> str:
    return hashlib.sha256((ROOT / path).read_bytes()).hexdigest()


@pytest.mark.slow
def test_a_study_of_two_scenarios_recommends_the_fastest_case_within_budget_on_both(tmp_path, capsys):
    """The paper's case and Swedish snow, 0-3.4 s (the shift at 3 s), at 20 ms and at 25 ms (off the
    20 ms output grid). An engine-speed budget of 10 rpm RMS: plain Gauss-Seidel keeps it on firm snow
    (about 3-4 rpm) and misses it on Swedish snow (about 14-18 rpm), so it is ruled out."""
    out = tmp_path / "study"
    algorithms = ("gauss-seidel", "gauss-seidel-iterative")
    argv = ["study-step", PAPER, SWEDEN, "--steps", "0.02", "0.025", "--algorithms", *algorithms]
    argv += ["--budget", "engine_speed.rms=10", "--stop", "3.4", "--out", str(out), "-q"]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    data = json.loads((out / "study.json").read_text())
    budget = parse_budget("engine_speed.rms=10")
    assert [(s["path"], s["sha256"]) for s in data["scenarios"]] == [(PAPER, sha(PAPER)), (SWEDEN, sha(SWEDEN))]
    assert data["scenarios"][1]["bases"] == [
        {"path": "scenarios/regimes/../leader_follower.toml", "sha256": sha(PAPER)}
    ]
    assert [s["source"] for s in data["run"]["sources"]] == [PAPER, SWEDEN]
    cases = data["cases"]
    assert {(c["scenario"], c["algorithm"], c["step"]) for c in cases} == {
        (s, a, h) for s in (PAPER, SWEDEN) for a in algorithms for h in (0.02, 0.025)
    }
    # the 25 ms runs recorded every step, compared on the reference's 5 ms grid
    assert {c["output_interval"] for c in cases if c["step"] == 0.025} == {0.025}
    assert [s["reference_output_interval"] for s in data["scenarios"]] == pytest.approx([0.005, 0.005])

    def meets(c):
        if c["status"] != "ok":
            return False
        return all(c["errors"][lim.signal][lim.metric] <= lim.value for lim in budget)

    ok = {(c["scenario"], c["algorithm"], c["step"]): meets(c) for c in cases}
    # the construction: a case firm snow accepts and Swedish snow rules out
    assert ok[(PAPER, "gauss-seidel", 0.025)] and not ok[(SWEDEN, "gauss-seidel", 0.025)]
    both = {(a, h) for a in algorithms for h in (0.02, 0.025) if ok[(PAPER, a, h)] and ok[(SWEDEN, a, h)]}
    assert both and all(a == "gauss-seidel-iterative" for a, _ in both)
    cpu = {(a, h): sum(c["cpu_time"] for c in cases if (c["algorithm"], c["step"]) == (a, h)) for a, h in both}

    def ratio(case):  # the worst error against its limit over both scenarios
        mine = [c for c in cases if (c["algorithm"], c["step"]) == case]
        return max(c["errors"][lim.signal][lim.metric] / lim.value for c in mine for lim in budget)

    # the cheapest case within budget on both (CPU summed), the most accurate of those costing the same
    tied = [case for case in both if cpu[case] <= min(cpu.values()) * (1 + CPU_TIE)]
    best = min(tied, key=lambda case: (ratio(case), cpu[case]))
    rec = data["recommendation"]
    assert (rec["algorithm"], rec["step"]) == best and rec["cpu_time"] == pytest.approx(cpu[best])
    assert data["scenarios"][0]["recommended"]["gauss-seidel"] is not None  # firm snow alone accepts it
    assert data["recommended"]["gauss-seidel"] is None
    assert f"recommended: {best[0]} at h = {best[1]:g} s" in printed and "on every scenario" in printed
    md = (out / "study.md").read_text()
    assert "leader_follower.toml, snow_sweden.toml" in md and f"## {PAPER}" in md and f"## {SWEDEN}" in md
    with open(out / "study.csv", newline="") as fh:
        assert {row["scenario"] for row in csv.DictReader(fh)} == {PAPER, SWEDEN}
    for name in ("errors.png", "wall_time.png"):
        assert (out / name).stat().st_size > 500
