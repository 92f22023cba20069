"""The problem collector the readers share (components/problems.py)."""

from __future__ import annotations

import os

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


def test_a_text_input_larger_than_any_scenario_is_refused_naming_it(tmp_path, monkeypatch):
    from components import problems

    monkeypatch.setattr(problems, "MAX_TEXT", 10)
    path = tmp_path / "big.toml"
    path.write_text("x" * 11)
    with pytest.raises(ScenarioError, match="big.toml: larger than 0 MiB, so not a scenario file"):
        problems.read_text(path, ScenarioError, "scenario file")
    path.write_text("x" * 10)
    assert problems.read_text(path, ScenarioError, "scenario file") == "x" * 10


_DEVICE_COMMANDS = [
    ["run", "/dev/zero", "--out", "{tmp}/run"],
    ["validate", "/dev/urandom"],
    ["plot", "/dev/zero", "--out", "{tmp}/plot"],
    ["view", "/dev/zero", "--out", "{tmp}/replay.html"],
    ["plot-sweep", "/dev/zero"],
    ["sweep", "/dev/zero", "--out", "{tmp}/sweep"],
    ["check-slot", "/dev/zero", "engine"],
    ["inspect", "{tmp}/fifo.fmu"],
]


@pytest.mark.slow
@pytest.mark.skipif(not os.path.exists("/dev/zero") or not hasattr(os, "mkfifo"), reason="Unix devices")
@pytest.mark.parametrize("argv", _DEVICE_COMMANDS, ids=lambda a: a[0])
def test_a_device_given_as_an_input_file_is_bad_input_not_memory_exhausted(tmp_path, argv):
    """/dev/zero was read until the kernel killed the command (or the machine ran out of memory): each reader
    now refuses a device (and an FMU that is a pipe). Run under a 2 GiB address-space limit and a timeout, so
    that a regression fails here instead of taking the machine down."""
    import resource
    import subprocess
    import sys

    os.mkfifo(tmp_path / "fifo.fmu")
    limit = 2 << 30

    def bounded():
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))

    command = [sys.executable, "-m", "orchestrator.entry", *(a.format(tmp=tmp_path) for a in argv)]
    done = subprocess.run(command, capture_output=True, text=True, timeout=120, preexec_fn=bounded)
    said = done.stdout + done.stderr  # check-slot reports on stdout
    assert done.returncode == 2, said
    assert "device" in said or "pipe" in said, said
    assert "Traceback" not in said and "internal error" not in said
