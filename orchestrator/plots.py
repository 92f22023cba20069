"""Plots of a results CSV (columns ``time`` and ``<vehicle>.<component>.<variable>``): the paper's Figs. 14-15.

Works on any results file with that naming (monolithic reference or co-simulation). Way points of the
followers are read from ``waypoints.json`` next to the CSV when present.
"""

from __future__ import annotations

import csv
import math
from array import array
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from components.errors import TraverseError
from components.problems import Problems, opened, read_json_object, repeated

# Fig. 15's quantities: (axis label, column of a vehicle "<vehicle>.<this>", factor from the SI value)
SIGNAL_PANELS = (
    ("speed [m/s]", "body.speed", 1.0),
    ("yaw rate [deg/s]", "body.yaw_rate", 180 / math.pi),
    ("slip left [%]", "body.slip_left", 100.0),
    ("slip right [%]", "body.slip_right", 100.0),
    ("engine speed [rpm]", "engine.speed_rpm", 1.0),
    ("drawbar angle [deg]", "body.drawbar_angle", 180 / math.pi),
)


def read_results(path: str | Path, choose: Callable[[list[str]], Iterable[str]] | None = None) -> dict[str, np.ndarray]:
    """Read a results CSV into ``{column: array}``; rows after a failure marker (``#``) are ignored.

    ``choose(header)`` names the columns to keep (``time`` always): the rows are read one at a time and only
    those columns converted, so a long run's plots need memory for the columns they draw, not for the file.
    """
    path = Path(path)
    with opened(path, TraverseError, "results file", newline="") as f:
        return _read_rows(path, csv.reader(f), choose, Problems())


def skipped(row: list[str]) -> bool:
    """An empty row, or a comment (``#``: the failure marker a stopped run writes): no values."""
    return not row or row[0][:1] == "#"


class ResultColumns:
    """The kept columns of a results file (``time`` and those ``choose(header)`` names), filled row by row:
    the one set of rules for a results file's rows, here and in :mod:`orchestrator.results_tail`."""

    def __init__(self, header: list[str], choose: Callable[[list[str]], Iterable[str]] | None):
        self.width = len(header)
        self.keep = ["time", *(n for n in (choose(header) if choose else header[1:]) if n != "time")]
        self._index = [header.index(n) for n in self.keep]
        self._values: list[array] = [array("d") for _ in self.keep]

    def add(self, row: list[str]) -> str | None:
        """Add a row's kept values; else (nothing added) what is wrong with it."""
        if len(row) != self.width:
            return f"{len(row)} values, the header names {self.width} columns"
        try:
            values = [float(row[i]) for i in self._index]
        except ValueError:
            bad = next(row[i] for i in self._index if not _is_number(row[i]))
            return f"{bad!r} is not a number"
        for column, v in zip(self._values, values, strict=True):
            column.append(v)
        return None

    def arrays(self) -> dict[str, np.ndarray]:
        return {n: np.frombuffer(v, dtype=float).copy() for n, v in zip(self.keep, self._values, strict=True)}


def _read_rows(path: Path, reader, choose, problems: Problems) -> dict[str, np.ndarray]:
    try:
        header: list[str] = next((r for r in reader if not skipped(r)), [])
        if not header or header[0] != "time":
            raise TraverseError(f"{path}: not a results file (the first column must be 'time')")
        if twice := repeated(header):
            raise TraverseError(f"{path}: the column(s) {', '.join(twice)} named more than once: which is meant?")
        columns = ResultColumns(header, choose)
        for r in reader:
            if skipped(r):
                continue
            problem = columns.add(r)
            if problem is not None:
                problems.add(f"line {reader.line_num}: {problem}")
            if len(problems) >= 10:
                problems.add("(and maybe more: stopped reading)")
                break
    except csv.Error as exc:
        raise TraverseError(f"{path}: not a CSV file ({exc})") from None
    problems.raise_if_any(TraverseError, path)
    return columns.arrays()


