"""The replay of a run: one self-contained HTML page (``replay.html``) that draws the convoy moving.

:func:`load_replay` reads a results CSV (:mod:`orchestrator.replay_csv`) and its status file
(``<csv>.status.json``): each vehicle is drawn from its recorded pose (x, y, heading, drawbar and sled
angles) with the geometry its run used (``parameter_values`` of its body under ``"run"``,
:mod:`orchestrator.run_metadata`), never today's defaults. A follower's way points are rebuilt with the
follower's own Algorithm 1 (``components.follower.WaypointManager``) from the recorded poses at its update
times, and checked against the selection the follower FMU recorded. :func:`write_replay` writes the page:
the template ``replay_page.html`` (code and style) with the data inline, so it opens offline from
``file://`` and fetches nothing.

Why a hand-written canvas page and not a plotting library's standalone output: see README, "Replay".
"""

from __future__ import annotations

import base64
import colorsys
import json
import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from components.errors import TraverseError

from .plots import SIGNAL_PANELS
from .replay_csv import ResultsTable, read_columns
from .run_metadata import status_path

log = logging.getLogger("traverse.replay")

POSE = ("body.x", "body.y", "body.heading", "body.drawbar_angle", "body.sled_angle")
GEOMETRY = ("body.L_TA", "body.L_A", "body.L_SD", "body.L_TS", "body.b", "body.l", "body.track_width")
SLED_INERTIA = ("body.J_SD", "body.m_SD")
ALGORITHM_1 = ("control.D_lat", "control.D_LA", "scenario.waypoint_period")
TEMPLATE = Path(__file__).with_name("replay_page.html")
# matplotlib's default colours first (the plots' vehicles keep theirs), then hues a golden angle apart
PALETTE = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22")


class ReplayError(TraverseError, ValueError):
    """A results CSV or its status file cannot be replayed (the message names the file and what is missing)."""


@dataclass(frozen=True)
class Vehicle:
    """One tractor-drawbar-sled of a replay: its pose columns, geometry [m] and, for an Algorithm-1
    follower, the tractor it follows and its way-point lists at each update."""

    name: str
    color: str
    geometry: dict[str, float]
    leader: str | None = None
    waypoints: list[dict[str, Any]] = field(default_factory=list)


@dataclass(frozen=True)
class Replay:
    """What the page shows: the table read, the vehicles, and notes (an incomplete run first)."""

    table: ResultsTable
    vehicles: list[Vehicle]
    title: str
    incomplete: str | None
    notes: list[str]


def color(index: int) -> str:
    """The colour of the ``index``-th vehicle, for any number of vehicles."""
    if index < len(PALETTE):
        return PALETTE[index]
    hue = (index * 0.381966) % 1.0
    r, g, b = colorsys.hls_to_rgb(hue, 0.42, 0.75)
    return f"#{round(r * 255):02x}{round(g * 255):02x}{round(b * 255):02x}"


def load_replay(csv_path: str | Path) -> Replay:
    """The replay of the results CSV ``csv_path`` (ReplayError / ResultsCsvError: what is missing, where)."""
    csv_path = Path(csv_path)
    status_file = status_path(csv_path)
    table = read_columns(csv_path, lambda header: _wanted(csv_path, header))
    status = _read_status(csv_path, status_file)
    if not len(table.time):
        raise ReplayError(f"{csv_path}: no rows: the run stopped before its first communication point")
    run = status["run"]
    names = [n[: -len(".body.x")] for n in table.header if n.endswith(".body.x")]
    components = run["components"]
    connections = run.get("connections")
    leaders = _leaders(connections if isinstance(connections, list) else [])
    start = _number(run, "start", "run", status_file) if "start" in run else float(table.time[0])
    vehicles = []
    notes: list[str] = []
    for k, name in enumerate(names):
        values = _parameter_values(components, f"{name}.body", status_file)
        where = f"run.components.{name}.body.parameter_values"
        geometry = {key.removeprefix("body."): _number(values, key, where, status_file) for key in GEOMETRY}
        geometry["sled_width"] = sled_width(values, geometry)
        leader = leaders.get(name)
        waypoints: list[dict[str, Any]] = []
        if leader is not None and f"{name}.controller" in components:
            controller = _parameter_values(components, f"{name}.controller", status_file)
            if all(key in controller for key in ALGORITHM_1):  # the paper's follower (not the rigid one)
                where = f"run.components.{name}.controller.parameter_values"
                algorithm_1 = {key: _number(controller, key, where, status_file) for key in ALGORITHM_1}
                waypoints = rebuild_waypoints(table, name, leader, algorithm_1, start)
                notes += _check_selection(table, name, waypoints)
        vehicles.append(Vehicle(name, color(k), geometry, leader, waypoints))
    incomplete = None
    if not status.get("completed"):
        incomplete = table.marker or status.get("reason") or "the run did not end (still running, or killed)"
    elif table.marker:
        notes.insert(0, table.marker)
    source = Path(str(run.get("source") or csv_path)).name
    step = run.get("step")
    title = f"{source}: {run.get('algorithm', '?')}" + (f", step {step:g} s" if isinstance(step, int | float) else "")
    return Replay(table, vehicles, title, incomplete, notes)


