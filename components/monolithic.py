"""Monolithic reference solve of a whole convoy: the yardstick of every co-simulation accuracy claim.

The same component classes as the FMUs, composed into one ODE per sample period and solved with scipy's
Radau (implicit, order 5: the driver/slip pole near -100 1/s and the ~100 Hz hose-driver ringing make the
plant stiff) at tight tolerances, with a block-diagonal Jacobian sparsity (tractors do not interact within
a sample period: they are coupled only through their controllers).

Sampling, defined exactly (the co-simulation converges to this as its step shrinks):

* the controllers run at the sample instants t_k = k Ts (integer k, never accumulated float time). At t_k
  each controller reads its own tractor's outputs at t_k and, for a follower, its leader's outputs and the
  leader's commands of the same instant (leaders are evaluated before their followers); its commands are
  then held over [t_k, t_k+1) (zero-order hold);
* a gear command that differs from the engaged gear shifts at t_k (deviation shift model);
* the clutch's stick/slip transitions are events located by root finding inside each sample period and
  also checked explicitly at every sample instant; the plant is restarted at each of them.

Outputs are recorded at a fixed output interval (an integer divisor of Ts), with columns ``time`` and
``<vehicle>.<component>.<variable>``; the controller's commands are those held from that instant on.
"""

from __future__ import annotations

import csv
import logging
import math
import time as _time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp
from scipy.sparse import block_diag

from .controllers import ControlOutput, Follower, LeaderDriver
from .convoy import VehicleSpec, _controller_order, initial_trims
from .errors import ConvoyError, SimulationError
from .tractor import I_OMEGA_E, N_STATES, SIGNALS, Tractor

__all__ = ["MonolithicConvoy", "ReferenceResult", "VehicleSpec", "initial_trims", "run_reference"]

log = logging.getLogger(__name__)

CONTROLLER_SIGNALS = ("throttle", "gear_command", "steering_angle", "clutch_command")
FOLLOWER_SIGNALS = ("longitudinal_error", "lateral_error", "speed_reference")

# Absolute tolerances per state of one tractor: positions to a micrometre, angles to 1e-8 rad, and the
# pressure (of order 1e6-1e7 Pa) to 1 Pa, so no state dominates the error norm by its unit alone.
_ATOL = (1e-6, 1e-6, 1e-8, 1e-8, 1e-8, 1e-7, 1e-7, 1e-8, 1e-8, 1e-8, 1e-7, 1e-7, 1e-6, 1.0, 1e-3)


@dataclass
class ReferenceResult:
    """Time series of a monolithic run; ``columns`` maps ``<vehicle>.<component>.<variable>`` to values."""

    time: np.ndarray
    columns: dict[str, np.ndarray]
    waypoints: dict[str, list[tuple[float, float]]]
    wall_time: float
    stats: dict[str, int]
    # every change of a discrete output: {"time", "variable" (<vehicle>.clutch_transmission.locked, a bool | .gear),
    # "from", "to"}; clutch transitions at the time root finding located them
    switches: list[dict] = field(default_factory=list)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    def write_csv(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        names = list(self.columns)
        data = np.column_stack([self.time] + [self.columns[n] for n in names])
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["time"] + names)
            for row in data:
                w.writerow([repr(float(v)) for v in row])
        return path


class _ClutchEvent:
    """solve_ivp's terminal event of one tractor's clutch switch (stick <-> slip): the guard of its current
    state, crossed in the direction that state allows."""

    terminal = True

    def __init__(self, tractor, vehicle: int):
        self.tractor, self.vehicle, self.offset = tractor, vehicle, vehicle * N_STATES
        self.direction = tractor.ct.event_guard(0.0, 0.0, tractor.gamma)[1]

    def __call__(self, t, y) -> float:
        tr = self.tractor
        slip, tau47, _ = tr.clutch_quantities(y.tolist(), self.offset)
        return tr.ct.event_guard(slip, tau47, tr.gamma)[0]


