"""An adaptive grid: a k-d-tree-like partition of the scaled observation space.

Starting from one cell holding every sample, the most populated cell is split in two
along its widest dimension (the largest extent of its samples) at the median, until no
cell can be split into two halves that each hold at least ``min_transitions`` samples,
or until ``n_cells`` cells exist. Dense regions get small cells, sparse regions large
ones, and every cell is backed by data — unlike a uniform grid, whose cell count grows
exponentially with the dimension and whose cells are mostly empty.

The split planes sit halfway between the two halves' nearest samples, so unseen
observations fall on the side of the closer data. ``transform`` walks the tree for all
samples at once (one vectorized step per tree level).
"""

from __future__ import annotations

import heapq
from numbers import Integral, Real
from typing import Any

import numpy as np
from sklearn.utils._param_validation import Interval

from rehearsal_data.sim.discretizers.base import Discretizer

__all__ = ["GridDiscretizer"]


class GridDiscretizer(Discretizer):
    """Cells are the leaves of a median-split tree over the scaled observations.

    Args:
        min_transitions: a cell is split only when both halves keep at least this much
            sample weight (samples, or their ``sample_weight`` sum).
        n_cells: the most cells to make (None: no limit, only ``min_transitions``
            stops the splitting). With a limit the most populated cells are split first.

    Attributes:
        n_cells_: the number of cells (leaves).
        cell_centers_: (n_cells, n_features_in_) float64 weighted mean of each cell's samples.
        split_feature_: (n_nodes,) int64 dimension split at each node, -1 for a leaf.
        split_threshold_: (n_nodes,) float64; a sample goes left when ``x[f] <= threshold``.
        children_: (n_nodes, 2) int64 left and right child of each node, -1 for a leaf.
        leaf_cell_: (n_nodes,) int64 cell id of each leaf, -1 for an inner node. Cells are
            numbered left to right (depth first), so neighbouring cells get near ids.
        n_features_in_: observation width seen in ``fit``.

    Example:
        >>> import numpy as np
        >>> X = np.array([[0.0], [1.0], [2.0], [3.0]])
        >>> GridDiscretizer(min_transitions=2).fit(X).transform(X).tolist()
        [0, 0, 1, 1]
    """

    kind = "grid"

    _parameter_constraints: dict[str, list[Any]] = {  # noqa: RUF012  (scikit-learn's convention)
        "min_transitions": [Interval(Real, 0, None, closed="neither")],
        "n_cells": [Interval(Integral, 1, None, closed="left"), None],
    }

    def __init__(self, min_transitions: float = 10, n_cells: int | None = None) -> None:
        self.min_transitions = min_transitions
        self.n_cells = n_cells

    def fit(self, X: Any, y: Any = None, sample_weight: Any = None) -> GridDiscretizer:
        """Build the tree.

        Args:
            X: (n, dim) scaled observations.
            y: ignored.
            sample_weight: (n,) non-negative weights (e.g. ``n_total / n_sample`` when
                fitting on a subsample, so ``min_transitions`` counts real transitions).

        Returns:
            self.
        """
        self._validate_params()
        X, weights = self._validate_fit_input(X, sample_weight)
        min_w = float(self.min_transitions)
        max_cells = self.n_cells if self.n_cells is not None else np.inf

        features: list[int] = [-1]
        thresholds: list[float] = [0.0]
        children: list[list[int]] = [[-1, -1]]
        members: dict[int, np.ndarray] = {0: np.arange(len(X))}
        # Max-heap on weight; ties broken by node id so the build is deterministic.
        heap: list[tuple[float, int]] = [(-float(weights.sum()), 0)]
        n_leaves = 1
        while heap and n_leaves < max_cells:
            neg_w, node = heapq.heappop(heap)
            if -neg_w < 2 * min_w:
                break  # the heaviest cell cannot be split, so none can
            idx = members[node]
            split = self._best_split(X[idx], weights[idx], min_w)
            if split is None:
                continue
            feature, threshold, go_left = split
            features[node], thresholds[node] = feature, threshold
            del members[node]
            for side, child_idx in enumerate((idx[go_left], idx[~go_left])):
                child = len(features)
                features.append(-1)
                thresholds.append(0.0)
                children.append([-1, -1])
                children[node][side] = child
                members[child] = child_idx
                heapq.heappush(heap, (-float(weights[child_idx].sum()), child))
            n_leaves += 1

        self.split_feature_ = np.asarray(features, dtype=np.int64)
        self.split_threshold_ = np.asarray(thresholds, dtype=np.float64)
        self.children_ = np.asarray(children, dtype=np.int64).reshape(-1, 2)
        self.leaf_cell_ = self._number_leaves(self.children_)
        self.n_cells_ = int(n_leaves)
        cells = self._assign(X)
        total = np.bincount(cells, weights=weights, minlength=self.n_cells_)
        sums = np.stack(
            [
                np.bincount(cells, weights=weights * X[:, j], minlength=self.n_cells_)
                for j in range(X.shape[1])
            ],
            axis=1,
        )
        counts = np.bincount(cells, minlength=self.n_cells_)
        plain = np.stack(
            [
                np.bincount(cells, weights=X[:, j], minlength=self.n_cells_)
                for j in range(X.shape[1])
            ],
            axis=1,
        )
        # Zero-weight cells fall back to the plain mean of their samples.
        with np.errstate(invalid="ignore", divide="ignore"):
            self.cell_centers_ = np.where(
                total[:, None] > 0, sums / total[:, None], plain / np.maximum(counts, 1)[:, None]
            )
        return self

    @staticmethod
    def _best_split(
        x: np.ndarray, w: np.ndarray, min_w: float
    ) -> tuple[int, float, np.ndarray] | None:
        """Weighted-median split along the widest dimension leaving ``min_w`` on each side.

        Zero-weight samples are routed but never shape a split, so a weight of 0 is the
        same as leaving the sample out, and a weight of k the same as k copies.
        """
        counted = w > 0
        if not counted.any():
            return None
        xc, wc = x[counted], w[counted]
        extent = xc.max(axis=0) - xc.min(axis=0)
        for feature in np.argsort(-extent, kind="stable"):
            if extent[feature] <= 0:
                return None
            v = xc[:, feature]
            order = np.argsort(v, kind="stable")
            cum = np.cumsum(wc[order])
            median = v[order][min(int(np.searchsorted(cum, 0.5 * cum[-1])), len(v) - 1)]
            left = v <= median
            if left.all():  # the median is the maximum: put the ties on the right
                left = v < median
            left_w, right_w = wc[left].sum(), wc[~left].sum()
            if left_w < min_w or right_w < min_w:
                continue
            threshold = 0.5 * (float(v[left].max()) + float(v[~left].min()))
            return int(feature), threshold, x[:, feature] <= threshold
        return None

    @staticmethod
    def _number_leaves(children: np.ndarray) -> np.ndarray:
        leaf_cell = np.full(len(children), -1, dtype=np.int64)
        stack, next_cell = [0], 0
        while stack:
            node = stack.pop()
            left, right = children[node]
            if left < 0:
                leaf_cell[node] = next_cell
                next_cell += 1
            else:
                stack.extend((right, left))  # left is popped first
        return leaf_cell

    def _assign(self, X: np.ndarray) -> np.ndarray:
        node = np.zeros(len(X), dtype=np.int64)
        active = np.arange(len(X))
        while active.size:
            feature = self.split_feature_[node[active]]
            inner = feature >= 0
            active, feature = active[inner], feature[inner]
            if not active.size:
                break
            current = node[active]
            go_right = X[active, feature] > self.split_threshold_[current]
            node[active] = self.children_[current, go_right.astype(np.int64)]
        return self.leaf_cell_[node]
