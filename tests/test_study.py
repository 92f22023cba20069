"""`traverse study-step`: the summary (orders, stability limits, recommendation) from known errors, and a
short run of the command writing its table and plots."""

from __future__ import annotations

import json
import math

import pytest

from orchestrator.study import DEFAULT_BUDGET, SIGNAL_KEYS, CaseResult, summarize
from orchestrator.study_summary import CPU_TIE

METRIC = {lim.signal: lim.metric for lim in DEFAULT_BUDGET}
LIMIT = {lim.signal: lim.value for lim in DEFAULT_BUDGET}


def case(algorithm, h, *, order=1.0, fraction_at_10ms=0.5, cpu=None, unstable_at=None):
    """Errors e = f L (h / 10 ms)^order of every budget limit L: within budget while f (h/10 ms)^p <= 1."""
    if unstable_at is not None:
        return CaseResult(algorithm=algorithm, step=h, status="unstable", failed_at=unstable_at)
    ratio = fraction_at_10ms * (h / 1e-2) ** order
    errors = {s: {METRIC[s]: ratio * LIMIT[s]} for s in SIGNAL_KEYS}
    return CaseResult(
        algorithm=algorithm, step=h, status="ok", errors=errors, cpu_time=cpu if cpu is not None else 0.05 / h
    )


def test_summary_orders_limits_and_the_fastest_run_within_budget():
    steps = (1e-3, 2e-3, 5e-3, 1e-2, 2e-2)
    cases = (
        [case("a", h, order=1.0) for h in steps[:4]]
        + [case("a", 2e-2, unstable_at=21.5)]
        + [case("b", h, order=2.0, fraction_at_10ms=2.0, cpu=0.02 / h) for h in steps]
    )
    result = summarize("x.toml", 30.0, steps, ("a", "b"), DEFAULT_BUDGET, cases, 1.0, 1.0)
    for signal in SIGNAL_KEYS:
        assert result.orders["a"][signal] == pytest.approx(1.0, abs=1e-9)
        assert result.orders["b"][signal] == pytest.approx(2.0, abs=1e-9)
    assert result.stability_limit["a"] == {"largest_stable": 1e-2, "smallest_unstable": 2e-2, "failed_at": 21.5}
    assert result.stability_limit["b"]["smallest_unstable"] is None
    # a: 0.5 (h / 10 ms) <= 1 up to its largest stable 10 ms; b: 2 (h / 10 ms)^2 <= 1 up to 7.07 ms -> 5 ms
    assert result.recommended == {"a": 1e-2, "b": 5e-3}
    # the faster of the two: a at 10 ms costs 5 s of CPU, b at 5 ms 4 s
    rec = result.recommendation
    assert (rec["algorithm"], rec["step"]) == ("b", 5e-3)
    assert rec["cpu_time"] == pytest.approx(4.0) and rec["budget_ratio"] == pytest.approx(0.5)


def test_no_recommendation_when_nothing_meets_the_budget():
    cases = [case("a", h, fraction_at_10ms=20.0) for h in (1e-3, 2e-3)]
    result = summarize("x.toml", 30.0, (1e-3, 2e-3), ("a",), DEFAULT_BUDGET, cases, 1.0, 1.0)
    assert result.recommended == {"a": None} and result.recommendation is None
    assert math.isfinite(cases[0].budget_ratio(DEFAULT_BUDGET)) and not cases[0].meets(DEFAULT_BUDGET)


@pytest.mark.slow
def test_study_step_command_writes_its_table_plots_and_recommendation(tmp_path, capsys):
    from orchestrator.cli import main

    out = tmp_path / "study"
    # 0-3.4 s: the leader's shift at 3 s, which Gauss-Seidel meets at either step
    assert (
        main(
            [
                "study-step",
                "scenarios/leader_follower.toml",
                "--steps",
                "0.01",
                "0.02",
                "--algorithms",
                "gauss-seidel",
                "gauss-seidel-iterative",
                "--stop",
                "3.4",
                "--out",
                str(out),
                "-q",
            ]
        )
        == 0
    )
    for name in ("study.md", "study.csv", "study.json", "errors.png", "wall_time.png"):
        assert (out / name).stat().st_size > 500, name
    data = json.loads((out / "study.json").read_text())
    cases = data["cases"]
    assert {(c["algorithm"], c["step"]) for c in cases} == {
        (a, h) for a in ("gauss-seidel", "gauss-seidel-iterative") for h in (0.01, 0.02)
    }
    assert all(c["status"] == "ok" for c in cases)
    rec = data["recommendation"]

    # the recommendation is the cheapest run within budget, the most accurate of those costing the same
    # (within CPU_TIE of the cheapest: the machine's spread)
    def ratio(c):
        values = [c["errors"][s][METRIC[s]] / LIMIT[s] for s in SIGNAL_KEYS]
        return max(v for v in values if not math.isnan(v))

    within = [c for c in cases if ratio(c) <= 1.0]
    cheapest = min(c["cpu_time"] for c in within)
    tied = [c for c in within if c["cpu_time"] <= cheapest * (1 + CPU_TIE)]
    best = min(tied, key=lambda c: (ratio(c), c["cpu_time"]))
    assert (rec["algorithm"], rec["step"]) == (best["algorithm"], best["step"])
    picked = next(c for c in cases if (c["algorithm"], c["step"]) == (rec["algorithm"], rec["step"]))
    assert rec["cpu_time"] == best["cpu_time"] == picked["cpu_time"]
    assert rec["budget_ratio"] == pytest.approx(ratio(picked))
    assert "Recommended" in (out / "study.md").read_text()
    capsys.readouterr()
    assert main(["study-step", "scenarios/leader_follower.toml", "--budget", "headin=1"]) == 2
    assert "did you mean 'heading'" in capsys.readouterr().err