class MonolithicConvoy:
    """N tractors with their controllers as one sampled-data system; ``run()`` produces the reference."""

    def __init__(self, vehicles: Sequence[VehicleSpec], *, sample_time: float = 0.1, rtol: float = 1e-7):
        if not vehicles:
            raise ConvoyError("a convoy needs at least one vehicle")
        self.vehicles = list(vehicles)
        self.order = _controller_order(self.vehicles)
        self.index = {v.name: i for i, v in enumerate(self.vehicles)}
        self.Ts = float(sample_time)
        self.rtol = rtol
        self.controllers = []
        for v in self.vehicles:
            p = v.params
            if abs(float(p["scenario"]["Ts"]) - self.Ts) > 1e-12:
                raise ConvoyError(
                    f"vehicle {v.name!r}: scenario.Ts = {p['scenario']['Ts']} differs from the sample time {self.Ts}"
                )
            self.controllers.append(LeaderDriver(p, **v.driver) if v.controller == "leader_driver" else Follower(p))
        self.tractors = []
        x0 = []
        for v, (gear, state) in zip(self.vehicles, initial_trims(self.vehicles)):
            x0.append(state)
            self.tractors.append(Tractor(v.params, gear=gear, locked=True))
        self.x0 = np.concatenate(x0)
        self.n = N_STATES * len(self.vehicles)
        self.atol = np.tile(_ATOL, len(self.vehicles))
        self.jac_sparsity = block_diag([np.ones((N_STATES, N_STATES))] * len(self.vehicles)).tocsc()
        self.commands: list[ControlOutput | None] = [None] * len(self.vehicles)
        self.stats = {"rhs_calls": 0, "clutch_events": 0, "shifts": 0, "segments": 0}
        self.switches: list[dict] = []
        self._dx = [0.0] * self.n

    # --- ODE right-hand side ------------------------------------------------------------------------
    def rhs(self, t: float, y: np.ndarray) -> np.ndarray:
        self.stats["rhs_calls"] += 1
        x = y.tolist()  # Python floats: the component code is scalar math, ~3x faster than on numpy scalars
        dx = self._dx
        for i, tr in enumerate(self.tractors):
            tr.rhs(x, i * N_STATES, dx)
        return np.array(dx)

    def _events(self) -> list[_ClutchEvent]:
        return [_ClutchEvent(tr, i) for i, tr in enumerate(self.tractors) if tr.ct.model == "stick_slip"]

    # --- sampled-data loop --------------------------------------------------------------------------
    def _sample(self, k: int, x: list[float]) -> None:
        """Controller update at t_k: read outputs, compute commands in leader-first order, apply them."""
        t = self._t(k * self._m)
        for i in self.order:
            tr, ctl, v = self.tractors[i], self.controllers[i], self.vehicles[i]
            o = i * N_STATES
            self._clutch_check(t, i, x, o)  # explicit check at the sample instant (events may sit on a boundary)
            X, Y, th, vx, vy = x[o], x[o + 1], x[o + 2], x[o + 5], x[o + 6]
            speed = math.hypot(vx, vy)
            if isinstance(ctl, LeaderDriver):
                out = ctl.update(t, X, Y, th, speed)
            else:
                j = self.index[str(v.leader)]
                q = j * N_STATES
                lead = self.commands[j]
                assert lead is not None  # leaders sample first (self.order)
                out = ctl.update(
                    t,
                    X,
                    Y,
                    th,
                    speed,
                    x[q],
                    x[q + 1],
                    x[q + 2],
                    math.hypot(x[q + 5], x[q + 6]),
                    lead.throttle,
                    lead.gear_command,
                )
            self.commands[i] = out
            tr.set_commands(out.throttle, out.steering_angle_deg, out.clutch_command)
            gear = tr.ct.gear
            if tr.apply_gear(x, o, out.gear_command):
                self.stats["shifts"] += 1
                self._switched(t, i, "gear", gear, tr.ct.gear)
            # Check again after the new commands and the shift: a shift (or a new Gamma) can put the state past
            # a guard at t_k, where no root can be found inside the period that starts there.
            self._clutch_check(t, i, x, o)

    def _switched(self, t: float, i: int, variable: str, before, after) -> None:
        name = f"{self.vehicles[i].name}.clutch_transmission.{variable}"
        self.switches.append({"time": t, "variable": name, "from": before, "to": after})

    def _clutch_check(self, t: float, i: int, x: list[float], o: int) -> None:
        tr = self.tractors[i]
        locked = tr.ct.locked
        tr.update_clutch(x, o)
        if tr.ct.locked != locked:
            self._switched(t, i, "locked", locked, tr.ct.locked)

    def _record(self, x: list[float], sink: dict[str, list]) -> None:
        for i, (tr, v) in enumerate(zip(self.tractors, self.vehicles)):
            sig = tr.signals(x, i * N_STATES)
            for comp, values in sig.items():
                for name, val in values.items():
                    sink[f"{v.name}.{comp}.{name}"].append(val)
            cmd = self.commands[i]
            assert cmd is not None  # every controller sampled at t = 0, before the first record
            pre = f"{v.name}.controller."
            sink[pre + "throttle"].append(cmd.throttle)
            sink[pre + "gear_command"].append(cmd.gear_command)
            sink[pre + "steering_angle"].append(cmd.steering_angle_deg)
            sink[pre + "clutch_command"].append(cmd.clutch_command)
            ctl = self.controllers[i]
            if isinstance(ctl, Follower):
                sink[pre + "longitudinal_error"].append(ctl.x_e)
                sink[pre + "lateral_error"].append(ctl.lateral_error)
                sink[pre + "speed_reference"].append(ctl.v_ref)

    def column_names(self) -> list[str]:
        names = []
        for v in self.vehicles:
            for comp, sigs in SIGNALS.items():
                names += [f"{v.name}.{comp}.{s}" for s in sigs]
            names += [f"{v.name}.controller.{s}" for s in CONTROLLER_SIGNALS]
            if v.controller == "follower":
                names += [f"{v.name}.controller.{s}" for s in FOLLOWER_SIGNALS]
        return names

    def run(
        self, stop_time: float, *, output_interval: float = 0.02, progress: Callable[[float, float], None] | None = None
    ) -> ReferenceResult:
        """Simulate from 0 to ``stop_time`` and return every signal at ``output_interval``."""
        n_samples = round(stop_time / self.Ts)
        if n_samples < 1 or abs(n_samples * self.Ts - stop_time) > 1e-9 * max(1.0, stop_time):
            raise ConvoyError(f"stop time {stop_time} s must be a positive multiple of the sample time {self.Ts} s")
        m = round(self.Ts / output_interval)
        if m < 1 or abs(m * output_interval - self.Ts) > 1e-12:
            raise ConvoyError(f"output interval {output_interval} s must divide the sample time {self.Ts} s")
        self._m = m
        self._out_ns = round(self.Ts / m * 1e9)
        wall0 = _time.perf_counter()
        names = self.column_names()
        sink: dict[str, list] = {n: [] for n in names}
        times: list[float] = []
        x = self.x0.tolist()
        for k in range(n_samples + 1):
            self._sample(k, x)
            times.append(self._t(k * m))
            self._record(x, sink)
            if k == n_samples:
                break
            x = self._integrate_period(k, m, x, times, sink)
            if progress is not None:
                progress((k + 1) * self.Ts, stop_time)
        return ReferenceResult(
            time=np.array(times),
            columns={n: np.asarray(sink[n], dtype=float) for n in names},
            waypoints={
                v.name: list(c.waypoints.waypoints)
                for v, c in zip(self.vehicles, self.controllers)
                if isinstance(c, Follower)
            },
            wall_time=_time.perf_counter() - wall0,
            stats=dict(self.stats),
            switches=list(self.switches),
        )

    def _t(self, i: int) -> float:
        """Time of output instant i: i whole output intervals of integer nanoseconds (as the orchestrator)."""
        return i * self._out_ns / 1e9

    def _integrate_period(
        self, k: int, m: int, x: list[float], times: list[float], sink: dict[str, list]
    ) -> list[float]:
        """Integrate [t_k, t_k+1], restarting at every clutch event; records the inner output points."""
        t_start = self._t(k * m)
        t_end = self._t((k + 1) * m)
        # Output instants inside the period, by integer index k m + j, j = 1..m-1.
        pending = [self._t(k * m + j) for j in range(1, m)]
        t0 = t_start
        y = np.array(x)
        while True:
            self.stats["segments"] += 1
            t_eval = [t for t in pending if t > t0] + [t_end]
            events = self._events()
            sol = solve_ivp(
                self.rhs,
                (t0, t_end),
                y,
                method="Radau",
                t_eval=t_eval,
                rtol=self.rtol,
                atol=self.atol,
                jac_sparsity=self.jac_sparsity,
                events=events,
            )
            if sol.status < 0:
                raise SimulationError(f"monolithic reference: integration failed at t = {t0:.6f} s: {sol.message}")
            for t, col in zip(sol.t, np.asarray(sol.y).T):  # y is an empty list if an event precedes t_eval
                if t < t_end and pending and abs(t - pending[0]) < 1e-12:
                    pending.pop(0)
                    times.append(t)
                    self._record(col.tolist(), sink)
            if sol.status == 1:
                # A terminal event: restart there with that tractor's clutch in its new state.
                ev, te, ye = next((e, te, ye) for e, te, ye in zip(events, sol.t_events, sol.y_events) if len(te))
                t0 = float(te[0])
                y = ye[0].copy()
                i = ev.vehicle
                tr, o = self.tractors[i], ev.vehicle * N_STATES
                locked = tr.ct.locked
                tr.ct.force_transition()
                if tr.ct.locked != locked:
                    self._switched(t0, i, "locked", locked, tr.ct.locked)
                    # The engine continues from the shaft speed (as in Tractor.update_clutch): a locked engine
                    # was slaved to it, a locking one is pulled onto it. Arming (slip past arm_slip) changes
                    # no physics: the engine's speed is a state of the slipping clutch and stays.
                    y[o + I_OMEGA_E] = tr.ct.input_speed(y[o + 10], y[o + 11])
                self.stats["clutch_events"] += 1
                log.debug(
                    "t=%.6f s: %s clutch %s",
                    t0,
                    self.vehicles[i].name,
                    "locked" if tr.ct.locked else ("armed" if tr.ct.armed else "slipping"),
                )
                continue
            return sol.y[:, -1].tolist()


def run_reference(
    vehicles: Sequence[VehicleSpec],
    stop_time: float,
    *,
    sample_time: float = 0.1,
    output_interval: float = 0.02,
    rtol: float = 1e-7,
    progress: Callable[[float, float], None] | None = None,
) -> ReferenceResult:
    """Build the monolithic convoy and run it (the function behind ``traverse reference``)."""
    return MonolithicConvoy(vehicles, sample_time=sample_time, rtol=rtol).run(
        stop_time, output_interval=output_interval, progress=progress
    )
