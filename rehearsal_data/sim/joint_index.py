"""The joint lookup's index: nearest stored (action, observation) within each query's cell.

Two ways to answer, each where it is the faster, with the same answers:

- a FAISS ``IndexIVFFlat`` whose inverted lists are the cells (as the action index),
  scanned one query at a time: cheap for the many small cells, and the only way for
  ``k > 1``;
- for ``k = 1`` in a **crowded** cell (one that many of the batch's queries share, and
  whose rows are many: a late run's data piles into a few cells of tens of thousands of
  rows), one :class:`~rehearsal_data.sim.nearest.NearestPoints` per cell, which scores
  all of that cell's queries against all of its rows in blocked matrix products.

Distances are Euclidean between joint vectors ``[a, √w·o]`` of scaled values, whose
squares are the joint lookup's ``d² = |a - a_i|² + w·|o - o_i|²``. Ties: both paths return
the lowest row among rows at exactly the same distance; rows whose distances agree only
to within float32 rounding (about 1e-6 of d²) are ties the FAISS path may break either way.
"""

from __future__ import annotations

import itertools

import numpy as np

from rehearsal_data.sim.action_index import ActionIndex
from rehearsal_data.sim.nearest import NearestPoints

__all__ = ["CROWDED_PAIRS", "JointIndex", "joint_vectors"]

#: A cell takes the matrix-product path when (its queries in the batch) × (its rows)
#: reaches this many pairs: below it, the per-call cost of the products outweighs
#: scanning (FAISS scans ~5 ns a row and query; a product block costs ~30 µs to set up).
CROWDED_PAIRS = 1 << 14


def joint_vectors(scaled_action: np.ndarray, scaled_obs: np.ndarray, weight: float) -> np.ndarray:
    """``[a, √w·o]`` float32 rows, whose squared L2 distances are the joint lookup's ``d²``."""
    if weight == 0:
        return np.ascontiguousarray(scaled_action, dtype=np.float32)
    # Filled in place, in float32: no float64 copy of the table on the way.
    act_dim = scaled_action.shape[1]
    out = np.empty((len(scaled_action), act_dim + scaled_obs.shape[1]), dtype=np.float32)
    out[:, :act_dim] = scaled_action
    out[:, act_dim:] = scaled_obs
    out[:, act_dim:] *= np.float32(np.sqrt(weight))
    return out


class JointIndex:
    """Nearest stored transitions in joint space, per cell, batched.

    Args:
        scaled_action: (n, act_dim) float64 the table's scaled actions, rows sorted by cell.
        scaled_obs: (n, obs_dim) float64 the table's scaled observations.
        cell_offsets: (n_cells + 1,) int64.
        weight: ``w``, the observation part's weight.
    """

    def __init__(
        self,
        scaled_action: np.ndarray,
        scaled_obs: np.ndarray,
        cell_offsets: np.ndarray,
        weight: float,
    ) -> None:
        self.weight = weight
        self.cell_offsets = np.asarray(cell_offsets, dtype=np.int64)
        self.counts = np.diff(self.cell_offsets)
        self._largest = int(self.counts.max()) if len(self.counts) else 0
        self.index = ActionIndex.build(
            joint_vectors(scaled_action, scaled_obs, weight), self.cell_offsets
        )
        self._scaled_action, self._scaled_obs = scaled_action, scaled_obs
        #: The crowded cells' searches, built when a batch first crowds each (holding
        #: that cell's float64 joint rows: memory grows with the crowded cells only).
        self._crowded: dict[int, NearestPoints] = {}

    def query_vectors(self, scaled_actions: np.ndarray, scaled_obs: np.ndarray) -> np.ndarray:
        """(m, dim) float64 joint vectors of queries."""
        if not self.weight:
            return np.asarray(scaled_actions, dtype=np.float64)
        return np.hstack([scaled_actions, np.sqrt(self.weight) * scaled_obs])

    def search(
        self, cells: np.ndarray, scaled_actions: np.ndarray, scaled_obs: np.ndarray, k: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """The ``k`` nearest stored rows in each query's cell.

        Args:
            cells: (m,) int64 cells.
            scaled_actions: (m, act_dim) float64. scaled_obs: (m, obs_dim) float64.
            k: neighbours per query.

        Returns:
            rows (m, k) int64 (-1 past the cell's size) and distances (m, k) float32, ``d``.
        """
        cells = np.asarray(cells, dtype=np.int64).reshape(-1)
        scanned = joint_vectors(scaled_actions, scaled_obs, self.weight)
        if k != 1 or not len(cells) or cells.min() < 0 or cells.max() >= len(self.counts):
            return self.index.search(cells, scanned, k)  # (which names bad cells)
        # No cell can be crowded when the whole batch in the largest one would not be.
        crowded = (
            self._crowded_queries(cells)
            if len(cells) * self._largest >= CROWDED_PAIRS
            else np.zeros(len(cells), dtype=bool)
        )
        if not crowded.any():
            return self.index.search(cells, scanned, k)
        rows = np.empty((len(cells), 1), dtype=np.int64)
        dist = np.empty((len(cells), 1), dtype=np.float32)
        scan = np.flatnonzero(~crowded)
        if len(scan):
            rows[scan], dist[scan] = self.index.search(cells[scan], scanned[scan], 1)
        picked = np.flatnonzero(crowded)
        # The crowded queries' float64 joint vectors once, in cell order; each cell's
        # group is a slice of them (no per-cell copies of the batch).
        order = picked[np.argsort(cells[picked], kind="stable")]
        query = self.query_vectors(scaled_actions[order], scaled_obs[order])
        found = np.empty(len(order), dtype=np.int64)
        ordered_cells = cells[order]
        starts = np.r_[0, np.flatnonzero(np.diff(ordered_cells)) + 1, len(order)]
        for lo, hi in itertools.pairwise(starts.tolist()):
            cell = int(ordered_cells[lo])
            found[lo:hi] = self._cell_search(cell)(query[lo:hi]) + self.cell_offsets[cell]
        rows[order, 0] = found
        diff = self._joint_rows(found) - query
        dist[order, 0] = np.sqrt(np.einsum("ij,ij->i", diff, diff))
        return rows, dist

    def _crowded_queries(self, cells: np.ndarray) -> np.ndarray:
        """(m,) bool queries whose cell is worth the matrix-product path in this batch."""
        per_cell = np.bincount(cells, minlength=len(self.counts))
        return (per_cell * self.counts >= CROWDED_PAIRS)[cells]

    def _joint_rows(self, rows: np.ndarray | slice) -> np.ndarray:
        """(len(rows), dim) float64 joint vectors of stored rows."""
        return self.query_vectors(self._scaled_action[rows], self._scaled_obs[rows])

    def _cell_search(self, cell: int) -> NearestPoints:
        near = self._crowded.get(cell)
        if near is None:
            lo, hi = self.cell_offsets[cell], self.cell_offsets[cell + 1]
            near = self._crowded[cell] = NearestPoints(self._joint_rows(slice(lo, hi)))
        return near
