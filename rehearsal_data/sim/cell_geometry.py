"""Where the cells are and how far the data reaches: centres, radii, per-dimension coverage
and how near a proposed action lands to a stored one.

The figures ``rehearsal inspect`` adds to the per-cell counts of
:mod:`~rehearsal_data.sim.coverage`:

- **Centre and radius** of each cell. The centre is the mean of the cell's stored
  observations (``obs`` of the transitions that start there), given in observation units
  and in the **scaled space** the discretizer was fitted in; the radius is the largest
  (``radius``) and the mean (``radius_mean``) distance of the members' scaled
  observations from the scaled centre — distances in scaled units, the units the cells
  are drawn in, so one dimension's large numbers do not dominate.
- **Per-dimension coverage**: for each observation dimension, the data's min, max and
  5/50/95 % quantiles against the observation space's bounds where they are finite (the
  share of the space's range the data spans).
- **Action gap** (Box actions): for evenly spread probe actions over the action range
  (a Sobol sequence, deterministic), the mean distance in scaled action units from a
  probe to the nearest action stored in the cell — how far the lookup must move a
  proposed action there. For continuous actions every stored action is distinct, so
  "distinct actions per cell" repeats "transitions per cell"; the gap says what the
  count cannot: whether the cell's actions cover the action range or huddle in a corner.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces

from rehearsal_data.sim.tables import SimTables

__all__ = [
    "PROBE_ACTIONS",
    "CellGeometry",
    "action_gap",
    "cell_geometry",
    "dimension_coverage",
    "probe_actions",
]

#: Probe actions per cell for the action gap (a power of two, as Sobol points want).
PROBE_ACTIONS = 64
_QUANTILES = (0.05, 0.5, 0.95)


@dataclass(frozen=True)
class CellGeometry:
    """Centres and radii of the cells; arrays are (n_cells, ...), NaN for an empty cell.

    Attributes:
        centre: (n_cells, obs_dim) mean of the members' observations, observation units.
        centre_scaled: (n_cells, obs_dim) mean of the members' scaled observations.
        radius: (n_cells,) largest distance of a member's scaled observation from
            ``centre_scaled``.
        radius_mean: (n_cells,) mean of those distances.
    """

    centre: np.ndarray
    centre_scaled: np.ndarray
    radius: np.ndarray
    radius_mean: np.ndarray


def cell_geometry(tables: SimTables) -> CellGeometry:
    """Each cell's centre and radii (cached on the tables)."""
    cached = getattr(tables, "_cell_geometry", None)
    if isinstance(cached, CellGeometry):
        return cached
    n_cells, cell, counts = tables.n_cells, tables.cell, tables.counts
    occupied = counts > 0
    with np.errstate(invalid="ignore", divide="ignore"):
        denom = np.where(occupied, counts, np.nan)[:, None]
        centre = _sums(cell, tables.obs, n_cells) / denom
        centre_scaled = _sums(cell, tables.scaled_obs, n_cells) / denom
        dist = np.linalg.norm(tables.scaled_obs - centre_scaled[cell], axis=1)
        radius_mean = np.bincount(cell, weights=dist, minlength=n_cells) / denom[:, 0]
    radius = np.full(n_cells, np.nan)
    if occupied.any():
        # Rows are sorted by cell, so each occupied cell is one contiguous run.
        radius[occupied] = np.maximum.reduceat(dist, tables.cell_offsets[:-1][occupied])
    geometry = CellGeometry(centre, centre_scaled, radius, radius_mean)
    tables._cell_geometry = geometry  # type: ignore[attr-defined]
    return geometry


def _sums(cell: np.ndarray, values: np.ndarray, n_cells: int) -> np.ndarray:
    return np.stack(
        [
            np.bincount(cell, weights=values[:, j], minlength=n_cells)
            for j in range(values.shape[1])
        ],
        axis=1,
    )


def dimension_coverage(tables: SimTables) -> list[dict[str, Any]]:
    """One entry per observation dimension: the data's spread against the space's bounds.

    Returns:
        ``[{"dim", "min", "max", "q05", "q50", "q95", "low", "high", "share_of_range"}]``;
        ``low``/``high`` are the observation space's bounds (None where infinite), and
        ``share_of_range`` is ``(max - min) / (high - low)`` when both bounds are finite
        (else None).
    """
    obs = tables.obs
    space = tables.observation_space
    low = (
        np.asarray(space.low, dtype=np.float64).reshape(-1)
        if isinstance(space, spaces.Box)
        else None
    )
    high = (
        np.asarray(space.high, dtype=np.float64).reshape(-1)
        if isinstance(space, spaces.Box)
        else None
    )
    quantiles = np.quantile(obs, _QUANTILES, axis=0)
    out = []
    for j in range(obs.shape[1]):
        lo = float(low[j]) if low is not None and np.isfinite(low[j]) else None
        hi = float(high[j]) if high is not None and np.isfinite(high[j]) else None
        vmin, vmax = float(obs[:, j].min()), float(obs[:, j].max())
        share = (vmax - vmin) / (hi - lo) if lo is not None and hi is not None and hi > lo else None
        out.append(
            {
                "dim": j,
                "min": vmin,
                "max": vmax,
                "q05": float(quantiles[0, j]),
                "q50": float(quantiles[1, j]),
                "q95": float(quantiles[2, j]),
                "low": lo,
                "high": hi,
                "share_of_range": share,
            }
        )
    return out


def probe_actions(tables: SimTables, n: int = PROBE_ACTIONS) -> np.ndarray:
    """(n, act_dim) raw actions spread evenly over the action range (unscrambled Sobol).

    The range is the action space's bounds where finite, else the stored actions' range.
    """
    from scipy.stats import qmc

    space = tables.action_space
    if not isinstance(space, spaces.Box):
        raise TypeError(f"probe_actions requires a Box action space, got {space}")
    low = np.asarray(space.low, dtype=np.float64).reshape(-1)
    high = np.asarray(space.high, dtype=np.float64).reshape(-1)
    low = np.where(np.isfinite(low), low, tables.action.min(axis=0))
    high = np.where(np.isfinite(high), high, tables.action.max(axis=0))
    unit = qmc.Sobol(d=tables.act_dim, scramble=False).random(n)
    return np.asarray(low + unit * (high - low), dtype=np.float64)


def action_gap(tables: SimTables, n_probes: int = PROBE_ACTIONS) -> np.ndarray | None:
    """(n_cells,) mean scaled distance from probe actions to the cell's nearest stored one.

    None for a ``Discrete`` action space (distinct actions per cell says it there); NaN
    for an empty cell. Cached on the tables.
    """
    if tables.discrete:
        return None
    cached = getattr(tables, "_action_gap", None)
    if isinstance(cached, np.ndarray):
        return cached
    occupied = np.flatnonzero(tables.counts > 0)
    probes = tables.scale_action(probe_actions(tables, n_probes))
    gap = np.full(tables.n_cells, np.nan)
    chunk = max(1, 65_536 // n_probes)  # cells per batched search
    for start in range(0, len(occupied), chunk):
        cells = occupied[start : start + chunk]
        query_cells = np.repeat(cells, n_probes)
        queries = np.tile(probes, (len(cells), 1))
        rows, _ = tables.search(query_cells, queries.astype(np.float32), 1)
        dist = np.linalg.norm(queries - tables.rows("scaled_action", rows[:, 0]), axis=1)
        gap[cells] = dist.reshape(len(cells), n_probes).mean(axis=1)
    tables._action_gap = gap  # type: ignore[attr-defined]
    return gap
