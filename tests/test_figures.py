"""The figures drawn in forked drawers (orchestrator/figures.py): the same files as drawn in-process, never
lost to a drawer that died, the same errors, and no process left behind."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from components.errors import TraverseError
from orchestrator.figures import FigureDrawers
from orchestrator.interrupt import RunInterrupted
from orchestrator.plots import (
    FIGURES,
    SIGNAL_PANELS,
    PreparedSignals,
    _plotted,
    draw_figure,
    read_results,
    save_tight,
    vehicles_of,
    vehicles_of_instances,
)

ROOT = Path(__file__).resolve().parents[1]


def _on_a_curve(k: int, t: np.ndarray):
    """Vehicle k's path columns: a left curve of radius 40 m, each vehicle 8 m behind the one before."""
    return (
        ("body.x", 40.0 * np.sin(t / 12.0) - 8.0 * k),
        ("body.y", 40.0 * (1 - np.cos(t / 12.0))),
        ("body.heading", t / 12.0),
    )


def _write_results(path: Path, columns_of, vehicles=("leader", "follower"), seconds: float = 12.0) -> Path:
    """A results file of tractors (two by default) over 12 s: ``columns_of(k, t)`` gives vehicle k's
    (column, values)."""
    t = np.arange(0.0, seconds, 0.02)
    names, columns = [], []
    for k, v in enumerate(vehicles):
        for name, values in columns_of(k, t):
            names.append(f"{v}.{name}")
            columns.append(values)
    rows = np.column_stack([t, *columns])
    lines = [",".join(["time", *names])] + [",".join(repr(float(v)) for v in row) for row in rows]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def results(tmp_path_factory) -> Path:
    """A small results file of two tractors on a curve (the columns the figures draw)."""

    def columns_of(k, t):
        return (
            *_on_a_curve(k, t),
            ("body.speed", 3.3 + 0.1 * np.sin(t)),
            ("body.yaw_rate", np.full_like(t, 1 / 12.0)),
            ("engine.speed_rpm", 1800 + 10 * np.cos(t)),
        )

    return _write_results(tmp_path_factory.mktemp("figures") / "results.csv", columns_of)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


@pytest.mark.slow  # 1.5-2.2 s: the full suite runs it, the inner loop keeps its minute
def test_the_drawers_write_the_figures_this_process_would(results, tmp_path):
    with FigureDrawers(FIGURES) as drawers:
        assert drawers._drawer is not None
        pid = drawers._drawer[0]
        assert os.getpid() != pid and os.getpriority(os.PRIO_PROCESS, pid) >= os.getpriority(os.PRIO_PROCESS, 0)
        got = drawers.draw(results, tmp_path / "forked")
    want = [draw_figure(kind, results, tmp_path / "here") for kind in FIGURES]
    assert [p.name for p in got] == ["paths.png", "signals.png"]
    for a, b in zip(got, want, strict=True):
        assert a.read_bytes() == b.read_bytes() and a.stat().st_size > 10_000
    with pytest.raises(ChildProcessError):  # reaped: no zombie left
        os.waitpid(pid, os.WNOHANG)


@pytest.mark.skipif(not hasattr(os, "sched_getscheduler"), reason="Linux scheduling classes")
def test_a_waiting_drawer_takes_only_idle_cpu(results, tmp_path):
    """While the run steps the drawer is idle-class (it gets a core only when the loop and the companion
    leave it idle) where it may leave that class to draw, else at nice 10; it draws when asked."""
    from orchestrator.figures import can_leave_idle

    nice = min(19, os.nice(0) + 10)
    idle = can_leave_idle(nice)
    with FigureDrawers(FIGURES) as drawers:
        assert drawers._drawer is not None
        pid = drawers._drawer[0]
        deadline = time.monotonic() + 10
        while os.getpriority(os.PRIO_PROCESS, pid) != nice and time.monotonic() < deadline:
            time.sleep(0.01)
        while idle and os.sched_getscheduler(pid) != os.SCHED_IDLE and time.monotonic() < deadline:
            time.sleep(0.01)
        assert os.getpriority(os.PRIO_PROCESS, pid) == nice
        assert os.sched_getscheduler(pid) == (os.SCHED_IDLE if idle else os.SCHED_OTHER)
        assert [p.name for p in drawers.draw(results, tmp_path)] == ["paths.png", "signals.png"]


