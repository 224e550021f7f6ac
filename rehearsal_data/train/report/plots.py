"""The report's learning curves: one PNG per env (see :mod:`rehearsal_data.train.report`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from rehearsal_data.train.bench import BenchGrid, _safe
from rehearsal_data.train.report.tables import run_curves
from rehearsal_data.train.stats import bootstrap_ci

__all__ = ["config_colours", "plot_curves"]


def config_colours(n: int) -> list[tuple[float, float, float]]:
    """A colour per config: tab10's for up to 10, tab20's for up to 20, then they repeat."""
    from matplotlib import colormaps

    cmap = colormaps["tab10" if n <= 10 else "tab20"]  # lists of cmap.N colours
    rgb = [cmap(i) for i in range(cmap.N)]
    return [(float(r), float(g), float(b)) for r, g, b, _ in (rgb[i % len(rgb)] for i in range(n))]


def plot_curves(
    grid: BenchGrid,
    rows: list[dict[str, Any]],
    folder: Path,
    finished: set[tuple[str, str, int]] | None = None,
) -> list[Path]:
    """One PNG per env: return against real steps, mean over seeds with a 95% CI band.

    Args:
        grid: the sweep's grid.
        rows: :func:`load_results` rows.
        folder: where the PNGs go.
        finished: the (env, config, seed) runs that spent their whole budget; a legend
            entry counts the others apart ("3 seeds, 1 unfinished"). Default: all finished.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curves = run_curves(rows)
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    many = len(grid.configs) > 10
    colours = config_colours(len(grid.configs))
    band_alpha = 0.2 if len(grid.configs) <= 4 else 0.08  # many bands: fade them
    for env in grid.envs:
        fig, ax = plt.subplots(figsize=(9 if many else 7, 4.2))
        xs = np.linspace(0, env.real_budget, 41)
        for n, config in enumerate(grid.configs):
            keys = [(env.env_id, config, s) for s in grid.seeds_of(config)]
            keys = [k for k in keys if k in curves]
            if not keys:
                continue
            seeds = [curves[k] for k in keys]
            unfinished = 0 if finished is None else sum(k not in finished for k in keys)
            # Each seed's curve as a step function: its last evaluation at or before x.
            grid_vals = np.full((len(seeds), xs.size), np.nan)
            for i, pts in enumerate(seeds):
                steps = np.array([p[0] for p in pts])
                vals = np.array([p[1] for p in pts])
                idx = np.searchsorted(steps, xs, side="right") - 1
                ok = (idx >= 0) & (xs <= steps[-1])
                grid_vals[i, ok] = vals[idx[ok]]
            means, lows, highs = [], [], []
            for col in grid_vals.T:  # no seed has reached the x past the last evaluation
                col = col[np.isfinite(col)]
                means.append(float(col.mean()) if col.size else np.nan)
                lo, hi = bootstrap_ci(col, resamples=2000)
                lows.append(lo)
                highs.append(hi)
            colour = colours[n]
            label = f"{config} ({len(seeds)} seeds" + (
                f", {unfinished} unfinished)" if unfinished else ")"
            )
            ax.plot(xs, means, color=colour, label=label)
            ax.fill_between(xs, lows, highs, color=colour, alpha=band_alpha, linewidth=0)
        if env.plateau is not None:
            ax.axhline(
                env.plateau,
                color="grey",
                linestyle="--",
                linewidth=1,
                label=f"plateau {env.plateau:g}",
            )
        ax.set_xlabel("real steps")
        ax.set_ylabel("evaluation return (deterministic)")
        ax.set_title(f"{grid.name}: {env.env_id}")
        if many:  # beside the axes, not over the curves
            ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
        else:
            ax.legend(fontsize=8)
        fig.tight_layout()
        path = folder / f"{_safe(env.env_id)}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written
