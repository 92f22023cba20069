"""The replay page (``replay.html``) looked at in headless Chromium, as a person would: it opens offline with
no console error and no request, draws the poses the CSV and the run's geometry give (computed here with the
body model's own kinematics), shows a follower's way points as its FMU chose them, and its controls work.

Without Chromium (Debian's ``chromium``) or Playwright these tests skip, except under CI=true, where they fail.
``TRAVERSE_UPDATE_DOCS=1`` makes the screenshot test also write the README's picture, docs/replay.png.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from browser import Visit, chromium, launch, open_replay, screenshot

from components.body import Body
from components.parameters import load_parameters
from orchestrator.cli import main
from orchestrator.plots import SIGNAL_PANELS, read_results, vehicles_of
from orchestrator.replay import load_replay

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parents[1]
POSE = ("x", "y", "heading", "drawbar_angle", "sled_angle")


@pytest.fixture(scope="module")
def browser():
    path = chromium()
    if path is None:
        if os.environ.get("CI") == "true":
            pytest.fail("the replay's browser tests need Debian's chromium and playwright (.ci/run installs both)")
        pytest.skip("no chromium (or no playwright) on this machine")
    with launch(path) as launched:
        yield launched


@pytest.fixture(scope="module")
def paper(paper_run, browser):
    """The paper run's replay open in the browser, and its CSV columns and status."""
    with open_replay(browser, paper_run / "replay.html") as visit:
        yield (
            visit,
            read_results(paper_run / "results.csv"),
            json.loads((paper_run / "results.csv.status.json").read_text()),
        )


def box(cx: float, cy: float, angle: float, length: float, width: float) -> list[tuple[float, float]]:
    c, s = np.cos(angle), np.sin(angle)
    corners = [(a, b) for a in (length / 2, -length / 2) for b in (width / 2, -width / 2)]
    return [(cx + a * c - b * s, cy + a * s + b * c) for a, b in corners]


def expected_pose(col: dict, status: dict, vehicle: str, t: float) -> dict:
    """The vehicle's polygons at ``t`` from the CSV (linear between rows) and the geometry its run recorded,
    the sled placed by the body model's own eq. 5 (components.body.Body.sled_position)."""
    values = status["run"]["components"][f"{vehicle}.body"]["parameter_values"]
    g = {k: values[f"body.{k}"] for k in ("L_TA", "L_A", "L_SD", "L_TS", "b", "l", "track_width", "J_SD", "m_SD")}
    params = load_parameters()
    params["body"].update(g)
    x, y, th, phi, psi = (float(np.interp(t, col["time"], col[f"{vehicle}.body.{c}"])) for c in POSE)
    sled = Body(params).sled_position([x, y, th, phi, psi])
    hitch = (x - g["L_TA"] * np.cos(th), y - g["L_TA"] * np.sin(th))
    end = (hitch[0] - g["L_A"] * np.cos(th + phi), hitch[1] - g["L_A"] * np.sin(th + phi))
    sled_width = np.sqrt(12 * g["J_SD"] / g["m_SD"] - g["L_SD"] ** 2)  # a uniform plate with the run's J_SD
    n = (-np.sin(th) * g["b"] / 2, np.cos(th) * g["b"] / 2)
    return {
        "body": box(x, y, th, g["l"], g["b"] - g["track_width"]),
        "track_left": box(x + n[0], y + n[1], th, g["l"], g["track_width"]),
        "track_right": box(x - n[0], y - n[1], th, g["l"], g["track_width"]),
        "drawbar": [hitch, end],
        "sled": box(sled[0], sled[1], th + psi, g["L_SD"], sled_width),
        "sled_centroid": [sled],
    }


def same_points(page: list, expected: list, tol: float = 1e-7) -> bool:
    a, b = sorted(map(tuple, page)), sorted(expected)
    return len(a) == len(b) and all(np.hypot(p[0] - q[0], p[1] - q[1]) < tol for p, q in zip(a, b))


def distance_to_path(point, xs: np.ndarray, ys: np.ndarray) -> float:
    p = np.asarray(point)
    a, b = np.column_stack([xs[:-1], ys[:-1]]), np.column_stack([xs[1:], ys[1:]])
    ab = b - a
    u = np.clip(((p - a) * ab).sum(axis=1) / np.maximum((ab**2).sum(axis=1), 1e-300), 0.0, 1.0)
    return float(np.hypot(*(a + u[:, None] * ab - p).T).min())


