"""Pick the granularity automatically: resolution against distinct actions per cell.

Finer cells model the dynamics more sharply, but a cell is only useful to a policy if it
holds several different actions to choose among: a cell with one stored action answers
every proposed action with the same transition. The paper left the choice of granularity
to hand-tuning and listed picking it automatically as future work. The rule here:

1. Candidates, finest first: ``target_per_cell × 2**i`` transitions per cell on average
   (``i = 0 … max_coarsening``), i.e. ``n_cells = n // per_cell`` where ``n`` is the
   number of transitions scored (below), capped by ``max_cells`` and by the rows of
   ``X`` (a grid cell or a centroid needs at least one fitting row). A candidate whose
   cap makes it a repeat of the previous one is skipped.
2. For each candidate, fit the base discretizer on ``X`` and measure the share of
   transitions that lie in a cell with at least ``min_distinct`` distinct actions
   (actions compared exactly; a Discrete action is its integer). The transitions
   measured are *all* of them when ``fit`` is given ``score_cells`` and ``score_y``
   (the compiler always passes them: every row is assigned once per candidate), else
   the rows of ``X`` weighted by ``sample_weight`` — which undercounts distinct actions
   when ``X`` is a subsample (a cell holding one sampled row looks like it has one
   action), so pass the full data whenever ``X`` is a subsample.
3. Keep the first (finest) candidate whose share reaches ``min_share``; if none does, the
   coarsest, with a warning. Without actions (``y=None``, no ``score_y``) the finest
   candidate is kept.

The defaults (about 10 transitions a cell, ≥ 2 distinct actions for half the transitions)
follow the paper's best setting. With continuous actions every stored action is
distinct, so "at least 2 distinct actions" is the same as "at least 2 transitions": the
rule then keeps its first candidate (a cell averaging 10 transitions rarely holds one),
and the coarsening only happens with Discrete or repeated actions (e.g. a
near-deterministic policy). Every candidate's figures are kept in ``search_``.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from numbers import Integral, Real
from typing import Any, Protocol

import numpy as np
from sklearn.utils._param_validation import Interval, StrOptions

from rehearsal_data.sim.discretizers.base import Discretizer
from rehearsal_data.sim.discretizers.grid import GridDiscretizer
from rehearsal_data.sim.discretizers.kmeans import KMeansDiscretizer

__all__ = [
    "KMEANS_MAX_CELLS",
    "AutoDiscretizer",
    "CellScorer",
    "action_keys",
    "count_distinct",
    "distinct_per_cell",
]

#: The cap on k-means cells when ``max_cells`` is None: fitting and assigning cost
#: grows as samples × cells, so a k-means base stops here (the grid has no such cost).
KMEANS_MAX_CELLS = 4096


def distinct_per_cell(cells: np.ndarray, actions: np.ndarray, n_cells: int) -> np.ndarray:
    """Number of distinct actions stored in each cell.

    Actions are compared exactly, in their own dtype (``-0.0 == 0.0``): each row gets
    one 64-bit key, its cell id in the top bits and a hash of the action's bytes in the
    rest (FNV-1a over the words, then the splitmix64 finalizer), and the distinct keys
    are counted after one sort of the keys (no argsort, no gather of the actions: 10M
    rows take ~1 s). So the count is exact unless two different actions of one cell
    share their ``64 - bits(n_cells)``-bit hash (≥ 44 bits up to 1M cells: at 10M rows
    a few chances in a million per call of undercounting one cell by one).

    Args:
        cells: (n,) int cell ids in ``[0, n_cells)``.
        actions: (n,) or (n, act_dim) actions.
        n_cells: the number of cells.

    Returns:
        (n_cells,) int64.
    """
    key, cell_bits = action_keys(cells, actions, n_cells)
    key.sort()
    return count_distinct(key, cell_bits, n_cells)


def action_keys(cells: np.ndarray, actions: np.ndarray, n_cells: int) -> tuple[np.ndarray, int]:
    """The 64-bit keys :func:`distinct_per_cell` sorts, one per row (a row's key depends
    on that row alone, so keys of blocks of rows laid end to end are the keys of all).

    Returns:
        (n,) uint64 keys (unsorted), and the number of top bits holding the cell.
    """
    cells = np.asarray(cells, dtype=np.int64)
    actions = np.asarray(actions)
    # Keep float32 as is (the artifact's dtype; no float64 copy of a 10M-row table).
    dtype = actions.dtype if actions.dtype in (np.float32, np.float64) else np.dtype(np.float64)
    actions = np.ascontiguousarray(actions, dtype=dtype).reshape(len(cells), -1) + dtype.type(0)
    cell_bits = max(1, int(n_cells - 1).bit_length())
    if len(cells) == 0:
        return np.zeros(0, dtype=np.uint64), cell_bits
    words = actions.view(np.uint32 if dtype == np.float32 else np.uint64)
    key = np.full(len(cells), 0xCBF29CE484222325, dtype=np.uint64)  # FNV-1a over the words
    for j in range(words.shape[1]):
        key ^= words[:, j].astype(np.uint64)
        key *= np.uint64(0x100000001B3)
    del words, actions
    for shift, mult in ((30, 0xBF58476D1CE4E5B9), (27, 0x94D049BB133111EB)):  # splitmix64
        key ^= key >> np.uint64(shift)
        key *= np.uint64(mult)
    key ^= key >> np.uint64(31)
    key >>= np.uint64(cell_bits)
    key |= cells.astype(np.uint64) << (np.uint64(64) - np.uint64(cell_bits))
    return key, cell_bits


def count_distinct(sorted_keys: np.ndarray, cell_bits: int, n_cells: int) -> np.ndarray:
    """(n_cells,) int64 distinct keys per cell, from :func:`action_keys`' keys, sorted."""
    if len(sorted_keys) == 0:
        return np.zeros(n_cells, dtype=np.int64)
    first = np.ones(len(sorted_keys), dtype=bool)
    np.not_equal(sorted_keys[1:], sorted_keys[:-1], out=first[1:])
    owner = (sorted_keys[first] >> (np.uint64(64) - np.uint64(cell_bits))).astype(np.int64)
    return np.bincount(owner, minlength=n_cells).astype(np.int64)


