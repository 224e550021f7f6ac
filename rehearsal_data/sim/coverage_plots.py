"""Coverage you can look at: the histograms of ``inspect --plot`` and the state-space map
of ``inspect --map`` (matplotlib's Agg backend, PNG).

``plot_coverage`` — five panels:

1. transitions per cell;
2. for ``Discrete`` actions, distinct actions per cell; for ``Box`` actions the **action
   gap** per cell (:func:`~rehearsal_data.sim.cell_geometry.action_gap`: how far, in
   scaled action units, an evenly spread proposed action lies from the nearest stored
   one) — continuous actions are all distinct, so their count would repeat panel 1;
3. the share of cells with at least n distinct actions;
4. the cell radius (largest distance of a member from the cell's centre, scaled units);
5. per-dimension coverage: each observation dimension's data (min–max line, 5–95 %
   box, median tick) placed within the space's bounds, or within the data's own range for
   an unbounded dimension (marked "unbounded").

``plot_state_map`` — the cells' centres (in the scaled space) projected to two
dimensions by a PCA fitted on the stored scaled observations (scikit-learn), in two
panels: coloured by transitions per cell, and by distinct actions per cell (``Discrete``)
or the action gap (``Box``); ``visited`` states (e.g. a run's real states) are drawn
over both.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from rehearsal_data.sim.cell_geometry import action_gap, cell_geometry
from rehearsal_data.sim.coverage import cell_coverage, coverage_report
from rehearsal_data.sim.tables import SimTables

__all__ = ["plot_coverage", "plot_state_map", "project_2d"]

#: Rows the map's PCA is fitted on at most (a seeded subsample beyond).
PCA_ROWS = 50_000


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    _pyplot().close(fig)
    return path


def plot_coverage(tables: SimTables, path: Path, title: str | None = None) -> Path:
    """Save the coverage histograms and per-dimension coverage as a PNG."""
    plt = _pyplot()
    cov = cell_coverage(tables)
    occupied = cov.transitions > 0
    report = coverage_report(tables)
    fig = plt.figure(figsize=(14, 8))
    grid = fig.add_gridspec(2, 3)
    ax = fig.add_subplot(grid[0, 0])
    ax.hist(cov.transitions[occupied], bins=_int_bins(cov.transitions[occupied]), color="#4c72b0")
    ax.set(title="transitions per cell", xlabel="transitions", ylabel="cells")
    ax = fig.add_subplot(grid[0, 1])
    gap = action_gap(tables)
    if gap is None:
        values = cov.distinct_actions[occupied]
        ax.hist(values, bins=_int_bins(values), color="#55a868")
        ax.set(title="distinct actions per cell", xlabel="distinct actions", ylabel="cells")
    else:
        ax.hist(gap[occupied], bins=40, color="#55a868")
        ax.set(
            title="action gap per cell: proposed action to nearest stored",
            xlabel="mean distance (scaled action units)",
            ylabel="cells",
        )
    ax = fig.add_subplot(grid[0, 2])
    shares = report["coverage"]["cells_with_at_least"]
    ax.bar(list(shares), [100 * v for v in shares.values()], color="#c44e52")
    ax.set(
        title="cells with at least n distinct actions",
        xlabel="n",
        ylabel="% of cells",
        ylim=(0, 100),
    )
    ax = fig.add_subplot(grid[1, 0])
    ax.hist(cov.radius[occupied], bins=40, color="#8172b2")
    ax.set(title="cell radius (scaled observation units)", xlabel="radius", ylabel="cells")
    _plot_dimensions(fig.add_subplot(grid[1, 1:]), report["coverage"]["dimensions"])
    fig.suptitle(
        title
        or f"coverage of artifact {tables.artifact_id[:12]}: {tables.n_cells} cells, {tables.n_rows} transitions"
    )
    fig.tight_layout()
    return _save(fig, path)


def _plot_dimensions(ax: Any, dims: list[dict[str, Any]]) -> None:
    """Each dimension's data within [0, 1] = the space's [low, high] (or the data's range)."""
    labels = []
    for d in dims:
        bounded = d["low"] is not None and d["high"] is not None and d["high"] > d["low"]
        lo, hi = (d["low"], d["high"]) if bounded else (d["min"], d["max"])
        span = (hi - lo) or 1.0

        def at(v: float, lo: float = lo, span: float = span) -> float:
            return (v - lo) / span

        y = d["dim"]
        ax.plot([at(d["min"]), at(d["max"])], [y, y], color="#4c72b0", lw=1)
        ax.barh(
            y,
            at(d["q95"]) - at(d["q05"]),
            left=at(d["q05"]),
            height=0.5,
            color="#4c72b0",
            alpha=0.5,
        )
        ax.plot([at(d["q50"])] * 2, [y - 0.3, y + 0.3], color="black", lw=1.5)
        labels.append(f"obs[{y}]" + ("" if bounded else " (unbounded)"))
    ax.set_yticks(range(len(dims)), labels)
    ax.invert_yaxis()
    ax.axvline(0, color="grey", lw=0.5)
    ax.axvline(1, color="grey", lw=0.5)
    ax.set(
        title="per-dimension coverage: min-max, 5-95 %, median",
        xlabel="position in the space's range (0 = low, 1 = high; unbounded: the data's range)",
    )


def project_2d(
    tables: SimTables, *points: np.ndarray, seed: int = 0
) -> tuple[list[np.ndarray], np.ndarray]:
    """PCA of the stored scaled observations; each of ``points`` (m, obs_dim) scaled,
    projected to (m, 2). Returns (projections, explained variance ratios (2,)).

    One observation dimension gives one component; its second coordinate is 0.
    """
    from sklearn.decomposition import PCA

    data = tables.scaled_obs
    if len(data) > PCA_ROWS:
        data = data[np.random.default_rng(seed).choice(len(data), PCA_ROWS, replace=False)]
    n = min(2, data.shape[1])
    pca = PCA(n_components=n, random_state=seed).fit(data)
    out = []
    for p in points:
        proj = pca.transform(p) if len(p) else np.zeros((0, n))
        out.append(np.pad(proj, ((0, 0), (0, 2 - n))))
    ratio = np.pad(pca.explained_variance_ratio_, (0, 2 - n))
    return out, ratio


def plot_state_map(
    tables: SimTables,
    path: Path,
    visited: np.ndarray | None = None,
    visited_label: str = "visited states",
    title: str | None = None,
) -> Path:
    """Save the state-space map: cell centres in 2-D, coloured two ways, ``visited`` over them.

    Args:
        tables: the artifact's tables.
        path: the PNG to write.
        visited: (m, obs_dim) raw observations to overlay (scaled and projected like the
            centres), or None.
        visited_label: their legend entry.
    """
    from matplotlib.colors import LogNorm

    plt = _pyplot()
    cov = cell_coverage(tables)
    occupied = cov.transitions > 0
    centres = cell_geometry(tables).centre_scaled[occupied]
    scaled_visited = (
        tables.scale_obs(visited) if visited is not None else np.zeros((0, tables.obs_dim))
    )
    (xy, vxy), ratio = project_2d(tables, centres, scaled_visited)
    gap = action_gap(tables)
    second = (
        ("distinct actions per cell", cov.distinct_actions[occupied], True)
        if gap is None
        else ("action gap per cell (scaled action units)", gap[occupied], False)
    )
    fig, axes = plt.subplots(1, 2, figsize=(14, 6), sharex=True, sharey=True)
    panels = (("transitions per cell", cov.transitions[occupied], True), second)
    for ax, (label, values, log) in zip(axes, panels, strict=True):
        norm = LogNorm(vmin=max(1, values.min()), vmax=max(2, values.max())) if log else None
        points = ax.scatter(xy[:, 0], xy[:, 1], c=values, s=18, cmap="viridis", norm=norm)
        fig.colorbar(points, ax=ax, label=label)
        if len(vxy):
            ax.scatter(vxy[:, 0], vxy[:, 1], s=3, c="#d62728", alpha=0.35, label=visited_label)
            ax.legend(loc="upper right", fontsize=8)
        ax.set(
            title=label,
            xlabel=f"PC1 ({100 * ratio[0]:.0f}% of variance)",
            ylabel=f"PC2 ({100 * ratio[1]:.0f}% of variance)",
        )
    fig.suptitle(
        title
        or f"cells of artifact {tables.artifact_id[:12]}: {int(occupied.sum())} occupied of {tables.n_cells}, "
        "centres in the scaled space projected by PCA"
    )
    fig.tight_layout()
    return _save(fig, path)


def _int_bins(values: np.ndarray) -> np.ndarray | int:
    if values.size == 0:
        return 1
    hi = int(values.max())
    if hi <= 60:
        return np.arange(0.5, hi + 1.5)
    return 50