def thinned(x: np.ndarray, y: np.ndarray, buckets: int) -> tuple[np.ndarray, np.ndarray]:
    """At most about 4 points per bucket of a line drawn over ``buckets`` pixel columns: each bucket's first,
    last, lowest and highest point, in their order, so that the drawn line (its extremes, its spikes) is the
    same at that resolution while a long run's line costs what the picture can show."""
    n = len(x)
    if n <= 4 * buckets:
        return x, y
    edges = np.linspace(0, n, buckets + 1).astype(int)
    starts, sizes = edges[:-1], np.diff(edges)  # every bucket holds more than 4 points here
    # the buckets as rows of one array, padded past their ends so that the padding never is a row's first
    # lowest (+inf) or highest (-inf) point: np.argmin/argmax per row as per bucket, NaN winning alike
    index = starts[:, None] + np.arange(sizes.max())[None, :]
    inside = np.arange(sizes.max())[None, :] < sizes[:, None]
    values = y[np.minimum(index, n - 1)]
    lowest = np.argmin(np.where(inside, values, np.inf), axis=1)
    highest = np.argmax(np.where(inside, values, -np.inf), axis=1)
    picks = np.sort(np.stack([starts, starts + sizes - 1, starts + lowest, starts + highest], axis=1), axis=1)
    keep = np.ones(picks.shape, dtype=bool)
    keep[:, 1:] = picks[:, 1:] != picks[:, :-1]  # each point once, in time order
    i = picks[keep]
    return x[i], y[i]


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


_SIGNAL_BUCKETS = 600  # pixel columns of a signal panel at the figure's size and dpi (11 in x 120 / 2, less margins)
_PATH_POINTS = 4000  # points of a path line: far more than the 1080-pixel-wide figure resolves


def _plotted(header: Sequence[str]) -> list[str]:
    """The columns the two figures draw (every vehicle's path, heading, way points and Fig. 15 signals)."""
    wanted = {"body.x", "body.y", "body.heading", "controller.waypoint_x", "controller.waypoint_y"}
    wanted |= {sig for _, sig, _ in SIGNAL_PANELS}
    vehicles = vehicles_of(header)
    return [n for n in header if any(n == f"{v}.{w}" for v in vehicles for w in wanted)]