def test_the_page_opens_offline_with_no_console_error_and_no_request(paper, paper_run):
    visit, _, _ = paper
    # convoy_8's 60 s must stay under 5 MB: the same rows for four times the vehicles (its page: 3.3 MB)
    assert (paper_run / "replay.html").stat().st_size < 5e6 / 4
    assert visit.page.evaluate("document.title") == "Traverse replay"
    assert visit.errors == [] and visit.other_requests() == []
    assert visit.url.startswith("file://") and visit.page.is_hidden("#incomplete")


@pytest.mark.parametrize("t", [0.0, 7.31, 20.0, 22.345, 25.0, 41.99, 60.0])
def test_the_drawn_poses_are_those_of_the_csv_and_the_runs_geometry(paper, t):
    visit, col, status = paper
    state = visit.page.evaluate("t => replay.state(t)", t)
    assert [v["name"] for v in state["vehicles"]] == ["leader", "follower"]
    for drawn in state["vehicles"]:
        expected = expected_pose(col, status, drawn["name"], t)
        for part, points in expected.items():
            page_points = drawn[part] if part != "sled_centroid" else [drawn[part]]
            assert same_points(page_points, points), (t, drawn["name"], part, page_points, points)


def test_the_follower_steers_to_the_way_point_its_fmu_recorded(paper_run, paper):
    visit, col, _ = paper
    replay = load_replay(paper_run / "results.csv")
    follower = next(v for v in replay.vehicles if v.name == "follower")
    t = col["time"]
    wx, wy = col["follower.controller.waypoint_x"], col["follower.controller.waypoint_y"]
    compared = 0
    for update in follower.waypoints:
        row = int(np.searchsorted(t, update["t"] + 1e-9))  # the first row after the update: its output
        if update["selected"] is None or row >= len(t):
            continue
        assert tuple(update["selected"]) == (wx[row], wy[row]), update["t"]  # rebuilt == the FMU's, exactly
        compared += 1
    assert compared >= 59 and replay.notes == []
    # what the page shows between two updates: the FMU's selection and the list it chose from
    for t_seen in (5.5, 24.5, 47.2):
        drawn = visit.page.evaluate("t => replay.state(t).vehicles[1]", t_seen)
        row = int(np.searchsorted(t, t_seen))
        assert tuple(drawn["selected"]) == (wx[row], wy[row])
        assert len(drawn["waypoints"]) >= 5 and list(drawn["selected"]) in drawn["waypoints"]


def test_at_25_s_the_leaders_sled_cuts_the_corner_and_is_drawn_there(paper, tmp_path):
    visit, col, status = paper
    shot = screenshot(visit, 25.0, tmp_path / "replay.png")
    if os.environ.get("TRAVERSE_UPDATE_DOCS") == "1":
        shutil.copy(shot, ROOT / "docs" / "replay.png")
    leader = visit.page.evaluate("replay.state(25).vehicles[0]")
    before = col["time"] <= 25.0
    path = col["leader.body.x"][before], col["leader.body.y"][before]
    off_page = distance_to_path(leader["sled_centroid"], *path)
    off_csv = distance_to_path(expected_pose(col, status, "leader", 25.0)["sled_centroid"][0], *path)
    assert off_page == pytest.approx(off_csv, abs=1e-9) and off_csv > 0.2  # metres inside the turn
    x, y = visit.page.evaluate("p => replay.worldToPage(p[0], p[1])", leader["sled_centroid"])
    from PIL import Image

    pixel = Image.open(shot).convert("RGB").getpixel((int(x), int(y)))
    assert "#{:02x}{:02x}{:02x}".format(*pixel) == leader["sled_color"]
    assert visit.errors == []


def time_of(visit: Visit) -> float:
    return visit.page.evaluate("replay.time()")


