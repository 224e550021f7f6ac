"""Pick the granularity automatically: resolution against distinct actions per cell.

Finer cells model the dynamics more sharply, but a cell is only useful to a policy if it
holds several different actions to choose among: a cell with one stored action answers
every proposed action with the same transition. The paper left the choice of granularity
to hand-tuning and listed picking it automatically as future work. The rule here:

1. Candidates, finest first: ``target_per_cell × 2**i`` transitions per cell on average
   (``i = 0 … max_coarsening``), i.e. ``n_cells = total_weight // per_cell``, capped by
   ``max_cells``.
2. For each candidate, fit the base discretizer and measure the share of transitions that
   lie in a cell with at least ``min_distinct`` distinct actions (actions compared
   exactly, after scaling; a Discrete action is its integer).
3. Keep the first (finest) candidate whose share reaches ``min_share``; if none does, the
   coarsest, with a warning. Without actions (``y=None``) the finest candidate is kept.

The defaults (about 10 transitions a cell, ≥ 2 distinct actions for half the transitions)
follow the paper's best setting. Every candidate's figures are kept in ``search_``.
"""

from __future__ import annotations

import warnings
from numbers import Integral, Real
from typing import Any

import numpy as np
from sklearn.utils._param_validation import Interval, StrOptions

from rehearsal_data.sim.discretizers.base import Discretizer
from rehearsal_data.sim.discretizers.grid import GridDiscretizer
from rehearsal_data.sim.discretizers.kmeans import KMeansDiscretizer

__all__ = ["KMEANS_MAX_CELLS", "AutoDiscretizer", "distinct_per_cell"]

#: The cap on k-means cells when ``max_cells`` is None: fitting and assigning cost
#: grows as samples × cells, so a k-means base stops here (the grid has no such cost).
KMEANS_MAX_CELLS = 4096


def distinct_per_cell(cells: np.ndarray, actions: np.ndarray, n_cells: int) -> np.ndarray:
    """Number of distinct actions stored in each cell.

    Actions are compared exactly, in their own dtype (``-0.0 == 0.0``). Rows are grouped by (cell, a 64-bit
    hash of the action) with one two-key sort, then neighbours are compared in full, so
    the count is exact unless two different actions of one cell share a 64-bit hash.

    Args:
        cells: (n,) int cell ids.
        actions: (n,) or (n, act_dim) actions.
        n_cells: the number of cells.

    Returns:
        (n_cells,) int64.
    """
    cells = np.asarray(cells, dtype=np.int64)
    actions = np.asarray(actions)
    # Keep float32 as is (the artifact's dtype; no float64 copy of a 10M-row table).
    dtype = actions.dtype if actions.dtype in (np.float32, np.float64) else np.dtype(np.float64)
    actions = np.ascontiguousarray(actions, dtype=dtype).reshape(len(cells), -1) + dtype.type(0)
    if len(cells) == 0:
        return np.zeros(n_cells, dtype=np.int64)
    words = actions.view(np.uint32 if dtype == np.float32 else np.uint64)
    digest = np.full(len(cells), 0xCBF29CE484222325, dtype=np.uint64)  # FNV-1a over the words
    for j in range(words.shape[1]):
        digest = (digest ^ words[:, j].astype(np.uint64)) * np.uint64(0x100000001B3)
    order = np.lexsort((digest, cells))
    c, a = cells[order], actions[order]
    new = np.ones(len(c), dtype=bool)
    new[1:] = (c[1:] != c[:-1]) | np.any(a[1:] != a[:-1], axis=1)
    return np.bincount(c[new], minlength=n_cells).astype(np.int64)


