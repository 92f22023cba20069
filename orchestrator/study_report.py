"""The step study's output: its table (Markdown, CSV, JSON) and its figures."""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path

import numpy as np

from .study import BASELINE, SIGNAL_KEYS, SIGNALS, CaseResult, CombinedCase, StudyResult

# ------------------------------------------------------------------------------------------------------
# output


def _fmt(x: float, digits: int = 3) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return ""
    return f"{x:.{digits}g}"


def table_rows(result: StudyResult) -> list[list[str]]:
    """The study table: one row per (algorithm, step); with several scenarios one per scenario too, the
    scenario in the first column."""
    head = [
        "algorithm",
        "step_s",
        "status",
        "failed_at_s",
        "wall_s",
        "cpu_s",
        "real_time_factor",
        "cpu_vs_reference",
        "evaluations_per_step",
        "budget_ratio",
    ]
    for key in SIGNAL_KEYS:
        head += [f"{key}_max", f"{key}_rms"]
    if not result.parts:
        return [head, *_case_rows(result)]
    return [["scenario", *head]] + [[part.scenario, *row] for part in result.parts for row in _case_rows(part)]


def _case_rows(result: StudyResult) -> list[list[str]]:
    rows = []
    for a in result.algorithms:
        for h in result.steps:
            c = result.case(a, h)
            if c is None:
                continue
            row = [
                a,
                repr(h),
                c.status,
                "" if c.failed_at is None else repr(c.failed_at),
                _fmt(c.wall_time, 4),
                _fmt(c.cpu_time, 4),
                _fmt(c.real_time_factor, 4),
                _fmt(c.cpu_time / result.reference_cpu_time, 4) if c.status == "ok" else "",
                _fmt(c.evaluations_per_step, 3),
                _fmt(c.budget_ratio(result.budget), 4),
            ]
            for key in SIGNAL_KEYS:
                row += [_fmt(c.error(key, "max"), 4), _fmt(c.error(key, "rms"), 4)]
            rows.append(row)
    return rows


def markdown(result: StudyResult) -> str:
    """study.md: the recommendation, per algorithm its limits, per case its errors; with several
    scenarios the combined verdict, the cases side by side, then each scenario's own tables."""
    if result.parts:
        return _markdown_several(result)
    lines = [
        f"# Step study: {Path(result.scenario).name}, 0-{result.stop:g} s",
        "",
        f"Reference: monolithic Radau (rtol 1e-7), {result.reference_wall_time:.1f} s wall, "
        f"{result.reference_cpu_time:.1f} s CPU. Machine: {result.machine}.",
        "",
        "Budget: " + ", ".join(lim.label for lim in result.budget) + ".",
        "",
    ]
    if result.recommendation:
        r = result.recommendation
        lines += [
            f"**Recommended: {r['algorithm']} at h = {r['step'] * 1e3:g} ms** ({r['cpu_time']:.1f} s CPU, "
            f"{r['wall_time']:.1f} s wall, {r['real_time_factor']:.2f}x real time; worst error "
            f"{r['budget_ratio']:.2f} of its budget).",
            "",
        ]
    else:
        lines += ["**No step of any algorithm meets the budget.**", ""]
    lines += _limits_table(result) + _errors_tables(result)
    return "\n".join(lines) + "\n"


def _limits_table(result: StudyResult) -> list[str]:
    lines = [
        "| algorithm | largest step within budget | largest stable step | unstable from (fails at) |"
        + " observed order ("
        + ", ".join(SIGNAL_KEYS)
        + ") |",
        "|---|---|---|---|---|",
    ]
    for a in result.algorithms:
        lim = result.stability_limit[a]
        rec = result.recommended[a]
        unstable = (
            f"{lim['smallest_unstable'] * 1e3:g} ms (t = {lim['failed_at']:.2f} s)"
            if lim["smallest_unstable"] is not None
            else "none tried"
        )
        stable = f"{lim['largest_stable'] * 1e3:g} ms" if lim["largest_stable"] is not None else "none"
        orders = ", ".join(_fmt(result.orders[a][k], 2) or "-" for k in SIGNAL_KEYS)
        lines.append(f"| {a} | {f'{rec * 1e3:g} ms' if rec else 'none'} | {stable} | {unstable} | {orders} |")
    return lines


