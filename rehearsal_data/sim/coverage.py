"""Where the simulator knows something: per-cell coverage of an artifact.

For every cell: how many stored transitions start there, how many distinct actions they
took (what the lookup can choose between), the share that terminate, how many lead into
a dead end (a cell with no outgoing transition), the mean reward and the cell's radius.
The summary gives the share of cells with at least 1, 2, 3, 4 distinct actions (the
numbers the paper printed and never plotted).

Example::

    from rehearsal_data.sim.coverage import coverage_report
    report = coverage_report(tables)
    report["coverage"]["cells_with_at_least"]["2"]   # share of cells with >= 2 actions
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rehearsal_data.sim.tables import SimTables

__all__ = [
    "CellCoverage",
    "cell_coverage",
    "coverage_report",
    "inspect_report",
    "plot_coverage",
    "write_per_cell_csv",
]


@dataclass(frozen=True)
class CellCoverage:
    """Per-cell statistics; every array has shape (n_cells,).

    Attributes:
        transitions: int64 stored transitions whose ``obs`` lies in the cell.
        distinct_actions: int64 distinct stored actions among them (exact equality).
        terminal_share: float64 share of them that terminate (NaN for an empty cell).
        dead_ends: int64 how many of them (non-terminal) lead into a cell with no
            outgoing transition.
        mean_reward: float64 (NaN for an empty cell).
        radius: float64 the largest distance of the cell's scaled observations from
            their mean (0 for a cell of one, NaN for an empty cell).
        reached: bool the cell is the next cell of some stored transition.
    """

    transitions: np.ndarray
    distinct_actions: np.ndarray
    terminal_share: np.ndarray
    dead_ends: np.ndarray
    mean_reward: np.ndarray
    radius: np.ndarray
    reached: np.ndarray


class _ObsScaler:
    # The artifact module's coverage function wants a scaler with transform_obs.
    def __init__(self, tables: SimTables) -> None:
        self.transform_obs = tables.scale_obs


def cell_coverage(tables: SimTables) -> CellCoverage:
    """Per-cell coverage: the artifact's own arrays (computed by the compiler), else computed.

    Cached on the tables, so an env and its uncertainty signal share one copy.
    """
    cached = getattr(tables, "_cell_coverage", None)
    if isinstance(cached, CellCoverage):
        return cached
    t = tables
    arrays = t.coverage
    if arrays is None:  # hand-made tables: the compiler's own computation
        from rehearsal_data.sim.artifact import cell_coverage as compute

        columns = {
            "obs": t.obs,
            "action": t.action,
            "reward": t.reward,
            "terminated": t.terminated,
            "truncated": np.zeros(t.n_rows, dtype=bool),
            "cell": t.cell,
            "next_cell": t.next_cell,
        }
        arrays = compute(columns, t.cell_offsets, _ObsScaler(t))
    counts = np.asarray(arrays["transitions"], dtype=np.int64)
    with np.errstate(invalid="ignore", divide="ignore"):
        terminal_share = np.asarray(arrays["terminals"], dtype=np.float64) / np.where(
            counts > 0, counts, np.nan
        )
    reached = np.zeros(t.n_cells, dtype=bool)
    reached[t.next_cell[(t.next_cell >= 0) & (t.next_cell < t.n_cells)]] = True
    cov = CellCoverage(
        transitions=counts,
        distinct_actions=np.asarray(arrays["distinct_actions"], dtype=np.int64),
        terminal_share=terminal_share,
        dead_ends=np.asarray(arrays["dead_ends"], dtype=np.int64),
        mean_reward=np.asarray(arrays["mean_reward"], dtype=np.float64),
        radius=np.asarray(arrays["radius"], dtype=np.float64),
        reached=reached,
    )
    tables._cell_coverage = cov  # type: ignore[attr-defined]
    return cov


def coverage_report(tables: SimTables) -> dict[str, Any]:
    """The summary ``rehearsal inspect --json`` prints.

    Returns:
        ``{"artifact_id", "cells", "transitions", "coverage": {...}}``; ``coverage`` holds
        ``cells_with_at_least`` (``"1"``…``"4"`` → share of cells with at least that many
        distinct actions, over all cells), ``empty_cells``, ``dead_end_cells`` (cells
        reached by a transition but with none leaving), ``dead_end_transitions``,
        ``terminal_transitions``, ``terminal_cells`` (cells with a terminating transition),
        and distribution figures of transitions, distinct actions and radius per cell.
    """
    cov = cell_coverage(tables)
    n_cells = tables.n_cells
    occupied = cov.transitions > 0
    at_least = {str(m): float(np.mean(cov.distinct_actions >= m)) for m in (1, 2, 3, 4)}
    return {
        "artifact_id": tables.artifact_id,
        "cells": int(n_cells),
        "transitions": int(tables.n_rows),
        "coverage": {
            "cells_with_at_least": at_least,
            "empty_cells": int((~occupied).sum()),
            "dead_end_cells": int((~occupied & cov.reached).sum()),
            "dead_end_transitions": int(cov.dead_ends.sum()),
            "terminal_transitions": int(tables.terminated.sum()),
            "terminal_cells": int((np.nan_to_num(cov.terminal_share) > 0).sum()),
            "transitions_per_cell": _describe(cov.transitions[occupied]),
            "distinct_actions_per_cell": _describe(cov.distinct_actions[occupied]),
            "radius": _describe(cov.radius[occupied]),
            "mean_reward": float(tables.reward.mean()),
        },
    }


def _describe(values: np.ndarray) -> dict[str, float]:
    values = np.asarray(values, dtype=np.float64)
    if values.size == 0:
        return {
            "mean": float("nan"),
            "min": float("nan"),
            "median": float("nan"),
            "max": float("nan"),
        }
    return {
        "mean": float(values.mean()),
        "min": float(values.min()),
        "median": float(np.median(values)),
        "max": float(values.max()),
    }


def inspect_report(
    tables: SimTables, path: str | Path, per_cell: Path | None = None, plot: Path | None = None
) -> dict[str, Any]:
    """The public JSON object of ``rehearsal inspect``: :func:`coverage_report` with the
    artifact's ``path``, after writing the per-cell CSV and the plot if asked.

    Args:
        tables: the artifact's tables; ``path`` the directory they came from.
        per_cell: write :func:`write_per_cell_csv` here (then ``per_cell`` in the report).
        plot: save :func:`plot_coverage` here (then ``plot`` in the report).
    """
    report = coverage_report(tables)
    report["path"] = str(path)
    if per_cell is not None:
        write_per_cell_csv(tables, per_cell)
        report["per_cell"] = str(per_cell)
    if plot is not None:
        plot_coverage(tables, plot)
        report["plot"] = str(plot)
    return report


def write_per_cell_csv(tables: SimTables, path: Path) -> int:
    """Write one row per cell to ``path``; returns the number of rows written."""
    cov = cell_coverage(tables)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        out = csv.writer(fh)
        out.writerow(
            [
                "cell",
                "transitions",
                "distinct_actions",
                "terminal_share",
                "dead_ends",
                "mean_reward",
                "radius",
            ]
        )
        for c in range(tables.n_cells):
            out.writerow(
                [
                    c,
                    int(cov.transitions[c]),
                    int(cov.distinct_actions[c]),
                    _fmt(cov.terminal_share[c]),
                    int(cov.dead_ends[c]),
                    _fmt(cov.mean_reward[c]),
                    _fmt(cov.radius[c]),
                ]
            )
    return tables.n_cells


def _fmt(x: float) -> str:
    return "" if not np.isfinite(x) else repr(float(x))


def plot_coverage(tables: SimTables, path: Path, title: str | None = None) -> Path:
    """Save histograms of per-cell coverage as a PNG (matplotlib's Agg backend)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cov = cell_coverage(tables)
    occupied = cov.transitions > 0
    report = coverage_report(tables)
    fig, axes = plt.subplots(2, 2, figsize=(10, 7))
    ax = axes[0, 0]
    ax.hist(cov.transitions[occupied], bins=_int_bins(cov.transitions[occupied]), color="#4c72b0")
    ax.set(title="transitions per cell", xlabel="transitions", ylabel="cells")
    ax = axes[0, 1]
    ax.hist(
        cov.distinct_actions[occupied],
        bins=_int_bins(cov.distinct_actions[occupied]),
        color="#55a868",
    )
    ax.set(title="distinct actions per cell", xlabel="distinct actions", ylabel="cells")
    ax = axes[1, 0]
    shares = report["coverage"]["cells_with_at_least"]
    ax.bar(list(shares), [100 * v for v in shares.values()], color="#c44e52")
    ax.set(
        title="cells with at least n distinct actions",
        xlabel="n",
        ylabel="% of cells",
        ylim=(0, 100),
    )
    ax = axes[1, 1]
    ax.hist(cov.radius[occupied], bins=40, color="#8172b2")
    ax.set(title="cell radius (scaled observation units)", xlabel="radius", ylabel="cells")
    fig.suptitle(
        title
        or f"coverage of artifact {tables.artifact_id[:12]}: {tables.n_cells} cells, {tables.n_rows} transitions"
    )
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _int_bins(values: np.ndarray) -> np.ndarray | int:
    if values.size == 0:
        return 1
    hi = int(values.max())
    if hi <= 60:
        return np.arange(0.5, hi + 1.5)
    return 50
