"""Switches resolved inside a fixed communication step (orchestrator/algorithms/refine.py).

A hysteresis relay drives an integrator, x' = +-rate: x rises from 0 at rate 1 until it reaches ``high``,
then falls until ``low``. Its exact switch times are high / rate, then that plus (high - low) / rate, and
so on: the relay's decisions must land within one internal step (``switch_step``) of them although the
communication step is 0.1 s, and the recorded grid must stay that of the communication step.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from orchestrator.observers import MemoryRecorder
from orchestrator.simulation import Simulation
from orchestrator.structure import Component, Connection, build_structure

HIGH, LOW, RATE = 0.5337, 0.1213, 1.0
H = 0.1


def relay_loop(fmus, *, indicators: bool):
    return build_structure(
        [
            Component(
                "relay",
                fmus["example_relay"],
                parameters={"high": HIGH, "low": LOW, "rate": RATE},
                switch_indicators=("switch_indicator",) if indicators else (),
            ),
            Component("tank", fmus["example_integrator"]),
        ],
        [Connection(("relay", "drive"), ("tank", "u")), Connection(("tank", "y"), ("relay", "x"))],
    )


def run(structure, algorithm: str, stop: float, **options):
    rec = MemoryRecorder()
    with Simulation(structure, H, algorithm, [rec], algorithm_options=options) as sim:
        sim.run(stop)
        assert sim.algorithm is not None
        diagnostics = sim.algorithm.diagnostics()
    return rec, diagnostics


def exact_switch_times(stop: float) -> list[float]:
    times, t, dwell = [], HIGH / RATE, (HIGH - LOW) / RATE
    while t < stop:
        times.append(t)
        t += dwell
    return times


def effective_switches(t: np.ndarray, x: np.ndarray) -> list[tuple[float, float]]:
    """(time, x) where the drive reversed, from the recorded grid alone: x is piecewise linear with slopes
    +-RATE, so a step whose end differs from a straight continuation holds one reversal, placed exactly."""
    out, slope = [], RATE
    for a, b, x0, x1 in zip(t[:-1], t[1:], x[:-1], x[1:], strict=True):
        if abs((x1 - x0) - slope * (b - a)) < 1e-9:
            continue
        e = ((x1 - x0) / slope + a + b) / 2  # x1 = x0 + slope (e - a) - slope (b - e)
        out.append((e, x0 + slope * (e - a)))
        slope = -slope
    return out


@pytest.mark.parametrize("algorithm", ["gauss-seidel-iterative", "jacobi-iterative"])
@pytest.mark.parametrize("indicators", [True, False], ids=["indicator", "discrete-change"])
def test_a_switch_inside_a_step_lands_within_the_internal_step_on_the_fixed_grid(example_fmus, algorithm, indicators):
    stop, hf = 2.0, 1e-3
    rec, diag = run(relay_loop(example_fmus, indicators=indicators), algorithm, stop, switch_step=hf)
    # the communication grid is the fixed 0.1 s one
    np.testing.assert_allclose(rec.time, np.arange(21) * H, rtol=0, atol=1e-12)
    reversals = effective_switches(rec.time, rec["tank.y"])
    logged = [s for s in diag["switches"] if s["variable"] == "relay.rising"]
    assert len(reversals) == len(logged) == len(exact_switch_times(stop)) == 4
    assert [s["to"] for s in logged] == [False, True, False, True]
    prev = (0.0, 0.0)
    for i, ((e, x_e), s) in enumerate(zip(reversals, logged, strict=True)):
        # where the recorded trajectory crossed the threshold after the last reversal
        threshold, sign = (HIGH, 1.0) if i % 2 == 0 else (LOW, -1.0)
        crossing = prev[0] + sign * (threshold - prev[1]) / RATE
        # the relay decides at the first internal point past the crossing; the drive may act one internal
        # step later (an internal step whose decision flips between evaluations holds its start values)
        assert crossing <= s["time"] < crossing + hf + 1e-12
        assert s["time"] - 1e-9 <= e <= s["time"] + hf + 1e-9
        assert s["within"] <= hf + 1e-12
        prev = (e, x_e)
    assert diag["refined_steps"] >= 4


def test_without_refinement_the_switch_is_a_step_off(example_fmus):
    """The same system at switch_step 0: the decisions fall on the 0.1 s grid, up to a step from the truth."""
    rec, diag = run(relay_loop(example_fmus, indicators=True), "gauss-seidel-iterative", 2.0, switch_step=0.0)
    got = [s["time"] for s in diag["switches"] if s["variable"] == "relay.rising"]
    assert diag["refined_steps"] == 0
    assert all(abs(t / H - round(t / H)) < 1e-9 for t in got)  # every switch on a communication point
    errors = [abs(a - b) for a, b in zip(got, exact_switch_times(2.0), strict=False)]
    assert max(errors) > 0.01  # the truth lies between grid points (0.5337, 0.9461, ...)


def test_a_scenario_component_names_its_switch_indicators_and_a_wrong_one_is_a_problem(example_fmus, tmp_path, capsys):
    from components.errors import TraverseError
    from orchestrator.api import load_experiment

    def scenario(indicators: str) -> Path:
        path = tmp_path / f"relay{len(indicators)}.toml"
        path.write_text(
            f"""
[simulation]
stop = 1.0
step = 0.1
algorithm = "gauss-seidel-iterative"

[components.relay]
fmu = "{example_fmus["example_relay"].as_posix()}"
switch_indicators = {indicators}
parameters = {{ high = {HIGH}, low = {LOW} }}

[components.tank]
fmu = "{example_fmus["example_integrator"].as_posix()}"

[[connections]]
from = "relay.drive"
to = "tank.u"

[[connections]]
from = "tank.y"
to = "relay.x"
""",
            encoding="utf-8",
        )
        return path

    exp = load_experiment(scenario('["switch_indicator"]'))
    # the command line says which Boolean switches it resolved, and where (the status file has them all)
    from orchestrator.cli import main

    assert main(["run", str(scenario('["switch_indicator"]')), "--out", str(tmp_path / "out"), "--no-plots"]) == 0
    said = capsys.readouterr().out
    assert "switches: relay.rising false at 0.5340 s, relay.rising true at 0.9490 s" in said, said
    assert "(all in results.csv.status.json, diagnostics)" in said
    assert exp.structure.component("relay").switch_indicators == ("switch_indicator",)
    with pytest.raises(TraverseError) as info:
        load_experiment(scenario('["rising", "nope"]'))
    text = str(info.value)
    assert "switch indicator 'rising': expected a Real output of example_relay.fmu (it is a Boolean output)" in text
    assert "switch indicator 'nope': expected a Real output of example_relay.fmu" in text
    with pytest.raises(TraverseError) as info:
        load_experiment(scenario('"switch_indicator"'))
    assert "components.relay.switch_indicators: expected a list of output names" in str(info.value)