def test_the_controls_play_step_seek_follow_zoom_and_pan(paper):
    visit, col, _ = paper
    page = visit.page
    page.evaluate("replay.seek(10)")
    page.select_option("#speed", "16")
    page.click("#play")
    page.wait_for_timeout(400)
    page.click("#play")
    assert time_of(visit) > 11.0 and not page.evaluate("replay.playing()")  # 16x: seconds in a fraction
    page.evaluate("replay.seek(10)")
    page.click("#forward")
    assert time_of(visit) == pytest.approx(10.02, abs=1e-12)
    page.click("#back")
    page.click("#back")
    assert time_of(visit) == pytest.approx(9.98, abs=1e-12)
    box_ = page.locator("#slider").bounding_box()
    page.mouse.click(box_["x"] + box_["width"] / 2, box_["y"] + box_["height"] / 2)
    assert 28.0 < time_of(visit) < 32.0  # the middle of a 60 s run
    panel = page.locator("#signals canvas").first.bounding_box()
    left, right = 46, panel["width"] - 8  # the plot frame inside the panel (Panel.frame)
    page.mouse.click(panel["x"] + left + (right - left) * 40 / 60, panel["y"] + panel["height"] / 2)
    assert time_of(visit) == pytest.approx(40.0, abs=60 / (right - left))
    page.select_option("#follow", "follower")
    camera = page.evaluate("replay.camera()")
    follower = page.evaluate("replay.state(replay.time()).vehicles[1]")
    xs, ys = zip(*(follower["body"] + follower["sled"]))
    assert min(xs) < camera["cx"] < max(xs) and min(ys) < camera["cy"] < max(ys)
    view = page.locator("#view").bounding_box()
    page.mouse.move(view["x"] + view["width"] / 2, view["y"] + view["height"] / 2)
    page.mouse.wheel(0, -400)
    zoomed = page.evaluate("replay.camera()")
    assert zoomed["scale"] > 1.5 * camera["scale"]
    page.mouse.down()
    page.mouse.move(view["x"] + view["width"] / 2 + 100, view["y"] + view["height"] / 2)
    page.mouse.up()
    panned = page.evaluate("replay.camera()")
    assert panned["cx"] == pytest.approx(zoomed["cx"] - 100 / zoomed["scale"], rel=1e-9)
    page.click("#fit")
    assert page.evaluate("replay.camera()")["scale"] == pytest.approx(camera["scale"], rel=1e-9)
    assert visit.errors == [] and visit.other_requests() == []


def test_the_replay_of_a_stopped_run_says_so_on_the_page(tmp_path, browser):
    from test_replay import write_results

    csv_path = write_results(tmp_path, marker="run stopped at t = 1.5 s (step 3): a step failed", completed=False)
    assert main(["view", str(csv_path)]) == 0
    with open_replay(browser, tmp_path / "replay.html") as visit:
        banner = visit.page.locator("#incomplete")
        assert banner.is_visible() and "Incomplete run: run stopped at t = 1.5 s" in banner.inner_text()
        assert visit.errors == []


def test_eight_tractors_each_drawn_in_a_colour_of_its_own(tmp_path, browser):
    out = tmp_path / "convoy"
    assert main(["run", str(ROOT / "scenarios" / "convoy_8.toml"), "--out", str(out), "--stop", "1", "-q"]) == 0
    with open_replay(browser, out / "replay.html") as visit:
        state = visit.page.evaluate("replay.state(1)")
        assert len(state["vehicles"]) == 8 and len({v["color"] for v in state["vehicles"]}) == 8
        assert visit.page.locator("#legend div").count() == 8
        assert all(v["selected"] for v in state["vehicles"][1:])  # seven followers, each with its way point
        # the first second is the trim's straight steady state: every signal holds still but for
        # round-off, and each panel draws it flat (not that noise over its height), its ends told apart
        col = read_results(out / "results.csv")
        panels = visit.page.evaluate("replay.panels()")
        assert [p["label"] for p in panels] == [label for label, _, _ in SIGNAL_PANELS]
        for panel, (_, sig, scale) in zip(panels, SIGNAL_PANELS):
            values = np.concatenate([col[f"{v}.{sig}"] * scale for v in vehicles_of(col)])
            lo, hi = panel["range"]
            assert lo < values.min() and values.max() < hi
            assert (values.max() - values.min()) / (hi - lo) < 1e-6, panel
            assert 1e-3 * max(1.0, abs(values.mean())) <= hi - lo < 1e-2 * max(1.0, abs(values.mean()))
            assert panel["ends"][0] != panel["ends"][1]
            assert 2 + panel["labelWidth"] < panel["left"]  # the labels left of the plot, not over it
        assert visit.errors == [] and visit.other_requests() == []


def test_run_with_no_plots_writes_no_replay(tmp_path):
    assert (
        main(
            ["run", str(ROOT / "scenarios" / "leader_follower.toml"), "--out", str(tmp_path), "--stop", "0.2"]
            + ["-q", "--no-plots"]
        )
        == 0
    )
    assert (tmp_path / "results.csv").exists() and not (tmp_path / "replay.html").exists()
