"""The problem collector the readers share (components/problems.py)."""

from __future__ import annotations

import pytest

from components.problems import Problems, close_match
from orchestrator.errors import ScenarioError


def test_close_match_suggests_only_what_is_close():
    assert close_match("stpo", ["stop", "step", "start"]) in (" (did you mean 'stop'?)", " (did you mean 'step'?)")
    assert close_match("zzz", ["stop", "step"]) == ""


def test_every_problem_raised_at_once_with_its_source():
    problems = Problems()
    problems.raise_if_any(ScenarioError, "a.toml")  # nothing yet: no error
    problems.add("simulation.stop: missing")
    problems.unknown("simulation.stpo", "stpo", ["stop", "step", "start"])
    with pytest.raises(ScenarioError) as err:
        problems.raise_if_any(ScenarioError, "a.toml")
    assert err.value.problems == [
        "simulation.stop: missing",
        "simulation.stpo: unknown key 'stpo' (did you mean 'stop'?)",
    ]
    assert str(err.value) == (
        "a.toml: 2 problem(s)\n  simulation.stop: missing\n  simulation.stpo: unknown key 'stpo' (did you mean 'stop'?)"
    )