@pytest.mark.slow  # a second of figures each: the inner loop keeps the identity test
def test_a_drawer_that_died_leaves_its_figures_to_this_process(results, tmp_path):
    with FigureDrawers(FIGURES) as drawers:
        assert drawers._drawer is not None
        os.kill(drawers._drawer[0], signal.SIGKILL)
        got = drawers.draw(results, tmp_path)
    assert [p.name for p in got] == ["paths.png", "signals.png"]
    assert got[1].read_bytes() == draw_figure("signals", results, tmp_path / "here").read_bytes()


@pytest.mark.slow  # a second of figures each: the inner loop keeps the identity test
def test_a_fork_of_the_drawer_that_died_leaves_its_figure_to_this_process(results, tmp_path, monkeypatch):
    """The drawer draws the first figure and forks for the second; that fork killed, the second figure is
    drawn here and the first is the drawer's."""
    from orchestrator import figures

    answer = figures._answer

    def dies_for_signals(kind, csv_path, out_dir):
        if kind == "signals":
            os.kill(os.getpid(), signal.SIGKILL)
        return answer(kind, csv_path, out_dir)

    monkeypatch.setattr(figures, "_answer", dies_for_signals)  # before the fork: the drawer has it
    with FigureDrawers(FIGURES) as drawers:
        monkeypatch.setattr(figures, "_answer", answer)
        got = drawers.draw(results, tmp_path)
    assert [p.name for p in got] == ["paths.png", "signals.png"] and all(p.exists() for p in got)


def test_a_figure_that_cannot_be_drawn_says_why_as_in_this_process(tmp_path):
    path = tmp_path / "results.csv"
    path.write_text("time,a.engine.speed\n0.0,1.0\n0.02,1.1\n", encoding="utf-8")
    with pytest.raises(TraverseError) as here:
        draw_figure("paths", path, tmp_path)
    with FigureDrawers(FIGURES) as drawers, pytest.raises(TraverseError) as forked:
        drawers.draw(path, tmp_path)
    assert str(forked.value) == str(here.value) and "no '<vehicle>.body.x' column" in str(here.value)
    assert not list(tmp_path.glob("*.png"))


def test_a_signal_while_waiting_stops_the_wait_and_kills_the_drawers(results, tmp_path, monkeypatch):
    from orchestrator import figures

    def interrupted():
        raise RunInterrupted(signal.SIGINT, 1.0, 50)

    drawers = FigureDrawers(FIGURES).start()
    assert drawers._drawer is not None
    pid = drawers._drawer[0]
    monkeypatch.setattr(figures.STOP_REQUEST, "check", interrupted)
    with pytest.raises(RunInterrupted):
        drawers.draw(results, tmp_path, poll=1e-4)
    assert drawers._drawer is None and not _alive(pid)


