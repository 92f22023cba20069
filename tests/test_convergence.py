"""Co-simulation converges to the monolithic reference as the step shrinks, at the order the study reports.

A short window of the paper's scenario (scenarios/leader_follower.toml): 0-3.4 s, with the leader's shift
from gear 9 to 10 at 3 s (the follower shifts with it through the feed-forward of the leader's gear). Both
tractors start in the straight-line steady state, so until 3 s every error is round-off; the shift, the
clutch's response and the engine's speed jump are what the window measures. The errors are those of the
step study (orchestrator/study.py: positions, speed, engine speed, ... against
orchestrator.api.run_reference_scenario with the same stop), and so is the order: the least-squares slope
of log(error) over log(h) for h = 2, 1, 0.5 ms.
"""

from __future__ import annotations

import numpy as np
import pytest

from orchestrator.api import run_reference_scenario
from orchestrator.scenario import load_scenario
from orchestrator.study import DEFAULT_BUDGET, observed_orders, run_case, vehicle_roles

pytestmark = [pytest.mark.slow]

SCENARIO = "scenarios/leader_follower.toml"
STOP = 3.4
STEPS = (2e-3, 1e-3, 0.5e-3)
METRIC = {lim.signal: lim.metric for lim in DEFAULT_BUDGET}


@pytest.fixture(scope="module")
def reference():
    ref = run_reference_scenario(SCENARIO, stop=STOP)
    roles = vehicle_roles(load_scenario(SCENARIO))
    return ref.time, {k: np.asarray(v) for k, v in ref.columns.items()}, roles, 0.1


def cases(algorithm, reference, steps=STEPS):
    return [run_case(SCENARIO, algorithm, h, STOP, reference=reference)[0] for h in steps]


def test_gauss_seidel_converges_first_order_to_the_reference(reference):
    runs = cases("gauss-seidel", reference)
    assert all(c.status == "ok" for c in runs)
    orders = observed_orders(runs, METRIC)
    # first order: every input is held at a value of the step's start or end (an O(h) coupling error)
    for signal in ("leader_position", "follower_position", "speed", "engine_speed"):
        assert 0.85 < orders[signal] < 1.15, (signal, orders, [c.errors for c in runs])
    # the window has no steering: heading, drawbar and pressure stay at the reference's round-off
    for signal in ("heading", "drawbar", "pressure"):
        assert np.isnan(orders[signal]), (signal, orders)
    for c in runs:
        assert c.meets(DEFAULT_BUDGET), (c.step, c.errors)
    # the shift itself: 0.5 ms leaves the engine speed within a fraction of an rpm (RMS) of the reference
    assert runs[-1].error("engine_speed", "rms") < 0.1


def test_jacobi_follower_lags_the_leaders_feed_forward_by_a_sample_at_every_step(reference):
    # Under Jacobi the follower's controller samples at t_k the leader's commands published at t_k, which are
    # those of the previous sample (the leader's controller publishes a sample's commands one step later):
    # the follower shifts Ts = 0.1 s late whatever the step. The leader itself converges at first order.
    runs = cases("jacobi", reference, STEPS[:2])
    lead = [c.error("leader_position", "max") for c in runs]
    assert 1.8 < lead[0] / lead[1] < 2.2, lead
    speed = [c.error("speed", "max") for c in runs]
    assert speed[1] > 0.9 * speed[0] and speed[1] > 0.02, speed  # no convergence, above the budget


def test_iterated_coupling_converges_first_order_to_the_reference(reference):
    # theta = 1 holds each coupling input at its end-of-step value (implicit Euler in the coupling): first
    # order, like zero-order hold, but without the lag that makes the hose-driver coupling diverge at
    # large steps (the step study); a discrete change (the shift) begins with a micro-step at t_n
    runs = cases("gauss-seidel-iterative", reference, (4e-3, 2e-3, 1e-3))
    assert all(c.status == "ok" for c in runs)
    orders = observed_orders(runs, METRIC)
    for signal in ("leader_position", "follower_position", "speed", "engine_speed"):
        assert 0.8 < orders[signal] < 1.2, (signal, orders, [c.errors for c in runs])
    assert all(c.meets(DEFAULT_BUDGET) for c in runs)
    assert all(1.0 <= c.evaluations_per_step < 2.0 for c in runs), [c.evaluations_per_step for c in runs]


def test_budget_from_the_command_line_overrides_the_default():
    from orchestrator.errors import ScenarioError
    from orchestrator.study import parse_budget

    budget = {
        b.signal: (b.metric, b.value) for b in parse_budget("follower_position=0.05,engine_speed.max=100,pressure=off")
    }
    assert budget["follower_position"] == ("max", 0.05) and budget["engine_speed"] == ("max", 100.0)
    assert "pressure" not in budget and budget["heading"] == ("max", 1e-3)
    with pytest.raises(ScenarioError, match="did you mean 'heading'"):
        parse_budget("headin=1e-3")
    with pytest.raises(ScenarioError, match="positive"):
        parse_budget("speed=-1")


def test_the_shipped_default_holds_through_the_turn_where_zero_order_hold_diverges():
    # The scenario's [simulation] step and algorithm (the study's recommendation) through the leader's turn
    # at 20 s, where the hose-pressure / driver-speed coupling of the steering and body FMUs is stiffest:
    # Gauss-Seidel with zero-order hold at 5 ms diverges there; the iterated coupling at 20 ms stays within
    # the default budget.
    scenario = load_scenario(SCENARIO)
    assert (scenario.algorithm, scenario.step) == ("gauss-seidel-iterative", 0.02)
    stop = 24.0
    ref = run_reference_scenario(SCENARIO, stop=stop)
    reference = (ref.time, {k: np.asarray(v) for k, v in ref.columns.items()}, vehicle_roles(scenario), 0.1)
    shipped = run_case(SCENARIO, scenario.algorithm, scenario.step, stop, reference=reference)[0]
    assert shipped.status == "ok" and shipped.meets(DEFAULT_BUDGET), (shipped.reason, shipped.errors)
    held = run_case(SCENARIO, "gauss-seidel", 5e-3, stop)[0]
    assert held.status == "unstable" and 20.0 < held.failed_at < stop, (held.status, held.failed_at)
