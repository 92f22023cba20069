"""Tests of components/controllers.py against scipy, hand calculations and brute force."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy import signal

from components.controllers import (
    ControlOutput,
    Follower,
    LeaderDriver,
    TustinPI,
    WaypointManager,
    wrap_angle,
)
from components.errors import InputRangeError, ParameterError
from components.parameters import load_parameters

V0 = 2.768  # m/s, trim speed of both tractors at t = 0 (paper-notes item 32)


@pytest.fixture()
def params():
    return load_parameters()


# ----------------------------------------------------------------------------------------------
# TustinPI

GAINS = [(2.0, 0.05, 0.1), (5.0, 1.0, 0.1), (0.3, 7.0, 0.02), (1.0, 0.0, 0.5), (0.0, 2.0, 0.1)]
# Kp = 0 gives scipy a numerator with a leading zero, which it reports and then strips correctly.
pytestmark_scipy = pytest.mark.filterwarnings("ignore::scipy.signal.BadCoefficients")


@pytestmark_scipy
@pytest.mark.parametrize("Kp,Ki,Ts", GAINS)
def test_tustin_coefficients_equal_scipy_bilinear(Kp, Ki, Ts):
    num, den, dt = signal.cont2discrete(([Kp, Ki], [1.0, 0.0]), Ts, method="bilinear")
    a0, a1, b0, b1 = TustinPI(Kp, Ki, Ts).coefficients
    # scipy normalises the denominator to a0 = 1, as the controller does.
    assert (a0, a1) == pytest.approx(tuple(den), abs=1e-15)
    assert (b0, b1) == pytest.approx(tuple(np.ravel(num)), rel=1e-14, abs=1e-15)


@pytestmark_scipy
@pytest.mark.parametrize("Kp,Ki,Ts", GAINS)
def test_tustin_step_response_equals_dlti_step(Kp, Ki, Ts):
    num, den, dt = signal.cont2discrete(([Kp, Ki], [1.0, 0.0]), Ts, method="bilinear")
    _, (y_ref,) = signal.dlti(np.ravel(num), den, dt=dt).step(n=40)
    pi = TustinPI(Kp, Ki, Ts)
    y = [pi.step(1.0) for _ in range(40)]
    np.testing.assert_allclose(y, np.ravel(y_ref), rtol=1e-12, atol=1e-12)


def test_tustin_arbitrary_sequence_equals_dlsim():
    Kp, Ki, Ts = 5.0, 1.0, 0.1
    num, den, dt = signal.cont2discrete(([Kp, Ki], [1.0, 0.0]), Ts, method="bilinear")
    e = np.random.default_rng(7).normal(size=200)
    _, y_ref = signal.dlsim((np.ravel(num), den, dt), e)
    pi = TustinPI(Kp, Ki, Ts)
    y = [pi.step(v) for v in e]
    np.testing.assert_allclose(y, np.ravel(y_ref), rtol=1e-10, atol=1e-10)


def test_tustin_clamping_keeps_output_in_limits_and_stores_the_limited_value():
    Kp, Ki, Ts = 2.0, 0.05, 0.1
    b0, b1 = Kp + Ki * Ts / 2, -Kp + Ki * Ts / 2
    pi = TustinPI(Kp, Ki, Ts, u_min=-3.0, u_max=3.0)
    outs = [pi.step(10.0) for _ in range(50)]
    assert all(-3.0 <= u <= 3.0 for u in outs)
    assert outs[0] == 3.0 and outs[-1] == 3.0
    assert pi.u_prev == 3.0
    assert pi.u_unlimited == pytest.approx(3.0 + b0 * 10.0 + b1 * 10.0)
    # No wind-up: the first sample with a smaller error already leaves the limit (an unclamped
    # integrator would sit at 3 + 49 Ki Ts 10 + ... and stay saturated for many samples).
    u = pi.step(9.0)
    assert u == pytest.approx(3.0 + b0 * 9.0 + b1 * 10.0)  # 1.0475
    assert u < 3.0
    outs = [pi.step(-100.0) for _ in range(20)]
    assert min(outs) == -3.0 and all(-3.0 <= v <= 3.0 for v in outs)


def test_tustin_reset_and_state_round_trip():
    pi = TustinPI(5.0, 1.0, 0.1, u_min=-1.0, u_max=1.0)
    for e in (0.1, -0.05, 0.02):
        pi.step(e)
    saved = json.loads(json.dumps(pi.get_state()))
    a = [pi.step(e) for e in (0.3, -0.2, 0.01)]
    pi.set_state(saved)
    b = [pi.step(e) for e in (0.3, -0.2, 0.01)]
    assert a == b
    pi.reset()
    assert pi.get_state() == {"u_prev": 0.0, "e_prev": 0.0, "u_unlimited": 0.0}


def test_tustin_rejects_bad_input():
    with pytest.raises(InputRangeError, match="error"):
        TustinPI(1.0, 1.0, 0.1).step(float("nan"))
    with pytest.raises(InputRangeError, match="Ts"):
        TustinPI(1.0, 1.0, 0.0)
    with pytest.raises(InputRangeError, match="u_min"):
        TustinPI(1.0, 1.0, 0.1, u_min=1.0, u_max=-1.0)


# ----------------------------------------------------------------------------------------------
# wrap_angle


def test_wrap_angle_interval_and_values():
    assert wrap_angle(math.pi) == math.pi
    assert wrap_angle(-math.pi) == math.pi
    assert wrap_angle(3 * math.pi) == pytest.approx(math.pi)
    assert wrap_angle(0.0) == 0.0
    assert wrap_angle(-1.5 * math.pi) == pytest.approx(0.5 * math.pi)
    assert wrap_angle(2 * math.pi + 0.25) == pytest.approx(0.25)
    for a in np.random.default_rng(3).uniform(-50.0, 50.0, 500):
        w = wrap_angle(float(a))
        assert -math.pi < w <= math.pi
        assert w == pytest.approx(math.atan2(math.sin(a), math.cos(a)), abs=1e-12)
    for a in (-math.pi + 1e-16, -math.pi - 1e-16, math.pi + 1e-16, np.nextafter(-math.pi, 0.0)):
        assert -math.pi < wrap_angle(float(a)) <= math.pi
    with pytest.raises(InputRangeError, match="angle"):
        wrap_angle(float("inf"))


# ----------------------------------------------------------------------------------------------
# LeaderDriver

# Paper section 4: throttle [0.9, 0.9, 0.9, 0.98] and gear [9, 10, 11, 12] from t = [0, 3, 8, 20] s.
SCHEDULE_CASES = [
    (0.0, 0.9, 9),
    (2.9, 0.9, 9),
    (3.0, 0.9, 10),
    (7.99, 0.9, 10),
    (8.0, 0.9, 11),
    (19.9, 0.9, 11),
    (20.0, 0.98, 12),
    (59.9, 0.98, 12),
]


@pytest.mark.parametrize("t,throttle,gear", SCHEDULE_CASES)
def test_leader_schedule(params, t, throttle, gear):
    out = LeaderDriver(params).update(t, 120.0, 210.0, 0.0, V0)
    assert isinstance(out, ControlOutput)
    assert out.throttle == throttle
    assert out.gear_command == gear
    assert out.clutch_command == 1.0


def test_leader_schedule_tolerates_accumulated_time(params):
    t = 0.0
    for _ in range(200):
        t += 0.1
    assert t != 20.0  # the float sum misses 20 by a few ulp, which is the point of the test
    lead = LeaderDriver(params)
    for tt in (t, 20.000000000000004, 19.9999999999, 20.0):
        assert lead.schedule_index(tt) == 3
        assert lead.active_waypoint_index(tt) == 1
    for tt in (19.99, 19.9):
        assert lead.schedule_index(tt) == 2
        assert lead.active_waypoint_index(tt) == 0
    assert lead.active_waypoint_index(0.0) == 0
    assert lead.active_waypoint_index(60.0) == 1


def test_leader_steering_at_start_and_after_switch(params):
    Kp, Ki, Ts = 2.0, 0.05, 0.1
    b0 = Kp + Ki * Ts / 2  # 2.0025 deg/deg
    lead = LeaderDriver(params)
    assert lead.waypoints == [(1000.0, 210.0), (1000.0, 20.0)]
    assert lead.update(0.0, 120.0, 210.0, 0.0, V0).steering_angle_deg == 0.0

    err = math.degrees(math.atan2(20.0 - 210.0, 1000.0 - 180.0))  # -13.05 deg: way point to the right
    fresh = LeaderDriver(params).update(20.0, 180.0, 210.0, 0.0, 3.5)
    assert fresh.steering_angle_deg == pytest.approx(b0 * err, rel=1e-12)
    assert fresh.steering_angle_deg == pytest.approx(-26.124, abs=1e-3)
    assert fresh.steering_angle_deg < 0.0  # right turn

    # Driving straight at the first way point keeps the PI memories at zero, so the first sample
    # after the switch gives the same b0 * err.
    lead = LeaderDriver(params)
    for k in range(200):
        assert lead.update(k * 0.1, 120.0 + 0.3 * k, 210.0, 0.0, 3.0).steering_angle_deg == 0.0
    out = lead.update(20.0, 180.0, 210.0, 0.0, 3.5)
    assert out.steering_angle_deg == pytest.approx(b0 * err, rel=1e-12)
    assert lead.heading_error_deg == pytest.approx(err, rel=1e-12)
    assert lead.waypoint_index == 1


def test_leader_turns_left_towards_a_left_way_point_and_saturates(params):
    lead = LeaderDriver(params, waypoints=[[100.0, 100.0]], switch_times=[])
    out = lead.update(0.0, 0.0, 0.0, 0.0, 1.0)  # way point 45 deg to the left
    assert out.steering_angle_deg == pytest.approx((2.0 + 0.0025) * 45.0)
    # A way point behind-left needs more than the saturation.
    lead = LeaderDriver(params, waypoints=[[-100.0, 1.0]], switch_times=[])
    assert lead.update(0.0, 0.0, 0.0, 0.0, 1.0).steering_angle_deg == 170.0
    lead = LeaderDriver(params, waypoints=[[-100.0, -1.0]], switch_times=[])
    assert lead.update(0.0, 0.0, 0.0, 0.0, 1.0).steering_angle_deg == -170.0


def test_leader_overrides(params):
    lead = LeaderDriver(
        params,
        schedule_t=[0.0, 5.0],
        schedule_throttle=[0.5, 0.7],
        schedule_gear=[3, 4],
        waypoints=[[10.0, 0.0], [0.0, 10.0], [-10.0, 0.0]],
        switch_times=[0.0, 10.0, 30.0],
    )
    assert lead.update(4.9, 0.0, 0.0, 0.0, 1.0)[:2] == (0.5, 3)
    assert lead.update(5.0, 0.0, 0.0, 0.0, 1.0)[:2] == (0.7, 4)
    assert [lead.active_waypoint_index(t) for t in (0.0, 9.9, 10.0, 29.9, 30.0)] == [0, 0, 1, 1, 2]
    two = LeaderDriver(params, waypoints=[[10.0, 0.0], [0.0, 10.0], [-10.0, 0.0]], switch_times=[10.0, 30.0])
    assert [two.active_waypoint_index(t) for t in (0.0, 9.9, 10.0, 29.9, 30.0)] == [0, 0, 1, 1, 2]
    with pytest.raises(ParameterError, match="switch"):
        LeaderDriver(params, switch_times=[1.0, 2.0, 3.0])
    with pytest.raises(ParameterError, match="increasing"):
        LeaderDriver(params, schedule_t=[0.0, 0.0], schedule_throttle=[1, 1], schedule_gear=[1, 1])
    with pytest.raises(ParameterError, match="gear"):
        LeaderDriver(params, schedule_t=[0.0], schedule_throttle=[1.0], schedule_gear=[17])


@pytest.mark.parametrize("which", ["t", "leader x", "leader y", "leader heading", "leader speed"])
def test_leader_rejects_non_finite_input(params, which):
    args = {"t": 0.0, "leader x": 120.0, "leader y": 210.0, "leader heading": 0.0, "leader speed": V0}
    args[which] = float("nan")
    with pytest.raises(InputRangeError, match=which):
        LeaderDriver(params).update(*args.values())


# ----------------------------------------------------------------------------------------------
# WaypointManager


def _right_of(x, y, heading, dist):
    """Point ``dist`` to the right of a vehicle: heading vector (cos, sin) rotated by -90 deg."""
    return x + dist * math.cos(heading - math.pi / 2), y + dist * math.sin(heading - math.pi / 2)


def _assert_points(actual, expected, atol=1e-12):
    assert len(actual) == len(expected)
    np.testing.assert_allclose(np.reshape(actual, (-1, 2)), np.reshape(expected, (-1, 2)), rtol=0.0, atol=atol)


def _brute_force_select(points, x, y, D_LA):
    costs = [abs(math.hypot(px - x, py - y) - D_LA) * (math.hypot(px - x, py - y) + D_LA) for px, py in points]
    return points[int(np.argmin(costs))]


def test_waypoints_straight_line_bookkeeping():
    wm = WaypointManager(D_lat=-1.0, D_LA=40.0)
    for i in range(10):
        # 1 Hz calls: leader at 3 m/s from (120, 210), follower at 3 m/s 50 m behind, 1 m right.
        sel = wm.update(120.0 + 3 * i, 210.0, 0.0, 3.0, 70.0 + 3 * i, 209.0, 0.0)
        assert len(wm) == i + 1
        assert sel == _brute_force_select(wm.waypoints, 70.0 + 3 * i, 209.0, 40.0)
    _assert_points(wm.waypoints, [(120.0 + 3 * i, 209.0) for i in range(10)])
    # Follower at X = 97: distances 23..50 m; the closest to 40 m is the point at X = 138 (41 m).
    assert wm.selected == pytest.approx((138.0, 209.0), abs=1e-12)

    # The follower jumps ahead of the first six points (X = 120..135); they are behind and deleted.
    sel = wm.update(150.0, 210.0, 0.0, 3.0, 135.5, 209.0, 0.0)
    assert wm.xs == pytest.approx([138.0, 141.0, 144.0, 147.0, 150.0], abs=1e-12)
    assert sel == _brute_force_select(list(zip([138.0, 141.0, 144.0, 147.0, 150.0], [209.0] * 5)), 135.5, 209.0, 40.0)
    assert sel == pytest.approx((150.0, 209.0), abs=1e-12)


def test_waypoints_delete_before_select():
    wm = WaypointManager(D_lat=-1.0, D_LA=40.0)
    # A point exactly D_LA behind the follower would win the selection if it were not deleted first.
    wm.set_state({"xs": [60.0], "ys": [0.0], "selected": None})
    sel = wm.update(105.0, 1.0, 0.0, 3.0, 100.0, 0.0, 0.0)
    assert wm.waypoints == [(105.0, 0.0)]
    assert sel == (105.0, 0.0)


def test_waypoints_deletion_uses_follower_heading():
    wm = WaypointManager(D_lat=0.0, D_LA=10.0)
    wm.set_state({"xs": [10.0, 0.0, -10.0, 0.0], "ys": [0.0, 10.0, 0.0, -10.0], "selected": None})
    # Follower at the origin heading +Y: the point at -Y (bearing error pi) and nothing else is behind;
    # the points at +-X are exactly abeam (|error| = pi/2) and are kept (the test is "> pi/2").
    wm.update(0.0, 20.0, math.pi / 2, 1.0, 0.0, 0.0, math.pi / 2)
    _assert_points(wm.waypoints, [(10.0, 0.0), (0.0, 10.0), (-10.0, 0.0), (0.0, 20.0)])
    wm.update(0.0, 20.0, math.pi / 2, 1.0, 0.0, 0.5, math.pi / 2)
    _assert_points(wm.waypoints, [(0.0, 10.0), (0.0, 20.0), (0.0, 20.0)])


@pytest.mark.parametrize("heading", [0.0, math.pi / 2, -math.pi / 2, math.pi, 0.7, -2.4])
def test_waypoint_offset_lies_right_of_the_leader(heading):
    wm = WaypointManager(D_lat=-1.0, D_LA=40.0)
    xl, yl = 500.0, 300.0
    # Follower 50 m behind the leader along its heading, so that the new point is not deleted.
    xf, yf = xl - 50 * math.cos(heading), yl - 50 * math.sin(heading)
    wm.update(xl, yl, heading, 3.0, xf, yf, heading)
    ((px, py),) = wm.waypoints
    assert (px, py) == pytest.approx(_right_of(xl, yl, heading, 1.0), abs=1e-12)
    # z of heading x (point - leader) is negative for a point on the right.
    cross = math.cos(heading) * (py - yl) - math.sin(heading) * (px - xl)
    assert cross == pytest.approx(-1.0, abs=1e-12)


def test_waypoint_leader_turning_90_degrees():
    # Leader heading +Y after a left turn of 90 deg: its right is +X.
    wm = WaypointManager(D_lat=-1.0, D_LA=40.0)
    wm.update(200.0, 100.0, math.pi / 2, 3.0, 200.0, 50.0, math.pi / 2)
    _assert_points(wm.waypoints, [(201.0, 100.0)])
    # After a right turn of 90 deg (heading -Y) the right is -X.
    wm = WaypointManager(D_lat=-1.0, D_LA=40.0)
    wm.update(200.0, 100.0, -math.pi / 2, 3.0, 200.0, 150.0, -math.pi / 2)
    _assert_points(wm.waypoints, [(199.0, 100.0)])


@pytest.mark.parametrize("speed", [0.0, -0.5, 1e-3, 5e-4])
def test_waypoints_not_added_while_leader_stopped(speed):
    wm = WaypointManager(D_lat=-1.0, D_LA=40.0)
    wm.update(120.0, 210.0, 0.0, 3.0, 70.0, 209.0, 0.0)
    before = wm.get_state()
    wm.update(123.0, 210.0, 0.0, speed, 73.0, 209.0, 0.0)
    assert wm.get_state() == before
    wm.update(123.0, 210.0, 0.0, 2e-3, 73.0, 209.0, 0.0)
    assert len(wm) == 2


def test_waypoint_selection_matches_brute_force_on_a_curved_track():
    wm = WaypointManager(D_lat=-1.0, D_LA=40.0)
    rng = np.random.default_rng(11)
    xl, yl, hl = 120.0, 210.0, 0.0
    xf, yf, hf = 70.0, 209.0, 0.0
    for _ in range(60):
        hl += float(rng.normal(0.0, 0.05))
        xl += 3.0 * math.cos(hl)
        yl += 3.0 * math.sin(hl)
        # Follower heads at the selected point and advances 3 m.
        if wm.selected is not None:
            hf = math.atan2(wm.selected[1] - yf, wm.selected[0] - xf)
        xf += 3.0 * math.cos(hf)
        yf += 3.0 * math.sin(hf)
        expected_kept = [
            p
            for p in wm.waypoints + [_right_of(xl, yl, hl, 1.0)]
            if math.cos(math.atan2(p[1] - yf, p[0] - xf) - hf) >= 0.0
        ]
        sel = wm.update(xl, yl, hl, 3.0, xf, yf, hf)
        _assert_points(wm.waypoints, expected_kept, atol=1e-9)
        assert sel == _brute_force_select(expected_kept, xf, yf, 40.0)
    assert 5 < len(wm) < 30  # the list is bounded by the deletion


def test_waypoints_empty_after_deletion_keeps_previous_selection():
    wm = WaypointManager(D_lat=-1.0, D_LA=40.0)
    wm.update(120.0, 210.0, 0.0, 3.0, 70.0, 209.0, 0.0)
    assert wm.selected == pytest.approx((120.0, 209.0))
    # The follower overtakes everything, including the new point.
    wm.update(123.0, 210.0, 0.0, 3.0, 200.0, 209.0, 0.0)
    assert len(wm) == 0
    assert wm.selected == pytest.approx((120.0, 209.0))
    assert json.loads(json.dumps(wm.get_state())) == wm.get_state()


def test_waypoints_reject_non_finite():
    wm = WaypointManager(D_lat=-1.0, D_LA=40.0)
    with pytest.raises(InputRangeError, match="follower y"):
        wm.update(0.0, 0.0, 0.0, 1.0, 0.0, float("nan"), 0.0)


# ----------------------------------------------------------------------------------------------
# Follower


def _paper_start(follower_x=70.0):
    return dict(
        x=follower_x,
        y=209.0,
        heading=0.0,
        speed=V0,
        leader_x=120.0,
        leader_y=210.0,
        leader_heading=0.0,
        leader_speed=V0,
        leader_throttle=0.9,
        leader_gear=9,
    )


def test_follower_waypoint_update_every_tenth_sample(params):
    fol = Follower(params)
    assert fol.waypoint_every == 10
    updates = []
    t = 0.0
    for k in range(25):
        a = _paper_start()
        a["leader_x"] += 0.2768 * k
        a["x"] += 0.2768 * k
        fol.update(t, **a)
        updates.append(fol.waypoint_updated)
        t += 0.1
        if k == 0:
            assert len(fol.waypoints) == 1  # the first call is a way-point update
        if k == 9:
            assert len(fol.waypoints) == 1
        if k == 10:
            assert len(fol.waypoints) == 2
    assert [k for k, u in enumerate(updates) if u] == [0, 10, 20]
    assert sum(updates[:10]) == 1
    assert len(fol.waypoints) == 3
    # The schedule follows the sample counter, whatever t says.
    fol.reset()
    fol.update(123.456, **_paper_start())
    assert fol.waypoint_updated and fol.k == 1


def test_follower_at_paper_start(params):
    fol = Follower(params)
    out = fol.update(0.0, **_paper_start())
    assert fol.d == 50.0
    assert fol.x_e == 0.0
    assert fol.lateral_error == 0.0
    assert fol.v_ref == V0
    assert fol.theta_ref == 0.0
    assert out.throttle == 0.9
    assert out.steering_angle_deg == 0.0
    assert out.gear_command == 9
    assert out.clutch_command == 1.0
    assert fol.waypoints.waypoints == [(120.0, 209.0)]


def test_follower_behind_speeds_up(params):
    Kp_v, Ki_v, Ts = 5.0, 1.0, 0.1
    b0_v = Kp_v + Ki_v * Ts / 2  # 5.05
    fol = Follower(params)
    out = fol.update(0.0, **_paper_start(follower_x=65.0))  # 5 m too far behind
    assert fol.x_e == pytest.approx(-5.0)
    assert fol.v_ref == pytest.approx(V0 + 0.5)
    assert fol.speed_pi.u_unlimited == pytest.approx(b0_v * 0.5)
    assert 0.9 + b0_v * 0.5 > 1.0 and out.throttle == 1.0  # clipped

    fol = Follower(params)
    out = fol.update(0.0, **_paper_start(follower_x=69.9))  # 0.1 m behind: v_e = 0.01 m/s
    assert fol.v_ref == pytest.approx(V0 + 0.01)
    assert out.throttle == pytest.approx(0.9 + b0_v * 0.01, rel=1e-12)  # 0.9505

    fol = Follower(params)
    out = fol.update(0.0, **_paper_start(follower_x=100.0))  # 30 m too close
    assert fol.v_ref == pytest.approx(V0 - 3.0)
    assert out.throttle == 0.0


def test_follower_speed_anti_windup(params):
    b0_v, b1_v = 5.05, -4.95
    hold = Follower(params)
    free = Follower(params, anti_windup=False)
    for _ in range(30):
        a = hold.update(0.0, **_paper_start(follower_x=65.0))
        b = free.update(0.0, **_paper_start(follower_x=65.0))
        assert a.throttle == b.throttle == 1.0
    assert hold.speed_pi.u_prev == pytest.approx(0.1)  # the correction actually applied
    assert free.speed_pi.u_prev > 3.0  # eq. 79 as printed winds up
    # Closer (4 m behind, v_e = 0.4 m/s): the clamped PI leaves saturation at once, the literal one does not.
    a = hold.update(0.0, **_paper_start(follower_x=66.0))
    b = free.update(0.0, **_paper_start(follower_x=66.0))
    assert a.throttle == pytest.approx(0.9 + 0.1 + b0_v * 0.4 + b1_v * 0.5)  # 0.545
    assert b.throttle == 1.0


@pytest.mark.parametrize("gear", [9, 10, 11, 12, 12.0])
def test_follower_gear_is_leader_gear(params, gear):
    a = _paper_start()
    a["leader_gear"] = gear
    out = Follower(params).update(0.0, **a)
    assert out.gear_command == int(gear) and isinstance(out.gear_command, int)


def test_follower_rejects_bad_gear_and_non_finite(params):
    a = _paper_start()
    a["leader_gear"] = 9.5
    with pytest.raises(InputRangeError, match="leader gear"):
        Follower(params).update(0.0, **a)
    for key, name in [
        ("x", "follower x"),
        ("leader_y", "leader y"),
        ("heading", "follower heading"),
        ("leader_throttle", "leader throttle"),
        ("speed", "follower speed"),
    ]:
        a = _paper_start()
        a[key] = float("inf")
        with pytest.raises(InputRangeError, match=name):
            Follower(params).update(0.0, **a)


def test_follower_heading_reference_rate(params):
    def run(rate):
        p = load_parameters(overrides={"control.theta_ref_rate": rate})
        fol = Follower(p)
        refs = []
        for k in range(10):
            a = _paper_start()
            a["y"] = 209.0 - 0.1 * k  # drifting right: the bearing to the way point grows
            fol.update(0.1 * k, **a)
            refs.append(fol.theta_ref)
        return refs

    held = run("1Hz")
    assert held == [0.0] * 10
    fresh = run("10Hz")
    expected = [math.atan2(209.0 - (209.0 - 0.1 * k), 50.0) for k in range(10)]
    assert fresh == pytest.approx(expected, rel=1e-12)
    with pytest.raises(ParameterError, match="theta_ref_rate"):
        Follower(load_parameters(overrides={"control.theta_ref_rate": "5Hz"}))
    with pytest.raises(ParameterError, match="waypoint_period"):
        Follower(load_parameters(overrides={"scenario.waypoint_period": 0.25}))


def test_follower_heading_pi_steers_towards_the_selected_point(params):
    Kp, Ki, Ts = 2.0, 0.05, 0.1
    b0 = Kp + Ki * Ts / 2
    fol = Follower(params)
    a = _paper_start()
    a["y"] = 199.0  # 10 m right of the desired line: the way point at (120, 209) lies to the left
    out = fol.update(0.0, **a)
    err = math.degrees(math.atan2(10.0, 50.0))
    assert fol.heading_error_deg == pytest.approx(err)
    assert out.steering_angle_deg == pytest.approx(b0 * err)
    assert fol.lateral_error == pytest.approx(-10.0)


def test_follower_lateral_error_in_leader_frame(params):
    fol = Follower(params)
    # Leader heading +Y at the origin; the follower 50 m behind and 3 m to its right (+X).
    fol.update(0.0, 3.0, -50.0, math.pi / 2, 1.0, 0.0, 0.0, math.pi / 2, 1.0, 0.9, 9)
    assert fol.lateral_error == pytest.approx(-2.0)  # desired 1 m right, actual 3 m right
    assert fol.d == pytest.approx(50.0)


# ----------------------------------------------------------------------------------------------
# state round trip in closed loop with a kinematic stand-in for the plant


def _plant_step(s, out, Ts=0.1):
    x, y, th, v = s
    return (
        x + v * math.cos(th) * Ts,
        y + v * math.sin(th) * Ts,
        th + 0.002 * out.steering_angle_deg * Ts,
        v + 2.0 * (out.throttle - 0.9) * Ts,
    )


def _closed_loop(leader, follower, lead_s, fol_s, k0, n):
    outs = []
    for k in range(k0, k0 + n):
        t = 0.1 * k
        lo = leader.update(t, *lead_s)
        fo = follower.update(t, *fol_s, *lead_s, lo.throttle, lo.gear_command)
        outs.append((tuple(lo), tuple(fo), follower.x_e, follower.lateral_error, follower.waypoints.get_state()))
        lead_s = _plant_step(lead_s, lo)
        fol_s = _plant_step(fol_s, fo)
    return outs, lead_s, fol_s


@pytest.mark.parametrize("rate", ["1Hz", "10Hz"])
def test_state_round_trip_is_bit_exact(rate):
    # A short formation (8 m behind, look-ahead 4 m), a follower heading off by 0.1 rad and an early
    # leader turn, so that within 57 samples the follower steers and way points are deleted.
    p = load_parameters(overrides={"control.theta_ref_rate": rate, "control.D_long": 8.0, "control.D_LA": 4.0})
    lead = LeaderDriver(p, switch_times=[2.0])
    fol = Follower(p)
    lead_s, fol_s = (120.0, 210.0, 0.0, V0), (112.0, 209.0, 0.1, V0)
    _, lead_s, fol_s = _closed_loop(lead, fol, lead_s, fol_s, 0, 37)

    saved = json.loads(json.dumps({"leader": lead.get_state(), "follower": fol.get_state()}))
    first, *_ = _closed_loop(lead, fol, lead_s, fol_s, 37, 20)

    lead.set_state(saved["leader"])
    fol.set_state(saved["follower"])
    again, *_ = _closed_loop(lead, fol, lead_s, fol_s, 37, 20)
    assert again == first

    # Fresh objects restored from the JSON behave identically too.
    lead2, fol2 = LeaderDriver(p, switch_times=[2.0]), Follower(p)
    lead2.set_state(saved["leader"])
    fol2.set_state(saved["follower"])
    third, *_ = _closed_loop(lead2, fol2, lead_s, fol_s, 37, 20)
    assert third == first

    # The run is not trivial: both steered, and fewer way points remain than the 6 laid by k = 56.
    assert any(abs(o[0][2]) > 1.0 for o in first) and any(abs(o[1][2]) > 1.0 for o in first)
    assert saved["follower"]["k"] == 37
    assert 0 < len(first[-1][4]["xs"]) < 6


def test_set_state_rejects_incomplete_state(params):
    fol = Follower(params)
    state = fol.get_state()
    del state["speed_pi"]
    with pytest.raises(InputRangeError, match="speed_pi"):
        fol.set_state(state)
