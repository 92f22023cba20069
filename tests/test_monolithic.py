"""Monolithic reference (components/monolithic.py) of the paper's section-4 scenario.

The convoy is built here directly from load_parameters() and the values of scenarios/leader_follower.toml
(the paper's leader/follower run, paper-notes items 29-32): the leader starts at (120, 210) m, the follower
at (70, 209) m, both heading 0; the leader's schedule is throttle 0.9/0.9/0.9/0.98 and gear 9/10/11/12 from
0/3/8/20 s, way point (1000, 210) m and from 20 s on (1000, 20) m.

One full 60 s run (module fixture, ~15 s) checks the paper's qualitative results; short runs check the output
format and clutch events.
"""

from __future__ import annotations

import csv
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from components.monolithic import MonolithicConvoy, VehicleSpec, run_reference
from components.parameters import load_parameters
from components.tractor import SIGNALS

SCENARIO_FILE = Path(__file__).resolve().parents[1] / "scenarios" / "leader_follower.toml"
DRIVER = dict(
    schedule_t=[0.0, 3.0, 8.0, 20.0],
    schedule_throttle=[0.9, 0.9, 0.9, 0.98],
    schedule_gear=[9, 10, 11, 12],
    waypoints=[[1000.0, 210.0], [1000.0, 20.0]],
    switch_times=[20.0],
)
RATIOS = [
    8.44205,
    6.64811,
    5.25283,
    4.13660,
    3.47409,
    3.08571,
    2.73585,
    2.43000,
    2.16166,
    1.92000,
    1.70231,
    1.51200,
    1.26984,
    1.00000,
    0.79012,
    0.62222,
]
G_FD = 27.35316
RPM = 2 * math.pi / 60
CONTROLLER_COLUMNS = ("throttle", "gear_command", "steering_angle", "clutch_command")
FOLLOWER_COLUMNS = ("longitudinal_error", "lateral_error", "speed_reference")


def convoy(terrain=None, overrides=None):
    return [
        VehicleSpec(
            name="leader",
            params=load_parameters(terrain=terrain, overrides=overrides),
            controller="leader_driver",
            position=(120.0, 210.0),
            heading=0.0,
            driver=dict(DRIVER),
        ),
        VehicleSpec(
            name="follower",
            params=load_parameters(terrain=terrain, overrides=overrides),
            controller="follower",
            position=(70.0, 209.0),
            heading=0.0,
            leader="leader",
        ),
    ]


@pytest.fixture(scope="module")
def full():
    return run_reference(convoy(), 60.0, sample_time=0.1, output_interval=0.02)


@pytest.fixture(scope="module")
def short():
    return run_reference(convoy(), 1.0, sample_time=0.1, output_interval=0.02)


def window(res, t0, t1):
    return (res.time >= t0 - 1e-9) & (res.time <= t1 + 1e-9)


def test_convoy_matches_the_scenario_file():
    doc = tomllib.loads(SCENARIO_FILE.read_text())
    lead, fol = doc["vehicles"]["leader"], doc["vehicles"]["follower"]
    assert tuple(lead["position"]) == (120.0, 210.0) and tuple(fol["position"]) == (70.0, 209.0)
    d = lead["driver"]
    assert d["schedule_time"] == DRIVER["schedule_t"] and d["schedule_throttle"] == DRIVER["schedule_throttle"]
    assert d["schedule_gear"] == DRIVER["schedule_gear"] and d["waypoints"] == DRIVER["waypoints"]
    assert d["waypoint_switch_times"] == DRIVER["switch_times"]
    assert fol["controller"] == "follower" and fol["leader"] == "leader"
    assert doc["simulation"]["stop"] == 60.0 and doc["simulation"]["output_interval"] == 0.02


# ------------------------------------------------------------------------------------------------------------
# output format


@pytest.mark.slow
def test_output_grid_is_integer_multiples_of_the_interval(full, short):
    for res, stop in ((full, 60.0), (short, 1.0)):
        n = round(stop / 0.02) + 1
        assert len(res.time) == n
        assert np.allclose(res.time, 0.02 * np.arange(n), rtol=0.0, atol=1e-12)
        assert np.all(np.diff(res.time) > 0.0)
        assert res.time[0] == 0.0 and res.time[-1] == stop
        for name, col in res.columns.items():
            assert len(col) == n, name


