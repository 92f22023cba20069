"""The step study's error budget and the co-simulation's errors against the monolithic reference: the
signals compared, their limits (``--budget``), and the errors of one run (used by :mod:`orchestrator.study`,
which explains the choices)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from components.errors import SimulationError
from components.problems import Problems

from .errors import ScenarioError

# (key, label, unit)
SIGNALS = (
    ("leader_position", "leader position", "m"),
    ("follower_position", "follower position", "m"),
    ("heading", "heading", "rad"),
    ("speed", "speed", "m/s"),
    ("engine_speed", "engine speed", "rpm"),
    ("drawbar", "drawbar angle", "rad"),
    ("pressure", "hose pressure", "Pa"),
)
SIGNAL_KEYS = tuple(k for k, _, _ in SIGNALS)
_COLUMNS = {  # signal -> result column suffixes of one vehicle
    "heading": "body.heading",
    "speed": "body.speed",
    "engine_speed": "engine.speed_rpm",
    "drawbar": "body.drawbar_angle",
    "pressure": "steering.pressure",
}
# Which base algorithm an option is measured against (zero-order hold at the same step).
BASELINE = {
    "jacobi-extrapolated": "jacobi",
    "jacobi-iterative": "jacobi",
    "gauss-seidel-extrapolated": "gauss-seidel",
    "gauss-seidel-iterative": "gauss-seidel",
}


@dataclass(frozen=True)
class Limit:
    signal: str
    metric: str  # "max" | "rms"
    value: float

    @property
    def label(self) -> str:
        return f"{self.signal}.{self.metric} <= {self.value:g}"


DEFAULT_BUDGET = (
    Limit("leader_position", "max", 0.1),
    Limit("follower_position", "max", 0.1),
    Limit("heading", "max", 1e-3),
    Limit("speed", "max", 0.02),
    Limit("engine_speed", "rms", 20.0),
    Limit("drawbar", "max", 5e-3),
    Limit("pressure", "rms", 5e4),
)


def parse_budget(text: str | None, base: Sequence[Limit] = DEFAULT_BUDGET) -> tuple[Limit, ...]:
    """``"follower_position=0.05,engine_speed.rms=10"``: limits over the default budget.

    A key is a signal (its default metric kept) or ``signal.max`` / ``signal.rms``; ``signal=off`` drops
    the signal from the budget.
    """
    limits = {lim.signal: lim for lim in base}
    if not text:
        return tuple(limits.values())
    problems = Problems()
    for item in (x.strip() for x in text.split(",")):
        if not item:
            continue
        key, sep, value = item.partition("=")
        signal, _, metric = key.strip().partition(".")
        if not sep:
            problems.append(f"budget item {item!r}: expected <signal>[.max|.rms]=<limit>")
            continue
        if signal not in SIGNAL_KEYS:
            from components.problems import close_match

            problems.append(
                f"budget item {item!r}: unknown signal {signal!r}; signals are {', '.join(SIGNAL_KEYS)}"
                + close_match(signal, SIGNAL_KEYS)
            )
            continue
        if value.strip() == "off":
            limits.pop(signal, None)
            continue
        if metric and metric not in ("max", "rms"):
            problems.append(f"budget item {item!r}: metric must be 'max' or 'rms', got {metric!r}")
            continue
        try:
            limit = float(value)
        except ValueError:
            problems.append(f"budget item {item!r}: limit {value!r} is not a number")
            continue
        if not limit > 0 or not math.isfinite(limit):
            problems.append(f"budget item {item!r}: the limit must be a positive number")
            continue
        default_metric = limits[signal].metric if signal in limits else "max"
        limits[signal] = Limit(signal, metric or default_metric, limit)
    if problems:
        raise ScenarioError("--budget: " + "; ".join(problems), problems=problems)
    return tuple(limits.values())


# ------------------------------------------------------------------------------------------------------
# errors against the reference


def vehicle_roles(scenario) -> dict[str, str]:
    """vehicle name -> "leader" (a leader_driver) or "follower"."""
    return {v.name: ("leader" if v.controller == "leader_driver" else "follower") for v in scenario.vehicles}


def sample_mask(time: np.ndarray, sample_time: float) -> np.ndarray:
    """True where ``time`` is not a controller sample instant k Ts (the points compared)."""
    k = np.round(time / sample_time)
    return np.abs(time - k * sample_time) > 1e-9 * max(1.0, float(np.max(np.abs(time))) if len(time) else 1.0)


def signal_errors(
    cosim: Mapping[str, np.ndarray],
    cosim_time: np.ndarray,
    reference: Mapping[str, np.ndarray],
    reference_time: np.ndarray,
    roles: Mapping[str, str],
    sample_time: float | None,
    signals: Sequence[str] = SIGNAL_KEYS,
) -> dict[str, dict[str, float]]:
    """{signal: {"max": e, "rms": e}} of the co-simulation against the reference (see the module doc), for
    ``signals`` (default: all).

    Both runs must cover the same output grid; the controller sample instants are left out (None: every
    point is compared).
    """
    n = min(len(cosim_time), len(reference_time))
    if n == 0:
        raise SimulationError("no common output points between the co-simulation and the reference")
    if np.max(np.abs(cosim_time[:n] - reference_time[:n])) > 1e-9:
        raise SimulationError(
            "the co-simulation and the reference do not share their output times "
            "(output_interval must be a multiple of the step)"
        )
    keep = sample_mask(reference_time[:n], sample_time) if sample_time else np.ones(n, dtype=bool)

    def stats(err_rows: list[np.ndarray]) -> dict[str, float]:
        if not err_rows:
            return {"max": math.nan, "rms": math.nan}
        e = np.concatenate([np.abs(r[:n][keep]) for r in err_rows])
        return {"max": float(np.max(e)), "rms": float(np.sqrt(np.mean(e * e)))}

    return {key: stats(rows) for key, rows in error_rows(cosim, reference, roles, n, signals).items()}


def error_rows(
    a: Mapping[str, np.ndarray], b: Mapping[str, np.ndarray], roles: Mapping[str, str], n: int, signals: Sequence[str]
) -> dict[str, list[np.ndarray]]:
    """signal -> a - b over the first ``n`` points, one row per vehicle the signal is about: the leaders'
    or the followers' distance for a position, every vehicle's difference otherwise."""
    out: dict[str, list[np.ndarray]] = {}
    for key in signals:
        if key.endswith("_position"):
            rows = []
            for v, r in roles.items():
                if key == f"{r}_position":
                    dx = a[f"{v}.body.x"][:n] - b[f"{v}.body.x"][:n]
                    dy = a[f"{v}.body.y"][:n] - b[f"{v}.body.y"][:n]
                    rows.append(np.hypot(dx, dy))
            out[key] = rows
        else:
            out[key] = [a[f"{v}.{_COLUMNS[key]}"][:n] - b[f"{v}.{_COLUMNS[key]}"][:n] for v in roles]
    return out


def recorded_columns(roles: Mapping[str, str]) -> list[str]:
    cols = []
    for v in roles:
        cols += [f"{v}.body.x", f"{v}.body.y"] + [f"{v}.{s}" for s in _COLUMNS.values()]
    return cols