def _wanted(csv_path: Path, header: tuple[str, ...]) -> list[str]:
    """The columns a replay reads: every vehicle's pose (required), its signals and selected way point."""
    names = [n[: -len(".body.x")] for n in header if n.endswith(".body.x")]
    if not names:
        raise ReplayError(f"{csv_path}: no '<vehicle>.body.x' column: no tractor to replay")
    optional = [sig for _, sig, _ in SIGNAL_PANELS] + ["controller.waypoint_x", "controller.waypoint_y"]
    wanted = [f"{v}.{c}" for v in names for c in POSE]
    wanted += [f"{v}.{c}" for v in names for c in optional if f"{v}.{c}" in header and f"{v}.{c}" not in wanted]
    return wanted


def _read_status(csv_path: Path, status_file: Path) -> dict[str, Any]:
    try:
        status = json.loads(status_file.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ReplayError(
            f"{csv_path}: no run metadata beside it (expected {status_file.name}, which traverse run writes): the "
            f"replay draws each vehicle with the geometry its run used; rerun the scenario with traverse run"
        ) from None
    except (OSError, ValueError) as exc:
        raise ReplayError(f"{status_file}: not a readable status file ({exc})") from None
    run = status.get("run") if isinstance(status, dict) else None
    if not isinstance(run, dict) or not isinstance(run.get("components"), dict):
        raise ReplayError(
            f"{status_file}: no component records under 'run' (a monolithic reference records none): only the "
            f"results of traverse run can be replayed"
        )
    return status


def _parameter_values(components: Mapping[str, Any], name: str, status_file: Path) -> Mapping[str, Any]:
    record = components.get(name)
    if not isinstance(record, dict):
        raise ReplayError(f"{status_file}: no record of component '{name}' under 'run.components'")
    values = record.get("parameter_values")
    if not isinstance(values, dict):
        raise ReplayError(
            f"{status_file}: run.components.{name} has no 'parameter_values' (the parameters the run used, "
            f"recorded by newer versions of traverse run): rerun the scenario to replay it"
        )
    return values


def _number(values: Mapping[str, Any], key: str, name: str, status_file: Path) -> float:
    value = values.get(key)
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ReplayError(f"{status_file}: {name} has no number '{key}' ({value!r}) where the replay needs one")
    return float(value)


def sled_width(values: Mapping[str, Any], geometry: Mapping[str, float]) -> float:
    """The sled drawn as a uniform plate L_SD long whose yaw inertia is the run's J_SD with mass m_SD
    (J = m (L^2 + w^2) / 12: 12.5 m for the paper's sled train); the tractor's outer width when that
    gives none."""
    J, m = (values.get(key) for key in SLED_INERTIA)
    if isinstance(J, int | float) and isinstance(m, int | float) and m > 0:
        w2 = 12.0 * J / m - geometry["L_SD"] ** 2
        if w2 > 0 and math.isfinite(w2):
            return math.sqrt(w2)
    return geometry["b"] + geometry["track_width"]


def _leaders(connections: list[Any]) -> dict[str, str]:
    """follower -> the vehicle whose x it reads (the connection ``<L>.body.x -> <F>.controller.leader_x``)."""
    leaders = {}
    for c in connections:
        source, _, target = str(c).partition(" -> ")
        if source.endswith(".body.x") and target.endswith(".controller.leader_x"):
            leaders[target[: -len(".controller.leader_x")]] = source[: -len(".body.x")]
    return leaders


def rebuild_waypoints(
    table: ResultsTable, name: str, leader: str, controller: Mapping[str, float], start: float
) -> list[dict[str, Any]]:
    """Follower ``name``'s way points after each pass of Algorithm 1 (every ``waypoint_period`` from the
    run's start, from the recorded poses then): ``{"t", "x": [...], "y": [...], "selected": [x, y] | None}``."""
    from components.follower import WaypointManager

    needed = [f"{leader}.body.speed"]
    if needed[0] not in table.columns:
        raise ReplayError(f"{table.path}: missing the column {needed[0]} (the way points of {name} need it)")
    manager = WaypointManager(controller["control.D_lat"], controller["control.D_LA"])
    period = controller["scenario.waypoint_period"]
    if not period > 0:
        raise ReplayError(f"{table.path}: {name}'s scenario.waypoint_period is {period!r}, expected > 0 s")
    t = table.time
    col = table.columns
    lx, ly, lh, lv = (col[f"{leader}.body.{c}"] for c in ("x", "y", "heading", "speed"))
    fx, fy, fh = (col[f"{name}.body.{c}"] for c in ("x", "y", "heading"))
    updates = []
    k = 0
    while (t_update := start + k * period) <= t[-1] + 1e-9:
        i = min(int(np.searchsorted(t, t_update - 1e-9)), len(t) - 1)
        selected = manager.update(lx[i], ly[i], lh[i], lv[i], fx[i], fy[i], fh[i])
        updates.append(
            {
                "t": t_update,
                "row_t": float(t[i]),
                "x": list(manager.xs),
                "y": list(manager.ys),
                "selected": None if selected is None else list(selected),
            }
        )
        k += 1
    return updates


def _check_selection(table: ResultsTable, name: str, updates: list[dict[str, Any]]) -> list[str]:
    """Notes where the rebuilt way points cannot be, or are not, those the follower FMU used."""
    notes = []
    off = [u["t"] for u in updates if abs(u["row_t"] - u["t"]) > 1e-9 * max(1.0, abs(u["t"]))]
    if off:
        notes.append(f"{name}: {len(off)} way-point updates rebuilt from the nearest row (none at t = {off[0]:g} s)")
    wx, wy = table.columns.get(f"{name}.controller.waypoint_x"), table.columns.get(f"{name}.controller.waypoint_y")
    if wx is None or wy is None:
        return notes
    differ = []
    for u in updates:
        after = int(np.searchsorted(table.time, u["row_t"], side="right"))  # its output is recorded from here
        if u["selected"] is not None and after < len(table.time):
            if (wx[after], wy[after]) != tuple(u["selected"]):
                differ.append(u["t"])
    if differ:
        notes.append(
            f"{name}: the rebuilt way point differs from the one the follower recorded at {len(differ)} of "
            f"{len(updates)} updates (first at t = {differ[0]:g} s): its controller is not the paper's follower?"
        )
    return notes


def _array(values: np.ndarray) -> str:
    """A column as base64 of little-endian float64: exact, and a third of its decimal text's size."""
    return base64.b64encode(np.ascontiguousarray(values, dtype="<f8").tobytes()).decode("ascii")


def _columns_of(table: ResultsTable, vehicle: str) -> list[tuple[str, np.ndarray]]:
    return [(c, a) for c, a in table.columns.items() if c.startswith(vehicle + ".")]


def page_data(replay: Replay) -> dict[str, Any]:
    """The JSON the page reads (its script documents the keys)."""
    table = replay.table
    return {
        "title": replay.title,
        "csv": table.path.name,
        "incomplete": replay.incomplete,
        "notes": replay.notes,
        "time": _array(table.time),
        "panels": [{"label": label, "column": sig, "scale": scale} for label, sig, scale in SIGNAL_PANELS],
        "vehicles": [
            {
                "name": v.name,
                "color": v.color,
                "leader": v.leader,
                "geometry": v.geometry,
                "columns": {c.removeprefix(v.name + "."): _array(a) for c, a in _columns_of(table, v.name)},
                "waypoints": [{k: u[k] for k in ("t", "x", "y", "selected")} for u in v.waypoints],
            }
            for v in replay.vehicles
        ],
    }


def write_replay(replay: Replay, out: str | Path) -> Path:
    """Write the page of ``replay`` (:func:`load_replay`) to ``out``; returns ``out``."""
    data = json.dumps(page_data(replay), separators=(",", ":"), allow_nan=False)
    # inside <script>: no "</script>" may appear, so every "<" (only ever in strings) is escaped
    html = TEMPLATE.read_text(encoding="utf-8").replace("/*REPLAY_DATA*/", data.replace("<", "\\u003c"), 1)
    out = Path(out)
    out.write_text(html, encoding="utf-8")
    log.debug("wrote %s (%d bytes)", out, len(html))
    return out
