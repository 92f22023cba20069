"""The eight-tractor convoy (scenarios/convoy_8.toml): the column is wired one follower to the tractor
ahead, and a short co-simulation holds the formation it starts in, as the monolithic reference does."""

from __future__ import annotations

import numpy as np
import pytest

from orchestrator.api import prepare_system, run_reference_scenario, run_scenario

pytestmark = [pytest.mark.slow]

SCENARIO = "scenarios/convoy_8.toml"
AHEAD = {"follower1": "leader", **{f"follower{k}": f"follower{k - 1}" for k in range(2, 8)}}


def test_each_follower_is_wired_to_the_tractor_ahead():
    scenario, structure = prepare_system(SCENARIO)
    assert len(structure.names) == 8 * 5
    for follower, ahead in AHEAD.items():
        for target, source in (
            ("leader_x", ("body", "x")),
            ("leader_speed", ("body", "speed")),
            ("leader_throttle", ("controller", "throttle")),
            ("leader_gear", ("controller", "gear_command")),
        ):
            cn = structure.connections[(f"{follower}.controller", target)]
            assert cn.source == (f"{ahead}.{source[0]}", source[1]), (follower, target, cn.source)
    assert (scenario.algorithm, scenario.step) == ("gauss-seidel-iterative", 0.02)


@pytest.fixture(scope="module")
def runs():
    stop = 4.0  # through the leader's shift at 3 s, which every follower repeats from the feed-forward
    names = (
        [f"{v}.body.x" for v in ["leader", *AHEAD]]
        + [f"{v}.body.y" for v in ["leader", *AHEAD]]
        + [f"{f}.controller.longitudinal_error" for f in AHEAD]
        + [f"{v}.clutch_transmission.gear" for v in ["leader", *AHEAD]]
    )
    _, mem = run_scenario(SCENARIO, stop=stop, variables=names)
    ref = run_reference_scenario(SCENARIO, stop=stop)
    return mem, ref


def test_the_column_keeps_its_formation_through_the_shift(runs):
    mem, _ = runs
    for follower, ahead in AHEAD.items():
        gap = np.hypot(
            mem[f"{ahead}.body.x"] - mem[f"{follower}.body.x"], mem[f"{ahead}.body.y"] - mem[f"{follower}.body.y"]
        )
        # Started 50 m behind and 1 m to the right (D_long, D_lat) in the same trim. The controllers step
        # first, in column order, so the leader's new gear and throttle pass down the whole column at the
        # same sample (as in the reference): every tractor does the same, and the gaps stay exact.
        assert np.max(np.abs(gap - np.hypot(50.0, 1.0))) < 1e-6, follower
        assert np.max(np.abs(mem[f"{follower}.controller.longitudinal_error"])) < 1e-6, follower
        # each follower shifts with the tractor ahead: gear 10 at the end, like the leader
        assert mem[f"{follower}.clutch_transmission.gear"][-1] == mem["leader.clutch_transmission.gear"][-1] == 10


def test_the_cosimulated_column_matches_the_monolithic_reference(runs):
    mem, ref = runs
    t = np.asarray(mem.time)
    for v in ["leader", *AHEAD]:
        want = np.interp(t, ref.time, ref.columns[f"{v}.body.x"])
        # the first-order coupling error at 20 ms over 4 s with a shift: 1.2 mm for each tractor
        assert np.max(np.abs(mem[f"{v}.body.x"] - want)) < 5e-3, v
