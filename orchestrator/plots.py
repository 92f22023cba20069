"""Plots of a results CSV (columns ``time`` and ``<vehicle>.<component>.<variable>``): the paper's Figs. 14-15.

Works on any results file with that naming (monolithic reference or co-simulation). Way points of the
followers are read from ``waypoints.json`` next to the CSV when present.
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path

import numpy as np

from components.errors import TraverseError
from components.problems import Problems, read_text

# Fig. 15's quantities: (axis label, column of a vehicle "<vehicle>.<this>", factor from the SI value)
SIGNAL_PANELS = (
    ("speed [m/s]", "body.speed", 1.0),
    ("yaw rate [deg/s]", "body.yaw_rate", 180 / math.pi),
    ("slip left [%]", "body.slip_left", 100.0),
    ("slip right [%]", "body.slip_right", 100.0),
    ("engine speed [rpm]", "engine.speed_rpm", 1.0),
    ("drawbar angle [deg]", "body.drawbar_angle", 180 / math.pi),
)


def read_results(path: str | Path) -> dict[str, np.ndarray]:
    """Read a results CSV into ``{column: array}``; rows after a failure marker (``#``) are ignored."""
    path = Path(path)
    text = read_text(path, TraverseError, "results file")
    try:
        rows = [(i, r) for i, r in enumerate(csv.reader(io.StringIO(text, newline="")), 1) if r and r[0][:1] != "#"]
    except csv.Error as exc:
        raise TraverseError(f"{path}: not a CSV file ({exc})") from None
    if not rows or rows[0][1][0] != "time":
        raise TraverseError(f"{path}: not a results file (the first column must be 'time')")
    names = rows[0][1]
    problems = Problems()
    values = []
    for line, r in rows[1:]:
        if len(r) != len(names):
            problems.add(f"line {line}: {len(r)} values, the header names {len(names)} columns")
            continue
        try:
            values.append([float(v) for v in r])
        except ValueError:
            problems.add(f"line {line}: {next(v for v in r if not _is_number(v))!r} is not a number")
        if len(problems) >= 10:
            problems.add("(and maybe more: stopped reading)")
            break
    problems.raise_if_any(TraverseError, path)
    data = np.array(values, dtype=float).reshape(-1, len(names))
    return {n: data[:, i] for i, n in enumerate(names)}


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def vehicles_of(columns) -> list[str]:
    """Vehicle names that have a body position, in column order."""
    return [n[: -len(".body.x")] for n in columns if n.endswith(".body.x")]


def plot_results(csv_path: str | Path, out_dir: str | Path, *, waypoints: dict | None = None) -> list[Path]:
    """Write ``paths.png`` (Fig. 14) and ``signals.png`` (Fig. 15) into ``out_dir``; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    col = read_results(csv_path)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if waypoints is None:
        wp_file = Path(csv_path).with_name("waypoints.json")
        waypoints = json.loads(wp_file.read_text()) if wp_file.exists() else {}
    names = vehicles_of(col)
    if not names:
        raise TraverseError(f"{csv_path}: no '<vehicle>.body.x' column to plot")
    missing = [f"{v}.body.{c}" for v in names for c in ("y", "heading") if f"{v}.body.{c}" not in col]
    if missing:
        raise TraverseError(f"{csv_path}: a vehicle's path needs x, y and heading; missing {', '.join(missing)}")
    if len(col["time"]) == 0:
        raise TraverseError(f"{csv_path}: no rows to plot")
    t = col["time"]
    styles = ["-", ":", "--", "-."]
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]

    fig, ax = plt.subplots(figsize=(9, 6))
    for k, v in enumerate(names):
        x, y, th = col[f"{v}.body.x"], col[f"{v}.body.y"], col[f"{v}.body.heading"]
        c = colors[k % len(colors)]
        ax.plot(x, y, styles[k % len(styles)], color=c, label=v)
        for i in (0, len(t) - 1):  # snapshots of the tractor at the start and the end, as in Fig. 14
            ax.plot(x[i], y[i], marker=(3, 0, math.degrees(th[i]) - 90), markersize=12, color=c)
        wps = waypoints.get(v)
        if not wps and f"{v}.controller.waypoint_x" in col:
            # the way points the follower steered to, in the order it selected them (co-simulation results)
            pts = np.column_stack([col[f"{v}.controller.waypoint_x"], col[f"{v}.controller.waypoint_y"]])
            keep = np.r_[True, np.any(np.diff(pts, axis=0) != 0, axis=1)]
            wps = pts[keep][1:].tolist()  # the first entry is the own start position
        if wps:
            w = np.asarray(wps)
            ax.plot(w[:, 0], w[:, 1], "o", mfc="none", color=c, markersize=5, label=f"{v} way points")
            ax.plot(w[-1, 0], w[-1, 1], "x", color=c, markersize=9)
    ax.set_xlabel("X [m]")
    ax.set_ylabel("Y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend()
    ax.set_title("Paths (paper Fig. 14)")
    paths_png = out_dir / "paths.png"
    fig.tight_layout()
    fig.savefig(paths_png, dpi=120)
    plt.close(fig)

    fig, axes = plt.subplots(3, 2, figsize=(11, 9), sharex=True)
    for ax, (label, sig, scale) in zip(axes.flat, SIGNAL_PANELS):
        for k, v in enumerate(names):
            name = f"{v}.{sig}"
            if name in col:
                ax.plot(t, col[name] * scale, styles[k % len(styles)], color=colors[k % len(colors)], label=v)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    axes[0, 0].legend()
    fig.suptitle("Leader and follower signals (paper Fig. 15)")
    fig.tight_layout()
    signals_png = out_dir / "signals.png"
    fig.savefig(signals_png, dpi=120)
    plt.close(fig)
    return [paths_png, signals_png]
