"""The controller models: the manned leader's driver and the autonomous follower, sampled every Ts."""

from __future__ import annotations

import abc
import math
from dataclasses import replace
from typing import Any

from .controllers import Follower, LeaderDriver
from .errors import ParameterError
from .model_base import ComponentModel
from .model_variables import Var, _real_in
from .parameters import load_parameters


def parse_table(text: str, columns: int, name: str) -> list[list[float]]:
    """A compact numeric table: rows separated by ';', values by spaces or commas."""
    rows = []
    for i, row in enumerate(r for r in str(text).split(";") if r.strip()):
        values = row.replace(",", " ").split()
        if len(values) != columns:
            raise ParameterError(f"{name}: row {i + 1} {row.strip()!r} has {len(values)} values, expected {columns}")
        try:
            rows.append([float(v) for v in values])
        except ValueError:
            raise ParameterError(f"{name}: row {i + 1} {row.strip()!r} is not numeric") from None
    if not rows:
        raise ParameterError(f"{name}: empty table")
    return rows


def format_table(rows) -> str:
    return "; ".join(" ".join(f"{v:.17g}" for v in row) for row in rows)


class _SampledController(ComponentModel):
    """A discrete-time controller sampled at t_k = k Ts (integer k) with a zero-order hold.

    A sample is taken at the start of every ``do_step`` that contains a sample instant, from the inputs
    set for that instant; its commands are the outputs after that step and are held until the next
    sample (so the outputs do not depend directly on the inputs: no direct feedthrough). Several sample
    instants inside one communication step all use the inputs of the step's start. Before the first
    step the outputs are the commands the first sample would give with the current inputs (initial
    values; they do depend on the inputs).
    """

    N_STATES = 0
    ctl: Any  # the controller (LeaderDriver, Follower, ...) its subclass builds from the parameters
    Ts: float  # s, its sample period
    _OUT = (
        Var("throttle", "Real", "output", "1", "Throttle command Pi", variability="discrete"),
        Var("gear_command", "Integer", "output", None, "Gear command 1..16", variability="discrete"),
        Var(
            "steering_angle",
            "Real",
            "output",
            "deg",
            "Steering angle alpha (positive turns left)",
            variability="discrete",
        ),
        Var("clutch_command", "Real", "output", "1", "Clutch engagement command Gamma", variability="discrete"),
    )

    def _rebuild(self):
        old = getattr(self, "ctl", None) if self.initialized else None
        super()._rebuild()
        if old is not None:  # a parameter changed after initialization: keep PI memories, way points, k
            self.ctl.set_state(old.get_state())

    def _initial_state(self):
        self.ctl.reset()
        self.k_next = math.ceil(self.time / self.Ts - 1e-9)
        self.held: dict | None = None

    @abc.abstractmethod
    def _commands(self):
        """The controller's update() with the current inputs."""

    def _sample_outputs(self) -> dict:
        out = self._commands()
        return {
            "throttle": out.throttle,
            "gear_command": out.gear_command,
            "steering_angle": out.steering_angle_deg,
            "clutch_command": out.clutch_command,
        }

    def _compute_outputs(self):
        if self.held is None:
            snapshot = self.ctl.get_state()
            out = self._sample_outputs()
            self.ctl.set_state(snapshot)
            return out
        return self.held

    def _advance(self, t, h):
        # A sample instant within a thousandth of the step before its end belongs to the next step: a master's
        # accumulated float time drifts (by 1e-9 s after 60 s of 0.1 ms steps), the sample count must not.
        end = t + h - max(1e-9 * self.Ts, 1e-3 * h)
        while self.k_next * self.Ts < end:
            self.held = self._sample_outputs()
            self.k_next += 1
        if self.held is None:  # started off the sample grid: hold the initial values until the first sample
            self.held = self._compute_outputs()

    def _discrete_state(self):
        held = self.held  # the outputs dict the controller hands out: a copy, as the contract asks
        return {"ctl": self.ctl.get_state(), "k_next": self.k_next, "held": None if held is None else dict(held)}

    def _set_discrete_state(self, state):
        self.ctl.set_state(state["ctl"])
        self.k_next = int(state["k_next"])
        held = state["held"]
        self.held = None if held is None else dict(held)