@pytest.mark.slow  # a second of figures each: the inner loop keeps the identity test
def test_drawers_whose_parent_died_exit(tmp_path):
    """The parent killed before it asked for anything: its drawer finds its pipe closed and exits."""
    script = (
        "import os, sys\n"
        "from orchestrator.figures import FigureDrawers\n"
        "d = FigureDrawers(('paths', 'signals')).start()\n"
        "print(d._drawer[0], flush=True)\n"
        "os.kill(os.getpid(), 9)\n"
    )
    out = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True)
    pids = [int(p) for p in out.stdout.split()]
    assert len(pids) == 1
    deadline = time.monotonic() + 20.0
    while any(_alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(_alive(p) for p in pids)


@pytest.mark.slow  # a second of figures each: the inner loop keeps the identity test
def test_without_fork_the_figures_are_drawn_here(results, tmp_path, monkeypatch):
    from orchestrator import figures

    monkeypatch.delattr(figures.os, "fork")
    with FigureDrawers(FIGURES) as drawers:
        assert drawers._drawer is None
        got = drawers.draw(results, tmp_path)
    assert [p.name for p in got] == ["paths.png", "signals.png"] and all(p.exists() for p in got)


@pytest.fixture(scope="module")
def full_results(tmp_path_factory) -> Path:
    """Results of two tractors with every column the signals figure draws (Fig. 15's six panels)."""

    def columns_of(k, t):
        return (
            *_on_a_curve(k, t),
            *((sig, (k + 1) * np.sin(t * (j + 1)) + j) for j, (_, sig, _) in enumerate(SIGNAL_PANELS)),
        )

    return _write_results(tmp_path_factory.mktemp("figures_full") / "results.csv", columns_of)


def test_the_signals_figure_built_ahead_is_the_one_drawn_from_scratch(full_results, tmp_path):
    """Built and drawn before the results exist, then filled: the PNG is the fresh figure's to the byte."""
    prepared = PreparedSignals(["leader", "follower"], (0.0, 12.0))
    col = read_results(full_results, _plotted)
    fig = prepared.fill(col)
    assert fig is not None
    assert prepared.fill(col) is None  # a figure is filled once
    ahead = save_tight(fig, tmp_path / "ahead.png")
    fresh = draw_figure("signals", full_results, tmp_path / "fresh")
    assert ahead.read_bytes() == fresh.read_bytes() and fresh.stat().st_size > 10_000


@pytest.mark.slow  # 1.5-2.2 s: the full suite runs it, the inner loop keeps its minute
def test_a_figure_built_for_other_results_is_not_used(results, full_results, tmp_path):
    """Other vehicles, or results without a column one of its lines draws: the figure is drawn from scratch,
    the same as without one."""
    assert PreparedSignals(["leader", "follower"]).fill(read_results(results, _plotted)) is None  # no slip
    other = PreparedSignals(["leader"])
    assert other.fill(read_results(full_results, _plotted)) is None
    used = draw_figure("signals", full_results, tmp_path / "other", prepared=other)
    assert used.read_bytes() == draw_figure("signals", full_results, tmp_path / "fresh").read_bytes()


@pytest.mark.slow  # the inner loop keeps the in-process identity tests above
def test_drawers_told_the_vehicles_write_the_figures_this_process_would(full_results, tmp_path):
    with FigureDrawers(FIGURES, vehicles=["leader", "follower"], span=(0.0, 12.0)) as drawers:
        got = drawers.draw(full_results, tmp_path / "forked")
    for a in got:
        assert a.read_bytes() == draw_figure(a.stem, full_results, tmp_path / "here").read_bytes()


@pytest.mark.parametrize("scenario", ["leader_follower.toml", "convoy_8.toml"])
def test_the_vehicles_a_run_announces_are_its_results_vehicles(scenario, tmp_path):
    """The drawer builds the signals figure for the vehicles of the system's instances, before the results
    exist: they must be the results' vehicles, in their column order, or the head start is never used."""
    from orchestrator.api import prepare_system
    from orchestrator.cli import main

    _, structure = prepare_system(ROOT / "scenarios" / scenario)
    out = tmp_path / "run"
    args = ["run", str(ROOT / "scenarios" / scenario), "--out", str(out), "--stop", "0.04", "-q"]
    assert main([*args, "--no-plots", "--no-estimate"]) == 0
    header = (out / "results.csv").read_text().splitlines()[0].split(",")
    assert vehicles_of_instances(structure.names) == vehicles_of(header) and len(vehicles_of(header)) >= 2


@pytest.mark.slow
def test_the_drawer_reads_the_results_while_they_are_written(full_results, tmp_path, monkeypatch):
    """Told the results file, the drawer reads it as the run writes it, row by row: after the run it reads
    nothing again (the plots' reader is never called, here or in the drawer, a fork of this process), and
    the figures are those drawn from scratch."""
    import orchestrator.plots as plots

    results = tmp_path / "run" / "results.csv"
    results.parent.mkdir()
    read_again = tmp_path / "read again"
    real = plots.read_results
    monkeypatch.setattr(plots, "read_results", lambda *a, **k: read_again.touch() or real(*a, **k))
    lines = full_results.read_bytes().splitlines(keepends=True)
    with FigureDrawers(FIGURES, vehicles=["leader", "follower"], span=(0.0, 12.0), results=results) as drawers:
        with open(results, "wb") as f:
            for k in range(0, len(lines), 50):
                f.write(b"".join(lines[k : k + 50]))
                f.flush()
                time.sleep(0.05)
        got = drawers.draw(results, tmp_path / "figures")
    assert not read_again.exists()
    monkeypatch.undo()
    for a in got:
        assert a.read_bytes() == draw_figure(a.stem, full_results, tmp_path / "here").read_bytes()


def _idle_and_back() -> tuple[bool, bool]:
    """In this process: (what can_leave_idle predicts, what the kernel then does) at nice 10."""
    from orchestrator.figures import can_leave_idle

    nice = os.nice(10)
    predicted = can_leave_idle(nice)
    os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except PermissionError:
        return predicted, False
    return predicted, True


@pytest.mark.skipif(not hasattr(os, "sched_setscheduler"), reason="Linux scheduling classes")
@pytest.mark.parametrize("who", ["this user", "nobody"])
def test_the_drawer_predicts_whether_it_may_leave_the_idle_class(who):
    """The drawer enters the idle class only where it may leave it to draw: the prediction is the kernel's
    answer, for this user and for an unprivileged one (root dropping to nobody in a fork)."""
    if who == "nobody" and os.geteuid() != 0:
        pytest.skip("needs root to become nobody")
    reader, writer = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: never returns into pytest
        code = 1
        try:
            if who == "nobody":
                os.setgid(65534)
                os.setuid(65534)
            predicted, left = _idle_and_back()
            os.write(writer, f"{int(predicted)}{int(left)}".encode())
            code = 0
        finally:
            os._exit(code)
    os.close(writer)
    answer = os.read(reader, 2).decode()
    os.close(reader)
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0 and len(answer) == 2
    assert answer[0] == answer[1], f"predicted {answer[0]}, the kernel answered {answer[1]}"
    if who == "nobody":
        assert answer == "00"  # an unprivileged drawer stays at nice 10, in the normal class


def _results_of(path: Path, vehicles: int, columns_of, seconds: float = 12.0) -> dict[str, np.ndarray]:
    """Results columns of ``vehicles`` tractors (``columns_of(k, t)``), written to ``path`` and read back."""
    names = ["leader", *(f"follower{k}" for k in range(1, vehicles))]
    return read_results(_write_results(path, columns_of, names, seconds), _plotted)


def test_a_signal_holding_still_is_drawn_still_ahead_and_from_scratch(tmp_path):
    """A straight run's steady state varies by round-off (1e-12 of a value, 1e-28 near zero): the panel
    shows a flat line, not that noise stretched over its height; a signal that moves fills its panel."""
    still = {"body.speed": 3.018, "body.yaw_rate": 0.0, "engine.speed_rpm": 2201.7, "body.drawbar_angle": 0.0}

    def columns_of(k, t):
        noise = np.sin(37.0 * t + k)
        return (
            *_on_a_curve(k, t),
            *((sig, value + (1e-12 * value if value else 1e-28) * noise) for sig, value in still.items()),
            ("body.slip_left", 0.014 + 0.002 * np.sin(t)),
            ("body.slip_right", 0.014 + 0.002 * np.cos(t)),
        )

    col = _results_of(tmp_path / "results.csv", 2, columns_of)
    names = vehicles_of(col)
    fig = PreparedSignals(names, (0.0, 12.0)).fill(col)
    for ax, (_, sig, scale) in zip(fig.axes, SIGNAL_PANELS):
        lo, hi = ax.get_ylim()
        values = np.concatenate([col[f"{v}.{sig}"] * scale for v in names])
        share = (values.max() - values.min()) / (hi - lo)  # of the panel's height the line covers
        if sig in still:
            assert share < 1e-6, (sig, lo, hi)
            assert lo < values.min() and values.max() < hi
            magnitude = max(1.0, abs(still[sig] * scale))
            assert 1e-3 * magnitude <= hi - lo < 1e-2 * magnitude  # a flat line, its value readable
        else:
            assert share > 0.8, (sig, lo, hi)
    # and the figure drawn from scratch is the same to the byte
    ahead = save_tight(fig, tmp_path / "ahead.png")
    fresh = draw_figure("signals", tmp_path / "results.csv", tmp_path / "fresh")
    assert ahead.read_bytes() == fresh.read_bytes()


def _overlap(a, b) -> bool:
    return a.x0 < b.x1 and b.x0 < a.x1 and a.y0 < b.y1 and b.y0 < a.y1


@pytest.mark.parametrize(
    "vehicles", [pytest.param(10, marks=pytest.mark.slow), 12, pytest.param(45, marks=pytest.mark.slow)]
)
def test_a_convoy_too_long_for_a_panel_is_listed_beside_the_panels(vehicles, tmp_path):
    """Up to ten vehicles the legend is in a panel (as the paper's); more are listed beside the panels,
    every one of them, the legend overlapping no panel and inside the picture."""
    import matplotlib.pyplot as plt

    from orchestrator.plots import _paths_figure, _signals_figure

    def columns_of(k, t):
        return (
            *_on_a_curve(k, t),
            *((sig, (k + 1) * np.sin(t * (j + 1)) + j) for j, (_, sig, _) in enumerate(SIGNAL_PANELS)),
        )

    col = _results_of(tmp_path / "results.csv", vehicles, columns_of, seconds=2.0)
    names = vehicles_of(col)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    waypoints = {"leader": [[50.0, 10.0], [60.0, 40.0]]}
    for kind, fig in (
        ("signals", _signals_figure(plt, col, names, colors)),
        ("paths", _paths_figure(plt, col, names, waypoints, colors)),
    ):
        save_tight(fig, tmp_path / f"{kind}.png")
        inside = [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None]
        legends = inside + list(fig.legends)
        assert len(legends) == 1
        labels = [text.get_text() for text in legends[0].get_texts()]
        if vehicles <= 10:
            assert inside and inside[0].axes is fig.axes[0]
            assert [label for label in labels if not label.endswith(" way points")] == names
        else:
            assert fig.legends and not inside
            assert labels == names + (["way points"] if kind == "paths" else [])
            box = fig.legends[0].get_window_extent()
            assert not any(_overlap(box, ax.get_window_extent()) for ax in fig.axes), kind
            assert 0 <= box.x0 and box.x1 <= fig.bbox.width and 0 <= box.y0 and box.y1 <= fig.bbox.height


@pytest.mark.slow  # two figures of 12 vehicles
def test_a_long_convoys_signals_figure_built_ahead_is_the_one_drawn_from_scratch(tmp_path):
    def columns_of(k, t):
        return (
            *_on_a_curve(k, t),
            *((sig, (k + 1) * np.sin(t * (j + 1)) + j) for j, (_, sig, _) in enumerate(SIGNAL_PANELS)),
        )

    col = _results_of(tmp_path / "results.csv", 12, columns_of, seconds=2.0)
    ahead = save_tight(PreparedSignals(vehicles_of(col), (0.0, 2.0)).fill(col), tmp_path / "ahead.png")
    assert ahead.read_bytes() == draw_figure("signals", tmp_path / "results.csv", tmp_path / "fresh").read_bytes()
