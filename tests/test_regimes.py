"""Every regime scenario (scenarios/regimes/) at the shipped default master and step against its monolithic
reference: the clutch switches where the reference's do (break-away and re-lock within 5 ms of the times its
root finding locates), the co-simulation stays within the step study's default error budget, and the
run's own error estimate (orchestrator/estimate.py) lies within 1 to 10 times its true error.

The windows end 30 s in, past each regime's switches (the 20 s upshift, the 25 s downshift); the full 60 s
runs are the README's table ("Regimes").
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from orchestrator.api import run_reference_scenario, run_scenario
from orchestrator.study_budget import DEFAULT_BUDGET, signal_errors

NOISE = 0.1  # of a signal's budget: below it the true error is the reference's and the sampling's floor

pytestmark = [pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[1]
STOP = 30.0
# the clutch switches each regime holds in the window, per vehicle: (time it happens, locked after), as the
# scenario files describe them; the reference must show them (else the regime is not what it claims) and
# the co-simulation must match the reference
REGIMES = {
    "firm_snow": {"leader": [], "follower": []},
    "snow_sweden": {"leader": [(20.0, 0)], "follower": [(20.0, 0)]},
    "snow_sweden_downshift": {"leader": [(20.0, 0), (25.0, 1)], "follower": [(20.0, 0), (25.0, 1)]},
    "firm_heavy_sled": {"leader": [], "follower": [(20.0, 0)]},
}


def locked_switches(switches, vehicle: str) -> list[tuple[float, int]]:
    return [(s["time"], int(s["to"])) for s in switches if s["variable"] == f"{vehicle}.clutch_transmission.locked"]


@pytest.fixture(scope="module", params=sorted(REGIMES))
def regime(request):
    """(name, reference, the default co-simulation with its error estimate), each regime once."""
    path = ROOT / "scenarios" / "regimes" / f"{request.param}.toml"
    return request.param, run_reference_scenario(path, stop=STOP), run_scenario(path, stop=STOP, estimate=True)


def test_the_default_co_simulation_switches_and_moves_as_the_reference(regime):
    name, ref, run = regime
    result, rec = run
    assert (result.algorithm, result.step_size) == ("gauss-seidel-iterative", 0.02)  # the shipped default
    for vehicle, expected in REGIMES[name].items():
        want = locked_switches(ref.switches, vehicle)
        got = locked_switches(result.diagnostics["switches"], vehicle)
        assert [lock for _, lock in want] == [lock for _, lock in expected], (vehicle, want)
        assert all(abs(t - te) < 0.1 for (t, _), (te, _) in zip(want, expected, strict=True)), (vehicle, want)
        assert [lock for _, lock in got] == [lock for _, lock in want], (vehicle, got, want)
        for (t, _), (t_ref, _) in zip(got, want, strict=True):
            assert abs(t - t_ref) <= 5e-3, (vehicle, t, t_ref)
    roles = {"leader": "leader", "follower": "follower"}
    n = min(len(rec.time), len(ref.time))
    np.testing.assert_allclose(rec.time[:n], ref.time[:n], rtol=0, atol=1e-9)
    errors = signal_errors(rec.data, rec.time, ref.columns, ref.time, roles, 0.1)
    over = {
        f"{limit.signal}.{limit.metric}": errors[limit.signal][limit.metric]
        for limit in DEFAULT_BUDGET
        if not errors[limit.signal][limit.metric] <= limit.value
    }
    assert not over, f"{name}: over the default budget: {over}"


def test_the_runs_error_estimate_is_one_to_ten_times_its_true_error(regime):
    """The estimate a user sees against the error it estimates: the run's largest (the status file's
    ``largest_ratio``, what the warning compares with the budget) and every signal's where the true error
    is above the noise (a tenth of its budget; below, the estimate only has to stay under the budget)."""
    name, ref, run = regime
    result, rec = run
    assert run.estimate is not None and run.estimate.complete, run.estimate_note
    assert run.estimate.caveats == (), [c.describe() for c in run.estimate.caveats]  # no limit moves by 30 s
    roles = {"leader": "leader", "follower": "follower"}
    true = signal_errors(rec.data, rec.time, ref.columns, ref.time, roles, 0.1)
    ratios = {}
    for s in run.estimate.signals:
        limit = next(lim for lim in DEFAULT_BUDGET if lim.signal == s.signal)
        e = true[s.signal][limit.metric]
        assert s.ratio <= 1.0, f"{name}: {s.describe()} (true {e:.3g})"  # within budget, as the runs are
        if e >= NOISE * limit.value:
            ratios[s.signal] = s.value / e
    worst_true = max(true[lim.signal][lim.metric] / lim.value for lim in DEFAULT_BUDGET)
    ratios["largest"] = run.estimate.largest.ratio / worst_true
    assert ratios and all(1.0 <= r <= 10.0 for r in ratios.values()), f"{name}: estimate / true error {ratios}"
