"""Plots of a sweep's results table (``traverse plot-sweep``): a metric against one axis, a heat map over two.

Cases whose status is not ``ok`` have no metric value; they are drawn as red crosses at their axis values,
so a hole in the picture is never mistaken for a small number. Axes beyond the plotted ones are reduced by
their maximum (the worst case, for the stability and error metrics the study sweeps are about), and the
plot says so.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .plots import hold_still, still_limits
from .sweep import RESERVED_COLUMNS, STATUS_OK, SweepError, read_meta, read_results

# A metric is in any unit: held still only where its cases differ by round-off, never where a small metric
# (an error of 1e-4 m) really varies
_ROUND_OFF = {"unit": 0.0, "within": 1e-9}


def _columns(df, meta):
    axes = [a for a in meta.get("axes", []) if a in df.columns]
    metrics = [m["name"] for m in meta.get("metrics", []) if m["name"] in df.columns]
    if not metrics:  # no sweep.json: every numeric column that is neither bookkeeping nor an axis
        metrics = [c for c in df.columns if c not in RESERVED_COLUMNS and c not in axes and df[c].dtype.kind in "fib"]
    return axes, metrics


def _numeric(series):
    return series.map(lambda v: float(v) if isinstance(v, (bool, np.bool_)) else v).astype(float)


def plot_sweep(
    results, *, metric: str | None = None, x: str | None = None, y: str | None = None, out: str | Path | None = None
) -> list[Path]:
    """Plot ``metric`` of a results table against axis ``x`` (and ``y``: a heat map); returns the PNG paths.

    Defaults come from ``sweep.json`` beside the table: the first metric, the first axis and, when the
    sweep has two or more axes and ``x`` is not given, the second as ``y``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    results = Path(results)
    df = read_results(results)
    meta = read_meta(results)
    axes, metrics = _columns(df, meta)
    metric = metric or (metrics[0] if metrics else None)
    if metric is None or metric not in df.columns:
        raise SweepError(f"{results}: no metric column {metric!r}; metrics are {metrics}")
    if x is None:
        if not axes:
            raise SweepError(f"{results}: no axis to plot against; give --x (columns: {list(df.columns)})")
        x = axes[0]
        if y is None and len(axes) > 1:
            y = axes[1]
    for name in (x, y):
        if name is not None and name not in df.columns:
            raise SweepError(f"{results}: no column {name!r}; axes are {axes}")
    others = [a for a in axes if a not in (x, y) and df[a].nunique(dropna=True) > 1]
    ok = df["status"] == STATUS_OK
    bad = df[~ok]
    good = df[ok].copy()
    good[metric] = _numeric(good[metric])
    title = f"{meta.get('name', results.parent.name)}: {metric}"
    if others:
        title += f" (max over {', '.join(others)})"
    fig, ax = plt.subplots(figsize=(7.5, 5.2), constrained_layout=True)
    if y is None:
        line = good.groupby(x, sort=True)[metric].max()
        ax.plot(line.index, line.values, "o-", label=metric)
        if len(bad):
            lo = np.nanmin(line.values) if len(line) else 0.0
            ax.plot(
                bad[x],
                np.full(len(bad), lo),
                "x",
                color="red",
                ms=10,
                mew=2,
                label=f"not ok ({len(bad)}): " + ", ".join(sorted(bad["status"].unique())),
            )
        ax.set_xlabel(x)
        ax.set_ylabel(metric)
        ax.grid(alpha=0.3)
        ax.legend()
        hold_still(ax, **_ROUND_OFF)  # a metric the same in every case but for round-off: flat, not its noise
    else:
        known = good[metric].to_numpy(dtype=float)
        known = known[np.isfinite(known)]
        still = still_limits(known.min(), known.max(), **_ROUND_OFF) if known.size else None
        grid = good.groupby([y, x])[metric].max().unstack(x)
        xs = sorted(df[x].dropna().unique())
        ys = sorted(df[y].dropna().unique())
        grid = grid.reindex(index=ys, columns=xs)
        regular = len(xs) * len(ys) <= 2 * len(df)  # a grid sweep, not scattered random samples
        if regular:
            values = grid.to_numpy(dtype=float)
            im: Any = ax.imshow(values, origin="lower", aspect="auto", cmap="viridis")
            ax.set_xticks(range(len(xs)), [f"{v:g}" if isinstance(v, float) else str(v) for v in xs])
            ax.set_yticks(range(len(ys)), [f"{v:g}" if isinstance(v, float) else str(v) for v in ys])
            finite = values[np.isfinite(values)]
            mid = (finite.min() + finite.max()) / 2 if finite.size else 0.0
            for i in range(len(ys)):
                for j in range(len(xs)):
                    v = values[i, j]
                    if np.isfinite(v):
                        ax.text(
                            j,
                            i,
                            f"{v:.3g}",
                            ha="center",
                            va="center",
                            fontsize=8,
                            # on a still map every cell is the colour map's middle: one text colour
                            color="white" if still is not None or v <= mid else "black",
                        )
            pos_x = {v: j for j, v in enumerate(xs)}
            pos_y = {v: i for i, v in enumerate(ys)}
            cells = [(pos_x[u], pos_y[v]) for u, v in zip(bad[x], bad[y]) if u in pos_x and v in pos_y]
            bx, by = [c[0] for c in cells], [c[1] for c in cells]
        else:
            im = ax.scatter(good[x], good[y], c=good[metric], cmap="viridis", s=60)
            bx, by = list(bad[x]), list(bad[y])
        if len(bad):
            ax.plot(
                bx,
                by,
                "x",
                color="red",
                ms=12,
                mew=2.5,
                linestyle="none",
                label=f"not ok ({len(bad)}): " + ", ".join(sorted(bad["status"].unique())),
            )
            ax.legend(loc="upper right", fontsize=8)
        if still is not None:  # nor does its round-off spread over the whole colour map
            im.set_clim(*still)
        fig.colorbar(im, ax=ax, label=metric)
        ax.set_xlabel(x)
        ax.set_ylabel(y)
    ax.set_title(title, fontsize=10)
    path = Path(out) if out is not None else (results if results.is_dir() else results.parent) / f"{metric}.png"
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return [path]