def test_csv_has_time_and_every_signal(short, tmp_path):
    path = short.write_csv(tmp_path / "out" / "reference.csv")
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    header, data = rows[0], np.array(rows[1:], dtype=float)
    expected = []
    for v in ("leader", "follower"):
        for comp, sigs in SIGNALS.items():
            expected += [f"{v}.{comp}.{s}" for s in sigs]
        expected += [f"{v}.controller.{s}" for s in CONTROLLER_COLUMNS]
    expected += [f"follower.controller.{s}" for s in FOLLOWER_COLUMNS]
    assert header[0] == "time"
    assert len(header) == len(set(header))
    assert set(header[1:]) == set(expected)
    assert data.shape == (51, len(expected) + 1)
    # values survive the round trip exactly (written with repr)
    assert np.array_equal(data[:, 0], short.time)
    for k, name in enumerate(header[1:], start=1):
        assert np.array_equal(data[:, k], short[name]), name


@pytest.mark.slow
def test_short_run_equals_the_start_of_the_long_run(full, short):
    # Sampled data, restarted at every sample instant: a run's past does not depend on its stop time.
    n = len(short.time)
    for name, col in short.columns.items():
        assert np.allclose(col, full[name][:n], rtol=1e-12, atol=1e-12), name


def test_bad_stop_time_or_output_interval_is_rejected():
    from components.errors import ConvoyError

    with pytest.raises(ConvoyError, match="multiple of the sample time"):
        MonolithicConvoy(convoy()).run(1.05)
    with pytest.raises(ConvoyError, match="divide the sample time"):
        MonolithicConvoy(convoy()).run(1.0, output_interval=0.03)


# ------------------------------------------------------------------------------------------------------------
# the scenario: schedule, shifts, the right turn


@pytest.mark.slow
def test_gears_follow_the_schedule(full):
    t = full.time
    for v in ("leader", "follower"):  # the follower copies the leader's gear (feed-forward)
        gear = full[f"{v}.clutch_transmission.gear"]
        expected = np.where(t < 3.0 - 1e-9, 9, np.where(t < 8.0 - 1e-9, 10, np.where(t < 20.0 - 1e-9, 11, 12)))
        assert np.array_equal(gear, expected), v
        shifts = t[1:][np.diff(gear) != 0]
        assert np.allclose(shifts, [3.0, 8.0, 20.0], atol=1e-12)
    assert full.stats["shifts"] == 6
    thr = full["leader.controller.throttle"]
    assert np.all(thr[t < 20.0 - 1e-9] == 0.9) and np.all(thr[t >= 20.0 - 1e-9] == 0.98)


@pytest.mark.slow
def test_shift_deviation_decays_with_delta_t(full):
    # After the 9 -> 10 upshift at 3 s, d = tau_out - g_10 tau_in decays as d(3) exp(-(t - 3) / 0.25).
    t = full.time
    d = full["leader.clutch_transmission.output_torque"] - 1.92 * full["leader.clutch_transmission.clutch_torque"]
    m = window(full, 3.0, 4.5)
    d0 = d[m][0]
    assert d0 > 200.0  # (g_9 - g_10) tau_in = 0.24166 * 1173 N m = 283 N m
    assert np.allclose(d[m], d0 * np.exp(-(t[m] - 3.0) / 0.25), rtol=1e-4, atol=0.01)
    # and before the shift the static relation tau_out = g_9 tau_in holds (d = 0)
    pre = window(full, 1.0, 2.98)
    assert np.allclose(
        full["leader.clutch_transmission.output_torque"][pre],
        2.16166 * full["leader.clutch_transmission.clutch_torque"][pre],
        rtol=1e-12,
    )


@pytest.mark.slow
def test_leader_drives_straight_then_turns_right(full):
    t = full.time
    heading, yaw = full["leader.body.heading"], full["leader.body.yaw_rate"]
    assert np.all(np.abs(heading[t <= 20.0]) < 1e-6)  # straight towards (1000, 210)
    assert np.all(np.abs(full["leader.body.y"][t <= 20.0] - 210.0) < 1e-3)
    assert np.all(yaw[window(full, 20.2, 30.0)] < 0.0)  # right turn: negative yaw rate
    m = window(full, 20.0, 35.0)
    assert np.all(np.diff(heading[m]) <= 1e-9)  # heading decreasing
    assert heading[-1] < -0.15  # towards (1000, 20): atan2(20 - 210, 1000 - X) = -0.2 .. -0.25 rad
    assert np.all(full["leader.controller.steering_angle"][window(full, 20.0, 25.0)] < 0.0)
    # the pressure sign follows the steering angle
    late = window(full, 20.2, 25.0)
    assert np.all(full["leader.steering.pressure"][late] < 0.0)