def _driver_tables(params) -> tuple[str, str]:
    sc = params["scenario"]
    sched = format_table(zip(sc["schedule_t"], sc["schedule_throttle"], sc["schedule_gear"]))
    sw = sc["leader_wp_switch"]
    sw = [sw] if not isinstance(sw, list) else sw
    starts = [0.0] + list(sw) if len(sw) == len(sc["leader_wp"]) - 1 else list(sw)
    wps = format_table([t] + list(p) for t, p in zip(starts, sc["leader_wp"]))
    return sched, wps


class LeaderDriverModel(_SampledController):
    """Manned leader: open-loop throttle/gear schedule, PI heading to way points (section 4)."""

    name = "controller"
    model_name = "TraverseLeaderDriver"
    description = (
        "Manned leader driver: open-loop throttle and gear schedule, Tustin PI heading control to a way "
        "point sequence at 10 Hz (Cook et al. 2017, sections 3.2, 4)"
    )
    _POSE = ("x", "y", "heading", "speed")
    INPUTS = (
        _real_in("x", "m", "Own tractor position X"),
        _real_in("y", "m", "Own tractor position Y"),
        _real_in("heading", "rad", "Own tractor heading theta"),
        _real_in("speed", "m/s", "Own tractor speed |v_T|"),
    )
    # the inputs' values, set by name (set_input); declared here for the type checker
    x: float
    y: float
    heading: float
    speed: float
    OUTPUTS = tuple(
        replace(v, initial_depends=("x", "y", "heading") if v.name == "steering_angle" else ())
        for v in _SampledController._OUT
    )

    def __init__(self, params=None):
        params = params if params is not None else load_parameters()
        self._default_tables = sched, wps = _driver_tables(params)
        self.EXTRA_PARAMETERS = (
            Var(
                "driver.schedule",
                "String",
                "parameter",
                None,
                "Open-loop schedule 'time[s] throttle[1] gear; ...': each row holds from its time on",
                sched,
                variability="fixed",
            ),
            Var(
                "driver.waypoints",
                "String",
                "parameter",
                None,
                "Way points 'start_time[s] X[m] Y[m]; ...': each is steered to from its start time on",
                wps,
                variability="fixed",
            ),
        )
        super().__init__(params)

    def _build_physics(self, params):
        pv = getattr(self, "parameter_values", None)
        if pv is None:  # recording which parameter-file keys the driver reads (tables come separately)
            sched, wps = self._default_tables
        else:
            sched, wps = pv["driver.schedule"], pv["driver.waypoints"]
        s = parse_table(sched, 3, "driver.schedule")
        w = parse_table(wps, 3, "driver.waypoints")
        self.ctl = LeaderDriver(
            params,
            schedule_t=[r[0] for r in s],
            schedule_throttle=[r[1] for r in s],
            # a fractional gear is passed on as it is, for LeaderDriver's error naming it
            schedule_gear=[
                int(r[2]) if r[2] == int(r[2]) else r[2]  # type: ignore[misc]
                for r in s
            ],
            waypoints=[r[1:] for r in w],
            switch_times=[r[0] for r in w],
        )
        self.Ts = self.ctl.Ts

    def _commands(self):
        return self.ctl.update(self.k_next * self.Ts, self.x, self.y, self.heading, self.speed)


_FOLLOWER_INPUTS = (
    "x",
    "y",
    "heading",
    "speed",
    "leader_x",
    "leader_y",
    "leader_heading",
    "leader_speed",
    "leader_throttle",
    "leader_gear",
)
# What the first sample reads (the outputs' values before the first step): the distance to the leader along
# the own axis (x, y, heading, leader_x, leader_y), Algorithm 1's new way point (leader pose, laid only while
# leader_speed exceeds its threshold), the lateral error in the leader frame (leader_heading).
_FOLLOWER_INITIAL_DEPENDS = {
    "throttle": ("x", "y", "heading", "speed", "leader_x", "leader_y", "leader_speed", "leader_throttle"),
    "gear_command": ("leader_gear",),
    "steering_angle": ("x", "y", "heading", "leader_x", "leader_y", "leader_heading", "leader_speed"),
    "clutch_command": (),
    "longitudinal_error": ("x", "y", "heading", "leader_x", "leader_y"),
    "lateral_error": ("x", "y", "leader_x", "leader_y", "leader_heading"),
    "speed_reference": ("x", "y", "heading", "leader_x", "leader_y", "leader_speed"),
    # the first way point is the leader's offset position (eqs. 65-66), laid while the leader moves; before
    # it the output is the own position
    "waypoint_x": ("x", "leader_x", "leader_heading", "leader_speed"),
    "waypoint_y": ("y", "leader_y", "leader_heading", "leader_speed"),
}