def _errors_tables(result: StudyResult) -> list[str]:
    lines = [
        "",
        "Errors against the reference (the budget's metric; bold: over budget), CPU and wall time of "
        "the run, real-time factor (wall), mean evaluations per iterated group step; `unstable` rows say "
        "where the coupling diverged:",
        "",
    ]
    metric_of = {lim.signal: lim.metric for lim in result.budget}
    head = ["algorithm", "h [ms]", "cpu [s]", "wall [s]", "x real time", "evals/step"] + [
        f"{k} {metric_of.get(k, 'max')} [{u}]" for k, _, u in SIGNALS
    ]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for a in result.algorithms:
        for h in result.steps:
            c = result.case(a, h)
            if c is None:
                continue
            if c.status != "ok":
                lines.append(f"| {a} | {h * 1e3:g} | unstable at t = {c.failed_at:.3f} s |" + " |" * (len(head) - 3))
                continue
            cells = [
                a,
                f"{h * 1e3:g}",
                f"{c.cpu_time:.1f}",
                f"{c.wall_time:.1f}",
                f"{c.real_time_factor:.2f}",
                _fmt(c.evaluations_per_step, 3),
            ]
            for k in SIGNAL_KEYS:
                m = metric_of.get(k, "max")
                e = c.error(k, m)
                limit = next((x for x in result.budget if x.signal == k), None)
                cell = f"{e:.2e}"
                if limit is not None and e > limit.value:
                    cell = f"**{cell}**"
                cells.append(cell)
            lines.append("| " + " | ".join(cells) + " |")
    comp = [a for a in result.algorithms if BASELINE.get(a) in result.algorithms]
    if comp:
        lines += [
            "",
            "Each coupling option against zero-order hold at the same step (worst error / budget, "
            "option vs its base; CPU time ratio option / base):",
            "",
            "| option | " + " | ".join(f"{h * 1e3:g} ms" for h in result.steps) + " |",
            "|---|" + "---|" * len(result.steps),
        ]
        for a in comp:
            cells = []
            for h in result.steps:
                c, b = result.case(a, h), result.case(BASELINE[a], h)
                if c is None or b is None:
                    cells.append("")
                    continue
                rc, rb = c.budget_ratio(result.budget), b.budget_ratio(result.budget)
                txt = (
                    f"{_fmt(rc, 2) if math.isfinite(rc) else 'unstable'} vs "
                    f"{_fmt(rb, 2) if math.isfinite(rb) else 'unstable'}"
                )
                if c.status == "ok" and b.status == "ok":
                    txt += f"; cpu x{c.cpu_time / b.cpu_time:.2f}"
                cells.append(txt)
            lines.append(f"| {a} vs {BASELINE[a]} | " + " | ".join(cells) + " |")
    return lines


def _markdown_several(result: StudyResult) -> str:
    names = [Path(p.scenario).name for p in result.parts]
    lines = [
        f"# Step study: {', '.join(names)}, 0-{result.stop:g} s",
        "",
        "Each scenario against its own monolithic reference (Radau, rtol 1e-7): "
        + "; ".join(
            f"`{p.scenario}` {p.reference_wall_time:.1f} s wall, {p.reference_cpu_time:.1f} s CPU" for p in result.parts
        )
        + f". Machine: {result.machine}.",
        "",
        "Budget: " + ", ".join(lim.label for lim in result.budget) + ".",
        "",
        "A case (algorithm, step) meets the budget only if it is stable and within budget on every scenario; "
        "its cost is its CPU time summed over the scenarios.",
        "",
    ]
    r = result.recommendation
    if r:
        each = ", ".join(f"{Path(s).name} {v:.2f}" for s, v in r["budget_ratios"].items())
        lines += [
            f"**Recommended: {r['algorithm']} at h = {r['step'] * 1e3:g} ms** ({r['cpu_time']:.1f} s CPU and "
            f"{r['wall_time']:.1f} s wall over the {len(names)} scenarios, {r['real_time_factor']:.2f}x real time; "
            f"worst error {r['budget_ratio']:.2f} of its budget: {each}).",
            "",
        ]
    else:
        lines += ["**No step of any algorithm meets the budget on every scenario.**", ""]
    lines += ["Over every scenario (observed order: the lowest of the scenarios'):", ""] + _limits_table(result)
    lines += [
        "",
        "The cases side by side: worst error / budget on each scenario (bold: over budget), and together "
        "(the worst of them; CPU and wall time summed):",
        "",
        "| algorithm | h [ms] | " + " | ".join(names) + " | every scenario | cpu [s] | wall [s] |",
        "|" + "---|" * (len(names) + 5),
    ]
    for c in result.combined:
        cells = []
        for part in result.parts:
            run = c.runs.get(part.scenario)
            if run is None:
                cells.append("not run")
            elif run.status != "ok":
                cells.append(f"unstable at t = {run.failed_at:.3f} s")
            else:
                ratio = _fmt(run.budget_ratio(result.budget), 3)
                cells.append(ratio if run.meets(result.budget) else f"**{ratio}**")
        verdict = "unstable" if c.status != "ok" else _fmt(c.budget_ratio(result.budget), 3)
        verdict = f"{verdict} ({'meets' if c.meets(result.budget) else 'misses'} the budget)"
        cost = [f"{c.cpu_time:.1f}", f"{c.wall_time:.1f}"] if c.status == "ok" else ["", ""]
        lines.append("| " + " | ".join([c.algorithm, f"{c.step * 1e3:g}", *cells, verdict, *cost]) + " |")
    for part in result.parts:
        lines += ["", f"## {part.scenario}", ""]
        lines += _limits_table(part) + _errors_tables(part)
    return "\n".join(lines) + "\n"