class CellScorer(Protocol):
    """Scores a candidate on transitions held elsewhere (e.g. on disk): ``total`` is how
    many, and a call returns the (n_cells,) int64 transitions and distinct actions of
    each of the candidate's cells over all of them."""

    total: int

    def __call__(self, candidate: Discretizer) -> tuple[np.ndarray, np.ndarray]: ...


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
            transitions a cell), ``share`` (share of the scored transitions in usable
            cells, or None without actions) and ``capped`` (whether ``max_cells`` or the
            rows of ``X`` cut the candidate below ``n // per_cell`` cells).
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

    def fit(
        self,
        X: Any,
        y: Any = None,
        sample_weight: Any = None,
        *,
        score_cells: Callable[[Discretizer], np.ndarray] | None = None,
        score_y: Any = None,
        scorer: CellScorer | None = None,
    ) -> AutoDiscretizer:
        """Try the candidates and keep the chosen one.

        Args:
            X: (n, dim) scaled observations to fit the candidates on (all the data, or a
                subsample of it).
            y: (n,) or (n, act_dim) the actions taken from them, or None. Used to score
                the candidates when ``score_cells`` is not given.
            sample_weight: (n,) weights, e.g. ``n_total / n_sample`` on a subsample.
            score_cells: called with each fitted candidate, returns the (N,) cell ids of
                the observations of all N transitions to score on (e.g. the full data,
                assigned in batches). Given with ``score_y``, candidates are scored on
                those N transitions instead of on ``X``, and sized as ``N // per_cell``.
            score_y: (N,) or (N, act_dim) the actions of those N transitions.
            scorer: instead of ``score_cells`` and ``score_y``, the per-cell counts of
                the N transitions scored, computed by the caller (the same share,
                without holding the N cells and actions in memory).

        Returns:
            self.

        Raises:
            ValueError: when only one of ``score_cells`` and ``score_y`` is given, or
                ``score_cells`` returns the wrong number of cells.
        """
        self._validate_params()
        X, weights = self._validate_fit_input(X, sample_weight)
        if (score_cells is None) != (score_y is None):
            raise ValueError("score_cells and score_y go together: give both or neither")
        if scorer is not None and score_cells is not None:
            raise ValueError("give scorer or score_cells and score_y, not both")
        actions: np.ndarray | None
        if score_cells is not None:
            scorer = _ArrayScorer(score_cells, np.asarray(score_y))
        if scorer is not None:
            actions = None
            total = float(scorer.total)
        else:
            actions = None if y is None else np.asarray(y).reshape(len(X), -1)
            total = float(weights.sum())
        cap = self.max_cells
        if cap is None:
            cap = KMEANS_MAX_CELLS if self.base == "kmeans" else len(X)
        cap = min(cap, len(X))

        self.search_: list[dict[str, Any]] = []
        chosen: Discretizer | None = None
        accepted = False
        for i in range(self.max_coarsening + 1):
            per_cell = float(self.target_per_cell) * 2**i
            wanted = int(max(1, total // per_cell))
            n_cells = min(cap, wanted)
            if chosen is not None and n_cells == chosen.n_cells_:
                continue  # the cap or the data size made this candidate a repeat
            chosen = self._make_base(n_cells).fit(X, sample_weight=weights)
            share = None
            if scorer is not None:
                rows, distinct = scorer(chosen)
                usable = int(rows[distinct >= self.min_distinct].sum())
                share = usable / scorer.total if scorer.total else 0.0
            elif actions is not None:
                share = self._share(chosen, X, weights, actions)
            self.search_.append(
                {
                    "cells": chosen.n_cells_,
                    "per_cell": per_cell,
                    "share": share,
                    "capped": bool(n_cells < wanted),
                }
            )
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

    def _share(
        self,
        candidate: Discretizer,
        X: np.ndarray,
        weights: np.ndarray,
        actions: np.ndarray,
    ) -> float:
        """Share of the (weighted) rows of ``X`` lying in cells with ``min_distinct`` actions."""
        cells = candidate.transform(X)
        distinct = distinct_per_cell(cells, actions, candidate.n_cells_)
        usable = distinct[cells] >= self.min_distinct
        total = float(weights.sum())
        return float(weights[usable].sum() / total) if total > 0 else 0.0

    def _make_base(self, n_cells: int) -> Discretizer:
        if self.base == "kmeans":
            return KMeansDiscretizer(n_cells=n_cells, random_state=self.random_state)
        # Split the most populated cells first until n_cells exist: cells of about
        # equal weight, so the mean cell size is the candidate's target.
        return GridDiscretizer(min_transitions=1e-12, n_cells=n_cells)

    def _assign(self, X: np.ndarray) -> np.ndarray:
        return self.discretizer_._assign(X)

    def _assign_fast(self, X: np.ndarray) -> np.ndarray:
        return self.discretizer_._assign_fast(X)


class _ArrayScorer:
    """A :class:`CellScorer` over cells returned by ``score_cells`` and actions in memory."""

    def __init__(self, score_cells: Callable[[Discretizer], np.ndarray], actions: np.ndarray):
        self.score_cells = score_cells
        self.actions = actions.reshape(len(actions), -1)
        self.total = len(self.actions)

    def __call__(self, candidate: Discretizer) -> tuple[np.ndarray, np.ndarray]:
        cells = np.asarray(self.score_cells(candidate))
        if cells.shape != (self.total,):
            raise ValueError(f"score_cells returned shape {cells.shape}; expected ({self.total},)")
        n_cells = candidate.n_cells_
        distinct = distinct_per_cell(cells, self.actions, n_cells)
        return np.bincount(cells, minlength=n_cells), distinct
