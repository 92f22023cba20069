"""A straight run stays straight: the model is mirror-symmetric (tests/test_tractor.py), so over the paper's
first 20 s, where both tractors drive straight ahead, the true solution has no steering pressure and no
heading at all. The co-simulation keeps that exactly, and it matters beyond neatness. The tracks'
differential mode (sprocket speeds, steering pressure) is only as accurate as the iteration's tolerance on
the sprocket torques. A change that lets the last bits of the left and right tracks differ (the driver
columns of the body's Jacobian from B's linearity did) grows that asymmetry to the tolerance's level, an
erratic +-8 kPa of steering pressure and 1e-5 rad/s of yaw rate in a straight run (README, "Measured and
not kept": the driver speed's Jacobian column).
"""

from __future__ import annotations

import csv

import numpy as np
import pytest

pytestmark = [pytest.mark.slow]

STRAIGHT = 20.0  # s: the leader's driver turns after it (scenarios/leader_follower.toml)


def test_the_papers_straight_run_has_no_steering_pressure_and_no_heading(paper_run):
    with open(paper_run / "results.csv", newline="", encoding="utf-8") as f:
        rows = [r for r in csv.reader(f) if r and not r[0].startswith("#")]
    header, values = rows[0], np.array([[float(v) for v in r] for r in rows[1:]])
    straight = values[:, 0] < STRAIGHT
    assert straight.sum() == STRAIGHT / 0.02  # the recorded points of the straight run
    for vehicle in ("leader", "follower"):
        pressure = values[straight, header.index(f"{vehicle}.steering.pressure")]
        heading = values[straight, header.index(f"{vehicle}.body.heading")]
        largest = float(np.abs(pressure).max())
        assert largest == 0.0, f"{vehicle}: steering pressure up to {largest:.3g} Pa in a straight run"
        assert float(np.abs(heading).max()) < 1e-12, f"{vehicle}: heading {np.abs(heading).max():.3g} rad"
    # and the turn that follows does steer (the test would pass on a run that never steers)
    turning = values[:, 0] > 30.0
    assert np.abs(values[turning, header.index("follower.steering.pressure")]).max() > 1e5
