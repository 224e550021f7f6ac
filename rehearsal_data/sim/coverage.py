"""Where the simulator knows something: per-cell coverage of an artifact.

For every cell: how many stored transitions start there, how many distinct actions they
took (what the lookup can choose between), the share that terminate, how many lead into
a dead end (a cell with no outgoing transition), the mean reward and the cell's radius.
The summary gives the share of cells with at least 1, 2, 3, 4 distinct actions (the
numbers the paper printed and never plotted), and — from
:mod:`~rehearsal_data.sim.cell_geometry` — per-dimension coverage of the observation
space, the cells' mean radius and, for Box actions, the action gap. The plots are
:mod:`~rehearsal_data.sim.coverage_plots`'s.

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
        distribution figures (``mean``, ``min``, ``median``, ``max`` over occupied cells)
        of transitions, distinct actions, radius (largest member distance) and
        ``radius_mean`` (mean member distance) per cell, ``action_gap`` (Box actions,
        else None), and ``dimensions``: per observation dimension, the data's spread
        against the space's bounds (:func:`~rehearsal_data.sim.cell_geometry.dimension_coverage`).
    """
    from rehearsal_data.sim.cell_geometry import action_gap, cell_geometry, dimension_coverage

    cov = cell_coverage(tables)
    n_cells = tables.n_cells
    occupied = cov.transitions > 0
    at_least = {str(m): float(np.mean(cov.distinct_actions >= m)) for m in (1, 2, 3, 4)}
    gap = action_gap(tables)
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
            "radius_mean": _describe(cell_geometry(tables).radius_mean[occupied]),
            "action_gap": None if gap is None else _describe(gap[occupied]),
            "mean_reward": float(tables.reward.mean()),
            "dimensions": dimension_coverage(tables),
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
    tables: SimTables,
    path: str | Path,
    per_cell: Path | None = None,
    plot: Path | None = None,
    state_map: Path | None = None,
    visited: np.ndarray | None = None,
    visited_from: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The public JSON object of ``rehearsal inspect``: :func:`coverage_report` with the
    artifact's ``path``, after writing the per-cell CSV and the plots if asked.

    Args:
        tables: the artifact's tables; ``path`` the directory they came from.
        per_cell: write :func:`write_per_cell_csv` here (then ``per_cell`` in the report).
        plot: save :func:`~rehearsal_data.sim.coverage_plots.plot_coverage` here (then
            ``plot`` in the report).
        state_map: save :func:`~rehearsal_data.sim.coverage_plots.plot_state_map` here
            (then ``map`` in the report).
        visited: (m, obs_dim) raw observations overlaid on the map (a run's real states).
        visited_from: where they came from, reported as ``visited`` with their count.
    """
    report = coverage_report(tables)
    report["path"] = str(path)
    if per_cell is not None:
        write_per_cell_csv(tables, per_cell)
        report["per_cell"] = str(per_cell)
    if plot is not None or state_map is not None:
        from rehearsal_data.sim.coverage_plots import plot_coverage, plot_state_map

        if plot is not None:
            plot_coverage(tables, plot)
            report["plot"] = str(plot)
        if state_map is not None:
            label = (
                "visited states"
                if not visited_from
                else str(visited_from.get("label", "visited states"))
            )
            plot_state_map(tables, state_map, visited, visited_label=label)
            report["map"] = str(state_map)
    if visited is not None:
        report["visited"] = {**(visited_from or {}), "states": len(visited)}
    return report


def write_per_cell_csv(tables: SimTables, path: Path) -> int:
    """Write one row per cell to ``path``; returns the number of rows written.

    Columns: ``cell, transitions, distinct_actions, terminal_share, dead_ends,
    mean_reward, radius`` (largest distance of a member's scaled observation from the
    cell's scaled centre), ``radius_mean`` (the mean of those distances), ``action_gap``
    (Box actions; empty for Discrete), then ``centre_0 … centre_k``: the mean of the
    members' observations, in observation units. Empty cells leave the figures that
    need a member empty.
    """
    from rehearsal_data.sim.cell_geometry import action_gap, cell_geometry

    cov = cell_coverage(tables)
    geometry = cell_geometry(tables)
    gap = action_gap(tables)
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
                "radius_mean",
                "action_gap",
                *(f"centre_{j}" for j in range(tables.obs_dim)),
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
                    _fmt(geometry.radius_mean[c]),
                    "" if gap is None else _fmt(gap[c]),
                    *(_fmt(v) for v in geometry.centre[c]),
                ]
            )
    return tables.n_cells


def _fmt(x: float) -> str:
    return "" if not np.isfinite(x) else repr(float(x))