@pytest.mark.slow
def test_speeds_and_engine_speeds_stay_in_range(full):
    t = full.time
    for v in ("leader", "follower"):
        speed = full[f"{v}.body.speed"]
        assert np.all((speed >= 0.0) & (speed <= 4.5)), v
        rpm = full[f"{v}.engine.speed_rpm"][t >= 1.0]
        assert np.all((rpm >= 1300.0) & (rpm <= 2300.0)), v
        thr = full[f"{v}.controller.throttle"]
        assert np.all((thr >= 0.0) & (thr <= 1.0)), v


@pytest.mark.slow
def test_signal_relations_hold_in_the_output(full):
    for v in ("leader", "follower"):
        c = lambda name, v=v: full[f"{v}.{name}"]  # noqa: E731
        assert np.allclose(c("engine.power"), c("engine.torque") * c("engine.speed"), rtol=1e-12)
        assert np.allclose(c("engine.speed_rpm") * RPM, c("engine.speed"), rtol=1e-12)
        # eq. 63 + 64: the sprocket torques add up to g_FD tau_out (the steer torque only redistributes)
        assert np.allclose(
            c("steering.sprocket_torque_left") + c("steering.sprocket_torque_right"),
            G_FD * c("clutch_transmission.output_torque"),
            rtol=1e-9,
            atol=1e-6,
        )
        # pump torque D_P P_h with D_P = alpha / 170 deg * 120e-6 m^3/rad (alpha within +-170 here)
        alpha = c("controller.steering_angle")
        assert np.all(np.abs(alpha) <= 170.0)
        assert np.allclose(
            c("steering.pump_torque"), alpha / 170.0 * 120e-6 * c("steering.pressure"), rtol=1e-9, atol=1e-9
        )
        # locked clutch: omega_e = omega_t,in = g 1/2 g_FD (omega_L + omega_R) (eqs. 41-44)
        locked = c("clutch_transmission.locked") == 1
        g = np.array([RATIOS[int(k) - 1] for k in c("clutch_transmission.gear")])
        w_in = g * 0.5 * G_FD * (c("body.sprocket_speed_left") + c("body.sprocket_speed_right"))
        assert np.allclose(c("clutch_transmission.input_speed"), w_in, rtol=1e-12)
        assert np.allclose(c("engine.speed")[locked], w_in[locked], rtol=1e-12)


@pytest.mark.slow
def test_clutch_stays_locked_in_the_paper_scenario(full):
    for v in ("leader", "follower"):
        assert np.all(full[f"{v}.clutch_transmission.locked"] == 1)
        # |tau_c eq. 47| stays below the static capacity tau_fs = 2200 N m, even right after the upshifts
        assert np.abs(full[f"{v}.clutch_transmission.lock_torque"]).max() < 2200.0
    assert full.stats["clutch_events"] == 0


@pytest.mark.slow
def test_formation_at_the_start(full):
    m = full.time <= 3.0
    assert np.all(np.abs(full["follower.controller.longitudinal_error"][m]) < 0.01)
    assert np.all(np.abs(full["follower.controller.lateral_error"][m]) < 0.01)
    # both start in the same trimmed state, 50 m apart along X and 1 m to the right
    assert full["leader.body.x"][0] - full["follower.body.x"][0] == 50.0
    assert full["leader.body.y"][0] - full["follower.body.y"][0] == 1.0
    assert full["leader.body.speed"][0] == full["follower.body.speed"][0]


# ------------------------------------------------------------------------------------------------------------
# section 4, qualitatively


@pytest.mark.slow
def test_section_4_drawbar_oscillation(full):
    after = full.time >= 20.0
    lead = np.degrees(np.abs(full["leader.body.drawbar_angle"][after])).max()
    follow = np.degrees(np.abs(full["follower.body.drawbar_angle"][after])).max()
    assert lead > 3.0  # the abrupt right turn swings the leader's drawbar by several degrees
    assert follow < 0.6 * lead  # the follower turns more gently along its way points


@pytest.mark.slow
def test_section_4_follower_keeps_formation(full):
    assert np.abs(full["follower.controller.longitudinal_error"]).max() < 2.0
    assert np.abs(full["follower.controller.lateral_error"]).max() < 10.0
    # and it really follows: still about 50 m behind the leader at the end
    gap = math.hypot(
        full["leader.body.x"][-1] - full["follower.body.x"][-1], full["leader.body.y"][-1] - full["follower.body.y"][-1]
    )
    assert 45.0 < gap < 55.0


@pytest.mark.slow
def test_section_4_leader_top_speed(full):
    top = full["leader.body.speed"].max()
    assert 4.0 <= top <= 4.4


# ------------------------------------------------------------------------------------------------------------
# clutch events