def write_study(result: StudyResult, out: str | Path) -> list[Path]:
    """study.csv, study.md, study.json, errors.png, wall_time.png into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    csv_path = out / "study.csv"
    with open(csv_path, "w", newline="") as fh:
        csv.writer(fh).writerows(table_rows(result))
    paths.append(csv_path)
    md = out / "study.md"
    md.write_text(markdown(result))
    paths.append(md)
    js = out / "study.json"
    from .run_metadata import environment, source_record

    sources = [source_record(path) for path in result.scenarios]
    run = {**environment(), "kind": "step study"}
    run.update(sources[0] if not result.parts else {"sources": sources})
    doc = {
        "run": run,
        "scenario": result.scenario,
        "scenarios": [
            {
                "path": src["source"],
                "sha256": src["source_sha256"],
                "bases": src["source_bases"],
                "reference_wall_time": part.reference_wall_time,
                "reference_cpu_time": part.reference_cpu_time,
                "reference_output_interval": part.reference_output_interval,
                "orders": part.orders,
                "stability_limit": part.stability_limit,
                "recommended": part.recommended,
                "recommendation": part.recommendation,
            }
            for src, part in zip(sources, result.parts or [result])
        ],
        "stop": result.stop,
        "steps": list(result.steps),
        "algorithms": list(result.algorithms),
        "budget": [asdict(b) for b in result.budget],
        "reference_wall_time": result.reference_wall_time,
        "reference_cpu_time": result.reference_cpu_time,
        "orders": result.orders,
        "stability_limit": result.stability_limit,
        "recommended": result.recommended,
        "recommendation": result.recommendation,
        "machine": result.machine,
        "cases": [asdict(c) for c in result.cases],
    }
    if result.parts:  # the verdict over every scenario, per case
        doc["combined"] = [
            {
                "algorithm": c.algorithm,
                "step": c.step,
                "status": c.status,
                "failed_at": c.failed_at,
                "meets_budget": c.meets(result.budget),
                "budget_ratio": c.budget_ratio(result.budget),
                "budget_ratios": c.ratios(result.budget),
                "cpu_time": c.cpu_time,
                "wall_time": c.wall_time,
                "real_time_factor": c.real_time_factor,
            }
            for c in result.combined
        ]
    js.write_text(json.dumps(doc, indent=1, default=lambda x: None))
    paths.append(js)
    paths += plot_study(result, out)
    return paths


def plot_study(result: StudyResult, out: Path) -> list[Path]:
    """errors.png (error against step per signal, and the CPU time) and wall_time.png (accuracy against
    cost); with several scenarios each one drawn in a line style of its own, and the combined cases (worst
    ratio against summed CPU time) in wall_time.png."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .plots import save_tight

    metric_of = {lim.signal: lim.metric for lim in result.budget}
    limit_of = {lim.signal: lim.value for lim in result.budget}
    markers = "osD^v<>"
    parts = result.parts or [result]
    styles = ("-", "--", ":", "-.")
    colors = {a: f"C{j}" for j, a in enumerate(result.algorithms)}

    def label(text: str, part: StudyResult) -> str:
        return f"{text} [{Path(part.scenario).stem}]" if result.parts else text

    fig, axes = plt.subplots(2, 4, figsize=(17, 8.5))
    axes = axes.ravel()
    hs = np.array(result.steps)
    for ax, (key, name, unit) in zip(axes, SIGNALS):
        metric = metric_of.get(key, "max")
        for i, part in enumerate(parts):
            for j, a in enumerate(result.algorithms):
                cases = [part.case(a, h) for h in result.steps]
                ok = [(c.step, c.error(key, metric)) for c in cases if c is not None and c.status == "ok"]
                bad = [c.step for c in cases if c is not None and c.status != "ok"]
                if ok:
                    ax.loglog(
                        [p[0] * 1e3 for p in ok],
                        [p[1] for p in ok],
                        marker=markers[j % len(markers)],
                        ls=styles[i % len(styles)],
                        color=colors[a],
                        label=label(f"{a} (order {_fmt(part.orders[a][key], 2) or '-'})", part),
                    )
                if bad:
                    ax.scatter(
                        [h * 1e3 for h in bad],
                        [0.92 - 0.04 * i] * len(bad),
                        marker="x",
                        color=colors[a],
                        transform=ax.get_xaxis_transform(),
                        zorder=5,
                    )
        if key in limit_of:
            ax.axhline(limit_of[key], color="k", ls="--", lw=1)
        ax.plot(hs * 1e3, 0.8 * ax.get_ylim()[1] * hs / hs.max(), color="0.7", lw=0.8, ls=":")
        ax.set_title(f"{name} ({metric}) [{unit}]", fontsize=10)
        ax.set_xlabel("step h [ms]")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=6.5)
    ax = axes[-1]
    for i, part in enumerate(parts):
        for j, a in enumerate(result.algorithms):
            ran = [(h, part.case(a, h)) for h in result.steps]
            ok = [(h, c.cpu_time) for h, c in ran if c is not None and c.status == "ok"]
            if ok:
                ax.loglog(
                    [h * 1e3 for h, _ in ok],
                    [w for _, w in ok],
                    marker=markers[j % len(markers)],
                    ls=styles[i % len(styles)],
                    color=colors[a],
                    label=label(a, part),
                )
        ax.axhline(
            part.reference_cpu_time,
            color="k",
            ls=styles[i % len(styles)],
            lw=1,
            label=label("monolithic reference", part),
        )
    ax.axhline(result.stop, color="r", ls=":", lw=1, label="real time")
    ax.set_title("CPU time of the run [s]", fontsize=10)
    ax.set_xlabel("step h [ms]")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=6.5)
    names = ", ".join(Path(p.scenario).name for p in parts)
    fig.suptitle(
        f"Co-simulation against the monolithic reference: {names}, 0-{result.stop:g} s "
        f"(x: unstable; dashed: budget; dotted: first order)",
        fontsize=11,
    )
    errors = save_tight(fig, out / "errors.png", dpi=110)

    fig, ax = plt.subplots(figsize=(7, 5))
    for i, part in enumerate(parts):
        for j, a in enumerate(result.algorithms):
            pts = [c for c in (part.case(a, h) for h in result.steps) if c is not None and c.status == "ok"]
            _cost_line(ax, pts, result, markers[j % len(markers)], styles[i % len(styles)], colors[a], label(a, part))
    if result.parts:
        for j, a in enumerate(result.algorithms):
            together = [c for c in result.combined if c.algorithm == a and c.status == "ok"]
            _cost_line(ax, together, result, markers[j % len(markers)], "-", colors[a], f"{a} [every scenario]", lw=2.5)
    ax.axhline(1.0, color="k", ls="--", lw=1, label="budget")
    for part in parts:
        ax.axvline(part.reference_cpu_time, color="0.5", ls=":", lw=1, label=label("reference", part))
    ax.set_xlabel("CPU time of the run [s]" + (" (every scenario: summed)" if result.parts else ""))
    ax.set_ylabel("worst error / budget")
    ax.set_title("Accuracy against cost (labels: step in ms)", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    return [errors, save_tight(fig, out / "wall_time.png", dpi=110)]


def _cost_line(
    ax,
    cases: Sequence[CaseResult | CombinedCase],
    result: StudyResult,
    marker: str,
    ls: str,
    color: str,
    label: str,
    lw: float = 1.5,
) -> None:
    """One algorithm's runs as worst error / budget against CPU time, each point labelled with its step."""
    if not cases:
        return
    ratios = [c.budget_ratio(result.budget) for c in cases]
    ax.loglog([c.cpu_time for c in cases], ratios, marker=marker, ls=ls, color=color, lw=lw, label=label)
    for c, r in zip(cases, ratios):
        ax.annotate(f"{c.step * 1e3:g}", (c.cpu_time, r), fontsize=6)