def follower_commands(m: Any):
    """A follower controller's update() at the model's next sample, from its inputs (the follower models
    share their inputs, _FOLLOWER_INPUTS)."""
    return m.ctl.update(
        m.k_next * m.Ts,
        m.x,
        m.y,
        m.heading,
        m.speed,
        m.leader_x,
        m.leader_y,
        m.leader_heading,
        m.leader_speed,
        m.leader_throttle,
        m.leader_gear,
    )


class FollowerModel(_SampledController):
    """Autonomous follower: Algorithm 1 way points, PI heading and formation speed control (section 3)."""

    name = "controller"
    model_name = "TraverseFollower"
    description = (
        "Autonomous follower: look-ahead way point following (Algorithm 1, 1 Hz), Tustin PI heading and "
        "speed control with the leader's throttle and gear fed forward (Cook et al. 2017, section 3)"
    )
    INPUTS = (
        _real_in("x", "m", "Own tractor position X"),
        _real_in("y", "m", "Own tractor position Y"),
        _real_in("heading", "rad", "Own tractor heading theta"),
        _real_in("speed", "m/s", "Own tractor speed |v_T|"),
        _real_in("leader_x", "m", "Leader position X"),
        _real_in("leader_y", "m", "Leader position Y"),
        _real_in("leader_heading", "rad", "Leader heading"),
        _real_in("leader_speed", "m/s", "Leader speed |v_T|"),
        _real_in("leader_throttle", "1", "Leader throttle command (fed forward)"),
        Var("leader_gear", "Integer", "input", None, "Leader gear command (fed forward)", 9, min=1, max=16),
    )
    # the inputs' values, set by name (set_input); declared here for the type checker
    x: float
    y: float
    heading: float
    speed: float
    leader_x: float
    leader_y: float
    leader_heading: float
    leader_speed: float
    leader_throttle: float
    leader_gear: int
    OUTPUTS = tuple(
        replace(v, initial_depends=_FOLLOWER_INITIAL_DEPENDS[v.name]) for v in _SampledController._OUT
    ) + tuple(
        Var(
            n,
            "Real",
            "output",
            "m" if n != "speed_reference" else "m/s",
            d,
            variability="discrete",
            initial_depends=_FOLLOWER_INITIAL_DEPENDS[n],
        )
        for n, d in (
            ("longitudinal_error", "Formation error x_e = D_long - d at the last sample (positive: too close)"),
            (
                "lateral_error",
                "Lateral position in the leader frame minus D_lat at the last sample (positive: too far left)",
            ),
            ("speed_reference", "Speed reference v_ref = -k x_e + v_leader at the last sample (eq. 76)"),
            ("waypoint_x", "X of the way point steered to (Algorithm 1's selection; own X before the first)"),
            ("waypoint_y", "Y of the way point steered to (Algorithm 1's selection; own Y before the first)"),
        )
    )

    def _build_physics(self, params):
        self.ctl = Follower(params)
        self.Ts = self.ctl.Ts

    def _commands(self):
        return follower_commands(self)

    def _sample_outputs(self):
        d = super()._sample_outputs()
        c = self.ctl
        sel = c.waypoints.selected or (self.x, self.y)
        d.update(
            longitudinal_error=c.x_e,
            lateral_error=c.lateral_error,
            speed_reference=c.v_ref,
            waypoint_x=float(sel[0]),
            waypoint_y=float(sel[1]),
        )
        return d