@pytest.mark.slow
def test_reduced_gamma_makes_the_clutch_slip_at_the_first_upshift():
    # Gamma = 0.8: static capacity 0.8 * 2200 = 1760 N m. In gear 9 the trim needs |tau_c47| = 1173 N m; the
    # 9 -> 10 upshift at 3 s pulls the engine down to 2201.7 * 1.92 / 2.16166 = 1955.6 rpm, where eq. 47 gives
    # 1803 N m > 1760 N m: the clutch breaks away (eq. 51).
    res = run_reference(convoy(overrides={"clutch.Gamma": 0.8}), 5.0)
    t = res.time
    for v in ("leader", "follower"):
        locked = res[f"{v}.clutch_transmission.locked"]
        tau47 = res[f"{v}.clutch_transmission.lock_torque"]
        assert np.all(locked[t < 3.0 - 1e-9] == 1) and np.all(locked[t >= 3.0 - 1e-9] == 0), v
        k = np.argmax(t >= 3.0 - 1e-9)
        assert tau47[k - 1] < 1760.0 < tau47[k]
        assert res[f"{v}.engine.speed_rpm"][k] == pytest.approx(2201.70 * 1.92 / 2.16166, rel=1e-4)
        # slipping: tau_t,in = Gamma tau_fd tanh(slip / lambda) = 1440 tanh(omega_e - omega_t,in)
        slip = res[f"{v}.engine.speed"] - res[f"{v}.clutch_transmission.input_speed"]
        m = locked == 0
        assert np.allclose(res[f"{v}.clutch_transmission.clutch_torque"][m], 1440.0 * np.tanh(slip[m]), rtol=1e-12)
        assert slip[m].max() > 2.0  # above arm_slip: the lock-up test is armed
    assert res.stats["clutch_events"] >= 2  # the arming of both clutches, located by root finding


@pytest.mark.slow
def test_swedish_snow_unlocks_the_clutch_at_the_last_upshift():
    # paper-notes "Terrain choice": on Snow (Sweden) the 11 -> 12 upshift pulls the engine down to 1773 rpm and
    # |tau_c47| = 2208 N m > 2200 N m, so the clutch unlocks.
    res = run_reference(convoy(terrain="snow_sweden"), 20.2)
    t = res.time
    k = np.argmax(t >= 20.0 - 1e-9)
    for v in ("leader", "follower"):
        locked = res[f"{v}.clutch_transmission.locked"]
        assert np.all(locked[:k] == 1) and np.all(locked[k:] == 0), v
        assert res[f"{v}.clutch_transmission.lock_torque"][:k].max() < 2200.0
        assert res[f"{v}.clutch_transmission.lock_torque"][k] == pytest.approx(2208.0, abs=2.0)
        assert res[f"{v}.engine.speed_rpm"][k] == pytest.approx(1773.0, abs=2.0)
        # right after the break-away the tanh law transmits less than the load: the engine speeds up
        # relative to the transmission input (slip grows from 0).
        slip = res[f"{v}.engine.speed"] - res[f"{v}.clutch_transmission.input_speed"]
        assert slip[k] == 0.0 and slip[-1] > 1.0


@pytest.mark.slow
def test_a_slipping_clutch_keeps_its_engine_speed_when_the_relock_test_arms():
    """Regression: the reference reset the engine speed to the shaft speed at every clutch event, arming
    included (slip past arm_slip, which changes no physics), so right after a break-away the slip fell
    back to zero and the clutch torque dipped by 200 N m. Unloaded by the break-away, the engine runs away
    from its shaft: omega_e' = (tau_e - tau_c) / J_e > 0 with tau_c = tau_fd tanh(slip / lambda) < tau_e, so
    the slip and the clutch torque grow monotonically until the torque saturates at the dynamic capacity."""
    from orchestrator.api import run_reference_scenario

    ref = run_reference_scenario(
        Path(__file__).resolve().parents[1] / "scenarios/regimes/firm_heavy_sled.toml", stop=20.4
    )
    broke = [s["time"] for s in ref.switches if s["variable"] == "follower.clutch_transmission.locked"]
    assert len(broke) == 1 and 20.0 < broke[0] < 20.01
    after = ref.time > broke[0]
    slip = (ref["follower.engine.speed"] - ref["follower.clutch_transmission.input_speed"])[after]
    torque = ref["follower.clutch_transmission.clutch_torque"][after]
    assert slip.max() > 2.0  # the re-lock test armed in the window
    assert np.all(np.diff(slip) > 0) and np.all(np.diff(torque) >= -1e-9)
    assert torque[-1] == pytest.approx(1800.0, rel=1e-3)