class AutoDiscretizer(Discretizer):
    """A base discretizer whose number of cells is chosen by the rule in the module doc.

    Args:
        base: ``"grid"`` or ``"kmeans"``.
        target_per_cell: the finest average cell size tried, in transitions.
        min_distinct: distinct actions a cell needs to count as usable.
        min_share: share of transitions that must lie in usable cells.
        max_coarsening: how many times the cell size is doubled at most.
        max_cells: cap on the cells (None: ``KMEANS_MAX_CELLS`` for k-means, none for the grid).
        random_state: seed of the k-means base.

    Attributes:
        discretizer_: the chosen fitted base discretizer.
        n_cells_: its number of cells.
        cell_centers_: its cell centers, (n_cells, n_features_in_).
        search_: one dict per candidate tried: ``cells``, ``per_cell`` (target mean
            transitions a cell) and ``share`` (share of transitions in usable cells, or
            None without actions).
        n_features_in_: observation width seen in ``fit``.
    """

    kind = "auto"

    _parameter_constraints: dict[str, list[Any]] = {  # noqa: RUF012  (scikit-learn's convention)
        "base": [StrOptions({"grid", "kmeans"})],
        "target_per_cell": [Interval(Real, 0, None, closed="neither")],
        "min_distinct": [Interval(Integral, 1, None, closed="left")],
        "min_share": [Interval(Real, 0, 1, closed="both")],
        "max_coarsening": [Interval(Integral, 0, None, closed="left")],
        "max_cells": [Interval(Integral, 1, None, closed="left"), None],
        "random_state": ["random_state"],
    }

    def __init__(
        self,
        base: str = "grid",
        *,
        target_per_cell: float = 10,
        min_distinct: int = 2,
        min_share: float = 0.5,
        max_coarsening: int = 6,
        max_cells: int | None = None,
        random_state: Any = 0,
    ) -> None:
        self.base = base
        self.target_per_cell = target_per_cell
        self.min_distinct = min_distinct
        self.min_share = min_share
        self.max_coarsening = max_coarsening
        self.max_cells = max_cells
        self.random_state = random_state

    def fit(self, X: Any, y: Any = None, sample_weight: Any = None) -> AutoDiscretizer:
        """Try the candidates and keep the chosen one.

        Args:
            X: (n, dim) scaled observations.
            y: (n,) or (n, act_dim) the actions taken from them (scaled), or None.
            sample_weight: (n,) weights, e.g. ``n_total / n_sample`` on a subsample.

        Returns:
            self.
        """
        self._validate_params()
        X, weights = self._validate_fit_input(X, sample_weight)
        actions = None if y is None else np.asarray(y).reshape(len(X), -1)
        cap = self.max_cells
        if cap is None:
            cap = KMEANS_MAX_CELLS if self.base == "kmeans" else len(X)
        cap = min(cap, len(X))
        total = float(weights.sum())

        self.search_: list[dict[str, Any]] = []
        chosen: Discretizer | None = None
        accepted = False
        for i in range(self.max_coarsening + 1):
            per_cell = float(self.target_per_cell) * 2**i
            n_cells = int(max(1, min(cap, total // per_cell)))
            if chosen is not None and n_cells == chosen.n_cells_:
                continue  # the cap or the data size made this candidate a repeat
            chosen = self._make_base(n_cells).fit(X, sample_weight=weights)
            share = None
            if actions is not None:
                cells = chosen.transform(X)
                distinct = distinct_per_cell(cells, actions, chosen.n_cells_)
                usable = distinct[cells] >= self.min_distinct
                share = float(weights[usable].sum() / total) if total > 0 else 0.0
            self.search_.append({"cells": chosen.n_cells_, "per_cell": per_cell, "share": share})
            if share is None or share >= self.min_share:
                accepted = True
                break
        if chosen is None:  # unreachable: the first candidate is always fitted
            raise RuntimeError("auto discretizer tried no candidate")
        if not accepted:
            warnings.warn(
                f"auto discretizer: no granularity puts {self.min_share:.0%} of the transitions in "
                f"cells with at least {self.min_distinct} distinct actions; using the coarsest "
                f"tried ({chosen.n_cells_} cells)",
                stacklevel=2,
            )
        self.discretizer_ = chosen
        self.n_cells_ = int(chosen.n_cells_)
        self.cell_centers_ = chosen.cell_centers_
        return self

    def _make_base(self, n_cells: int) -> Discretizer:
        if self.base == "kmeans":
            return KMeansDiscretizer(n_cells=n_cells, random_state=self.random_state)
        # Split the most populated cells first until n_cells exist: cells of about
        # equal weight, so the mean cell size is the candidate's target.
        return GridDiscretizer(min_transitions=1e-12, n_cells=n_cells)

    def _assign(self, X: np.ndarray) -> np.ndarray:
        return self.discretizer_._assign(X)
