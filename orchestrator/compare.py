"""The follower comparison: the paper's section-4 case with both follower control laws, one figure, one table.

``compare_followers(scenario)`` co-simulates ``scenarios/compare_followers.toml`` (one leader, a flexible and a
rigid follower), then measures each follower from the results alone, the same way for both laws:

* drawbar angle: max |phi| after the leader's turn (t >= 20 s, ``after``), the payload stability the paper
  is about (Fig. 15);
* formation error: the distance from the follower to its rectangular slot in the leader's frame, P_ref =
  P_L - D_long i_L + D_lat j_L (the formation both laws are given: D_long behind, D_lat beside), split into
  the longitudinal part (along i_L, > 0: too close) and the lateral part (along j_L, > 0: too far left);
  RMS and max over the whole run.

It writes ``results.csv`` (every signal), ``followers.png`` (paths, drawbar angles, formation errors) and
``followers.csv`` / ``followers.md`` (the numbers) into the output directory.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import ScenarioError

PROJECT_DIR = Path(__file__).resolve().parents[1]
DEFAULT_SCENARIO = PROJECT_DIR / "scenarios" / "compare_followers.toml"
TURN_TIME = 20.0  # s, the leader's way-point switch in the paper's case


@dataclass(frozen=True)
class FollowerNumbers:
    """What the comparison reports for one tractor (the leader has no formation error: NaN)."""

    vehicle: str
    fmu: str
    max_drawbar_deg_after: float
    error_rms: float
    error_max: float
    longitudinal_rms: float
    lateral_rms: float
    lateral_max: float


def formation_error(col: dict, leader: str, follower: str, D_long: float, D_lat: float):
    """(longitudinal, lateral) position of ``follower`` relative to its slot, in the leader frame [m]."""
    xl, yl, hl = col[f"{leader}.body.x"], col[f"{leader}.body.y"], col[f"{leader}.body.heading"]
    c, s = np.cos(hl), np.sin(hl)
    ex = col[f"{follower}.body.x"] - (xl - D_long * c - D_lat * s)
    ey = col[f"{follower}.body.y"] - (yl - D_long * s + D_lat * c)
    return ex * c + ey * s, -ex * s + ey * c


def _rms(a) -> float:
    return float(np.sqrt(np.mean(np.square(a))))


def measure(
    col: dict, leader: str, follower: str | None, fmu: str, D_long: float, D_lat: float, after: float = TURN_TIME
) -> FollowerNumbers:
    t = col["time"]
    who = follower or leader
    late = t >= after - 1e-9
    phi = np.degrees(np.abs(col[f"{who}.body.drawbar_angle"][late])) if late.any() else np.array([math.nan])
    if follower is None:
        nan = math.nan
        return FollowerNumbers(who, fmu, float(phi.max()), nan, nan, nan, nan, nan)
    lon, lat = formation_error(col, leader, follower, D_long, D_lat)
    norm = np.hypot(lon, lat)
    return FollowerNumbers(
        who, fmu, float(phi.max()), _rms(norm), float(norm.max()), _rms(lon), _rms(lat), float(np.abs(lat).max())
    )


COLUMNS = (
    ("vehicle", "vehicle", "{}"),
    ("fmu", "controller FMU", "{}"),
    ("max_drawbar_deg_after", "max abs drawbar angle after {after:g} s [deg]", "{:.2f}"),
    ("error_rms", "formation error RMS [m]", "{:.2f}"),
    ("error_max", "formation error max [m]", "{:.2f}"),
    ("longitudinal_rms", "longitudinal RMS [m]", "{:.2f}"),
    ("lateral_rms", "lateral RMS [m]", "{:.2f}"),
    ("lateral_max", "lateral max [m]", "{:.2f}"),
)


def table_rows(numbers: list[FollowerNumbers], after: float = TURN_TIME) -> list[list[str]]:
    head = [h.format(after=after) for _, h, _ in COLUMNS]
    rows = [head]
    for n in numbers:
        rows.append(
            [
                "-" if isinstance(getattr(n, k), float) and math.isnan(getattr(n, k)) else f.format(getattr(n, k))
                for k, _, f in COLUMNS
            ]
        )
    return rows


def markdown(rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(rows[0]) + " |", "|" + "---|" * len(rows[0])]
    lines += ["| " + " | ".join(r) + " |" for r in rows[1:]]
    return "\n".join(lines) + "\n"


def plot(
    col: dict,
    leader: str,
    followers: list[tuple[str, str]],
    D_long: float,
    D_lat: float,
    path: Path,
    after: float = TURN_TIME,
) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .plots import save_tight

    t = col["time"]
    fig, axes = plt.subplots(3, 1, figsize=(10, 11))
    ax = axes[0]
    ax.plot(col[f"{leader}.body.x"], col[f"{leader}.body.y"], "k-", label=f"{leader}")
    for k, (f, fmu) in enumerate(followers):
        ax.plot(col[f"{f}.body.x"], col[f"{f}.body.y"], ("-", "--", ":")[k % 3], label=f"{f} ({fmu})")
    ax.set_xlabel("X [m]")
    ax.set_ylabel("Y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title("Paths")
    ax.legend()
    ax = axes[1]
    ax.plot(t, np.degrees(col[f"{leader}.body.drawbar_angle"]), "k-", lw=1, label=leader)
    for k, (f, fmu) in enumerate(followers):
        ax.plot(t, np.degrees(col[f"{f}.body.drawbar_angle"]), ("-", "--", ":")[k % 3], label=f"{f} ({fmu})")
    ax.axvline(after, color="0.6", lw=0.8)
    ax.set_ylabel("drawbar angle [deg]")
    ax.set_title("Drawbar angles (the leader's turn starts at the grey line)")
    ax.legend()
    ax = axes[2]
    for k, (f, _) in enumerate(followers):
        lon, lat = formation_error(col, leader, f, D_long, D_lat)
        (line,) = ax.plot(t, np.hypot(lon, lat), ("-", "--", ":")[k % 3], label=f"{f}: |error|")
        ax.plot(t, lat, ("-", "--", ":")[k % 3], lw=0.8, color=line.get_color(), alpha=0.6, label=f"{f}: lateral")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("formation error [m]")
    ax.set_title(f"Distance to the rectangular slot {D_long:g} m behind, {D_lat:g} m beside the leader (leader frame)")
    ax.legend()
    for a in axes:
        a.grid(True, alpha=0.3)
    return save_tight(fig, path)


def compare_followers(
    scenario_path=DEFAULT_SCENARIO,
    out="results/compare_followers",
    *,
    stop=None,
    step=None,
    progress=None,
    after: float = TURN_TIME,
    overrides=None,
    fmu_dir=None,
):
    """Run the comparison scenario and write results.csv, followers.png, followers.csv and followers.md.

    Returns (numbers, paths): one FollowerNumbers per vehicle (the leader first), and the files written.
    """
    from orchestrator.api import run_scenario, vehicle_specs
    from orchestrator.plots import read_results
    from orchestrator.scenario import load_scenario

    scenario = load_scenario(scenario_path, overrides=overrides)
    followers = [v for v in scenario.vehicles if v.controller == "follower"]
    if not followers:
        raise ScenarioError(f"{scenario.path}: the comparison needs followers ([vehicles.<v>] controller = 'follower')")
    leaders = {str(v.leader) for v in followers}  # a follower has a leader (load_scenario checks it)
    if len(leaders) != 1:
        raise ScenarioError(
            f"{scenario.path}: the comparison needs every follower behind one leader, got {sorted(leaders)}"
        )
    leader = leaders.pop()
    params = {s.name: s.params for s in vehicle_specs(scenario)}
    out = Path(out)
    run_scenario(scenario_path, out=out, stop=stop, step=step, progress=progress, overrides=overrides, fmu_dir=fmu_dir)
    col = read_results(out / "results.csv")
    numbers = [
        measure(col, leader, None, scenario.vehicle(leader).fmus.get("controller", "leader_driver"), 0.0, 0.0, after)
    ]
    labelled = []
    for v in followers:
        c = params[v.name]["control"]
        fmu = v.fmus.get("controller", "follower")
        labelled.append((v.name, fmu))
        numbers.append(measure(col, leader, v.name, fmu, float(c["D_long"]), float(c["D_lat"]), after))
    c0 = params[followers[0].name]["control"]
    figure = plot(col, leader, labelled, float(c0["D_long"]), float(c0["D_lat"]), out / "followers.png", after)
    rows = table_rows(numbers, after)
    with open(out / "followers.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow([k for k, _, _ in COLUMNS])
        for n in numbers:
            w.writerow([getattr(n, k) for k, _, _ in COLUMNS])
    md = out / "followers.md"
    md.write_text(markdown(rows))
    return numbers, [out / "results.csv", figure, out / "followers.csv", md]
