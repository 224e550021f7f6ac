"""The uncertainty signal u(s, a): how little the simulator knows about one step.

Pessimism in model-based RL (MOPO's reward penalty, MOReL's HALT state) needs a number
that grows where the data is thin. This simulator knows three such things about a step
taken in cell ``c`` with proposed action ``a`` that the lookup answered with stored
action ``a_i``:

- how far the stored action is from the proposed one, ``d = |scale(a) - scale(a_i)|``;
- how wide the cell is: its radius ``R_c`` (the largest distance of its scaled
  observations from their mean), since one cell stands for every state within it;
- how few distinct actions the cell holds, ``n_c`` (one action means the policy's choice
  does not matter there);
- how far the stored transition started from where the episode is, the **stitch
  distance** ``g = |scale(o) - scale(o_i)|``: the simulator glues the stored transition
  onto the current state, and the farther apart they are, the less the stored next state
  says about this one. A policy that exploits the simulator drives it through loops of
  such glued transitions (``docs/benchmarks.md``); weight 0 by default.

Each is normalized so that ~1 means "as large as the data's own spread"::

    u = (w_a · d / D_a  +  w_r · R_c / D_o  +  w_n · 1 / n_c  +  w_s · g / D_o) / (w_a + w_r + w_n + w_s)

where ``D_a`` is the root-mean-square distance of the stored scaled actions from their
mean and ``D_o`` the same for the stored scaled observations (both ≈ sqrt(dim) under
standardization; 1 when the data has no spread). With the default weights (1, 1, 1),
u is 0 only for an exact action match in a point-sized cell with many actions; a cell
holding a single action contributes 1/3 on its own.
"""

from __future__ import annotations

import numpy as np

from rehearsal_data.sim.coverage import cell_coverage
from rehearsal_data.sim.tables import SimTables

__all__ = ["Uncertainty"]


def _whole(tables: SimTables, name: str, dim: int, block: int = 65_536) -> np.ndarray:
    """One whole (n, dim) float64 table, filled block by block (the values are per row, so
    the same as the table built at once, without its float64 temporaries)."""
    out = np.empty((tables.n_rows, dim))
    for start in range(0, tables.n_rows, block):
        out[start : start + block] = tables.rows(name, slice(start, start + block))
    return out


def _spread(x: np.ndarray) -> float:
    deviation = x - x.mean(axis=0)
    np.square(deviation, out=deviation)  # in place: one temporary the size of x, not two
    spread = float(np.sqrt(deviation.sum(axis=1).mean()))
    return spread if spread > 0 else 1.0


class Uncertainty:
    """u(s, a) for batches of steps (formula in the module docstring).

    Args:
        tables: the artifact's tables.
        weights: (w_a, w_r, w_n) or (w_a, w_r, w_n, w_s): weights of action distance, cell
            radius, few actions and (default 0) stitch distance.

    Attributes:
        action_scale: D_a. obs_scale: D_o.
        cell_term: (n_cells,) float64 the action-independent part per cell,
            ``(w_r · R_c / D_o + w_n / n_c) / Σw`` (NaN for an empty cell).
        radius_part, few_part: (n_cells,) float64 ``R_c / D_o`` and ``1 / n_c`` (NaN for
            an empty cell).
    """

    #: The parts of u, in the order of the weights.
    PARTS = ("action_distance", "cell_radius", "few_actions", "stitch_distance")

    def __init__(self, tables: SimTables, weights: tuple[float, ...] = (1.0, 1.0, 1.0)) -> None:
        w_a, w_r, w_n, w_s = (*(float(w) for w in weights), 0.0)[:4]
        total = w_a + w_r + w_n + w_s
        cov = cell_coverage(tables)
        self.weights = (w_a, w_r, w_n, w_s)
        # Over the whole scaled tables, built for the moment and dropped (the tables keep
        # only the artifact's own arrays, which several processes may share).
        self.action_scale = _spread(_whole(tables, "scaled_action", tables.act_dim))
        self.obs_scale = _spread(_whole(tables, "scaled_obs", tables.obs_dim))
        with np.errstate(divide="ignore", invalid="ignore"):
            few = np.where(
                cov.distinct_actions > 0, 1.0 / np.maximum(cov.distinct_actions, 1), np.nan
            )
            self.radius_part = cov.radius / self.obs_scale
            self.few_part = few
            self.cell_term = (w_r * self.radius_part + w_n * few) / total
        self._action_coef = w_a / (total * self.action_scale)
        self._stitch_coef = w_s / (total * self.obs_scale)

    def __call__(
        self,
        cells: np.ndarray,
        action_distance: np.ndarray,
        stitch_distance: np.ndarray | None = None,
    ) -> np.ndarray:
        """u for a batch.

        Args:
            cells: (n,) int64 cells the steps were taken in.
            action_distance: (n,) float64 scaled distance of the stored action used.
            stitch_distance: (n,) float64 scaled distance between the current observation
                and the stored transition's; needed when its weight is not 0.

        Returns:
            (n,) float64 uncertainty.
        """
        u = self.cell_term[cells] + self._action_coef * np.asarray(
            action_distance, dtype=np.float64
        )
        if self._stitch_coef:
            if stitch_distance is None:
                raise ValueError("uncertainty: the stitch weight is set, give stitch_distance")
            u = u + self._stitch_coef * np.asarray(stitch_distance, dtype=np.float64)
        return u

    def parts(
        self, cells: np.ndarray, action_distance: np.ndarray, stitch_distance: np.ndarray
    ) -> dict[str, np.ndarray]:
        """Each part of u for a batch, normalized as in the formula but not weighted:
        ``d / D_a``, ``R_c / D_o``, ``1 / n_c`` and ``g / D_o``, keyed by :attr:`PARTS`."""
        values = (
            np.asarray(action_distance, dtype=np.float64) / self.action_scale,
            self.radius_part[cells],
            self.few_part[cells],
            np.asarray(stitch_distance, dtype=np.float64) / self.obs_scale,
        )
        return dict(zip(self.PARTS, values, strict=True))