def _path_points(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A path of a long run by every k-th point (and its last): a smooth line, its look unchanged."""
    if len(x) <= _PATH_POINTS:
        return x, y
    i = np.unique(np.r_[np.arange(0, len(x), math.ceil(len(x) / _PATH_POINTS)), len(x) - 1])
    return x[i], y[i]


def vehicles_of(columns) -> list[str]:
    """Vehicle names that have a body position, in column order."""
    return [n[: -len(".body.x")] for n in columns if n.endswith(".body.x")]


def vehicles_of_instances(names) -> list[str]:
    """Vehicle names that have a body, in the order of a system's instances: the order of their columns in
    the run's results (what :class:`PreparedSignals` is built for before there are results)."""
    return [n[: -len(".body")] for n in names if n.endswith(".body")]


FIGURES = ("paths", "signals")  # paths.png (Fig. 14), signals.png (Fig. 15)


def plot_results(csv_path: str | Path, out_dir: str | Path, *, waypoints: dict | None = None) -> list[Path]:
    """Write ``paths.png`` (Fig. 14) and ``signals.png`` (Fig. 15) into ``out_dir``; returns their paths."""
    return [draw_figure(kind, csv_path, out_dir, waypoints=waypoints) for kind in FIGURES]


def draw_figure(
    kind: str,
    csv_path: str | Path,
    out_dir: str | Path,
    *,
    waypoints: dict | None = None,
    prepared: PreparedSignals | None = None,
    columns: dict[str, np.ndarray] | None = None,
) -> Path:
    """Write one of the :data:`FIGURES` of the results file into ``out_dir``; returns its path. Each reads
    the file itself, so that the two can be drawn at once in processes of their own
    (:mod:`orchestrator.figures`); ``prepared``: the signals figure built ahead, used if it fits;
    ``columns``: the file's columns read already (:class:`orchestrator.results_tail.ResultsTail`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    col = columns if columns is not None else read_results(csv_path, _plotted)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    names = vehicles_of(col)
    if not names:
        raise TraverseError(f"{csv_path}: no '<vehicle>.body.x' column to plot")
    missing = [f"{v}.body.{c}" for v in names for c in ("y", "heading") if f"{v}.body.{c}" not in col]
    if missing:
        raise TraverseError(f"{csv_path}: a vehicle's path needs x, y and heading; missing {', '.join(missing)}")
    if len(col["time"]) == 0:
        raise TraverseError(f"{csv_path}: no rows to plot")
    _check_drawable(csv_path, col)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    if kind == "paths":
        if waypoints is None:
            wp_file = Path(csv_path).with_name("waypoints.json")
            waypoints = read_waypoints(wp_file) if wp_file.exists() else {}
        fig = _paths_figure(plt, col, names, waypoints, colors)
    elif kind == "signals":
        fig = (prepared.fill(col) if prepared is not None else None) or _signals_figure(plt, col, names, colors)
    else:
        raise ValueError(f"no figure {kind!r}: one of {', '.join(FIGURES)}")
    return save_tight(fig, out_dir / f"{kind}.png")


# Beyond this a figure's axes cannot span the values: matplotlib's margins and ticks overflow to inf
_LARGEST_DRAWN = 1e300


def _check_drawable(csv_path, col: dict[str, np.ndarray]) -> None:
    """Every column a figure can draw, or a TraverseError naming each that it cannot (all at once): finite
    values beyond what an axis spans. (Non-finite ones are left out of the lines, as matplotlib does.)"""
    problems = Problems()
    for name, values in col.items():
        finite = np.abs(values[np.isfinite(values)])
        if finite.size and finite.max() > _LARGEST_DRAWN:
            problems.add(f"{name} reaches {finite.max():.3g}, beyond what a figure's axis can span")
    problems.raise_if_any(TraverseError, csv_path)


def read_waypoints(path: Path) -> dict[str, list[list[float]]]:
    """``waypoints.json`` (what ``traverse reference`` writes beside its CSV): each vehicle's way points as
    [X, Y] pairs of finite numbers [m]; anything else is a TraverseError naming the file and every entry
    that is wrong."""
    data = read_json_object(path, TraverseError, "way points file", "an object of vehicle: [[X, Y], ...]")
    problems = Problems()
    for vehicle, points in data.items():
        ok = isinstance(points, list) and all(
            isinstance(p, list)
            and len(p) == 2
            and all(isinstance(c, (int, float)) and not isinstance(c, bool) and math.isfinite(c) for c in p)
            for p in points
        )
        if not ok:
            problems.add(f"{vehicle}: expected a list of [X, Y] pairs of finite numbers (m), got {points!r:.60}")
    problems.raise_if_any(TraverseError, path)
    return data


def save_tight(fig: Any, path: Path, dpi: int = 120) -> Path:
    """``fig`` laid out by tight_layout (left of a figure legend, which :func:`_legend` puts at the right
    edge), written to ``path`` and closed."""
    import matplotlib.pyplot as plt

    if fig.legends:
        width = max(legend.get_window_extent().width for legend in fig.legends) / fig.bbox.width
        fig.tight_layout(rect=(0.0, 0.0, 1.0 - width, 1.0))
    else:
        fig.tight_layout()
    # tight_layout leaves a placeholder layout engine behind, and for a figure with an engine savefig draws
    # the whole figure once more before the drawing it saves (a third of signals.png's time); the layout
    # is final here, and the picture the same to the byte
    fig.set_layout_engine(None)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


_STYLES = ["-", ":", "--", "-."]

# Up to this many vehicles the legend sits inside a panel, as in the paper's figures; more would cover the
# panel and overflow onto the next ones, so they are listed beside the panels, the figure widened for them.
_LEGEND_INSIDE = 10
_LEGEND_ROWS = 40  # entries per column beside the panels
_LEGEND_COLUMN_WIDTH = 1.5  # inches

# A signal panel spans at least this fraction of its values' magnitude (and at least this much in its unit
# near zero): a signal that holds still, as in a straight run's steady state, varies by round-off (1e-12
# of its value), which autoscaling would stretch over the whole panel as if it were motion.
_STILL = 1e-3


def _legend(fig: Any, ax: Any, n_vehicles: int, handles: list | None = None) -> None:
    """The legend of ``ax``'s lines: in the panel for a few vehicles, else beside it (of ``handles`` if
    given)."""
    if n_vehicles <= _LEGEND_INSIDE:
        ax.legend()
        return
    handles = handles if handles is not None else ax.get_legend_handles_labels()[0]
    columns = math.ceil(len(handles) / _LEGEND_ROWS)
    fig.set_figwidth(fig.get_figwidth() + columns * _LEGEND_COLUMN_WIDTH)
    fig.legend(handles=handles, loc="center right", ncols=columns, fontsize="small", frameon=False)


def still_limits(lo: float, hi: float, unit: float = 1.0, within: float = _STILL) -> tuple[float, float] | None:
    """Limits spanning :data:`_STILL` of the magnitude of values from ``lo`` to ``hi`` (at least ``unit``),
    centred on them, where they span less than ``within`` of it (None: they span enough, or are not
    finite). The figures' panels have units in which a thousandth is nothing (m/s, deg, %, rpm); a sweep's
    metric may be in any, so it is held still only within round-off (``unit=0, within=1e-9``)."""
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return None
    magnitude = max(unit, abs(lo), abs(hi))
    if hi - lo >= within * magnitude:
        return None
    middle = (lo + hi) / 2
    return middle - 0.55 * _STILL * magnitude, middle + 0.55 * _STILL * magnitude


def hold_still(ax: Any, **rule: float) -> None:
    """Widen ``ax``'s y-limits by :func:`still_limits` (with ``rule``'s ``unit`` and ``within``; the view's
    limits are fixed then: call after the lines have their data)."""
    limits = still_limits(*ax.dataLim.intervaly, **rule)
    if limits is not None:
        ax.set_ylim(*limits)


def _paths_figure(plt, col: dict[str, np.ndarray], names: list[str], waypoints: dict, colors: list[str]):
    t = col["time"]
    fig, ax = plt.subplots(figsize=(9, 6))
    for k, v in enumerate(names):
        x, y, th = col[f"{v}.body.x"], col[f"{v}.body.y"], col[f"{v}.body.heading"]
        c = colors[k % len(colors)]
        ax.plot(*_path_points(x, y), _STYLES[k % len(_STYLES)], color=c, label=v)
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
            label = f"{v} way points" if len(names) <= _LEGEND_INSIDE else None  # else one entry for all
            ax.plot(w[:, 0], w[:, 1], "o", mfc="none", color=c, markersize=5, label=label)
            ax.plot(w[-1, 0], w[-1, 1], "x", color=c, markersize=9)
    ax.set_xlabel("X [m]")
    ax.set_ylabel("Y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    handles = None
    if len(names) > _LEGEND_INSIDE:
        from matplotlib.lines import Line2D

        handles = ax.get_legend_handles_labels()[0]
        if any(line.get_marker() == "o" for line in ax.get_lines()):
            mark = Line2D([], [], linestyle="none", marker="o", mfc="none", color="black", label="way points")
            handles.append(mark)
    _legend(fig, ax, len(names), handles)
    ax.set_title("Paths (paper Fig. 14)")
    return fig


def _signal_panels(plt, names: list[str], colors: list[str], line_data):
    """Fig. 15's figure: a panel per :data:`SIGNAL_PANELS` entry and in it a line per vehicle whose column
    ``line_data(column, factor)`` gives points for (None: no line). Returns (figure, axes, {column: (line,
    factor)})."""
    fig, axes = plt.subplots(3, 2, figsize=(11, 9), sharex=True)
    lines = {}
    for ax, (label, sig, scale) in zip(axes.flat, SIGNAL_PANELS):
        for k, v in enumerate(names):
            points = line_data(f"{v}.{sig}", scale)
            if points is not None:
                style = _STYLES[k % len(_STYLES)]
                lines[f"{v}.{sig}"] = (ax.plot(*points, style, color=colors[k % len(colors)], label=v)[0], scale)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    fig.suptitle("Leader and follower signals (paper Fig. 15)")
    return fig, axes, lines


def _signals_figure(plt, col: dict[str, np.ndarray], names: list[str], colors: list[str]):
    t = col["time"]

    def points(name: str, scale: float):
        return thinned(t, col[name] * scale, _SIGNAL_BUCKETS) if name in col else None

    fig, axes, _ = _signal_panels(plt, names, colors, points)
    for ax in axes.flat:
        hold_still(ax)
    _legend(fig, axes[0, 0], len(names))  # after the lines: its "best" place depends on them
    return fig


class PreparedSignals:
    """Fig. 15 built and drawn once before its data exists (the figure drawer does it while the run steps,
    :mod:`orchestrator.figures`), so that the figure's axes, ticks and text layout are ready when the results
    come: :meth:`fill` then only sets the lines' points. The PNG is the same to the byte as a figure drawn
    from scratch (``tests/test_figures.py``); results of other vehicles, or without a column of a line, are
    not this figure's (:meth:`fill` returns None and the caller draws from scratch)."""

    def __init__(self, names: list[str], span: tuple[float, float] = (0.0, 1.0)):
        import matplotlib.pyplot as plt

        self.names = list(names)
        colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
        placeholder = ([span[0], span[1]], [0.0, 1.0])
        self._fig, self._axes, self._lines = _signal_panels(plt, self.names, colors, lambda n, s: placeholder)
        self._fig.canvas.draw()  # makes the tick objects and lays out their texts ahead (the slow part)

    def fill(self, col: dict[str, np.ndarray]):
        """The figure with the results ``col`` (once), or None if they are not this figure's."""
        if self._fig is None or vehicles_of(col) != self.names or any(n not in col for n in self._lines):
            return None
        t = col["time"]
        for name, (line, scale) in self._lines.items():
            line.set_data(*thinned(t, col[name] * scale, _SIGNAL_BUCKETS))
        for ax in self._axes.flat:
            ax.relim()
            ax.autoscale_view()
            hold_still(ax)
        _legend(self._fig, self._axes[0, 0], len(self.names))
        fig, self._fig = self._fig, None
        return fig
