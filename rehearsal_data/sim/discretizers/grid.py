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

from collections.abc import Callable, Sequence
from numbers import Integral, Real
from typing import Any

import numpy as np
from sklearn.utils._param_validation import Interval

from rehearsal_data.sim.discretizers.base import Discretizer

__all__ = ["GridDiscretizer"]

SplitFn = Callable[[np.ndarray, np.ndarray, float], "tuple[int, float, np.ndarray] | None"]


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

        tree = _TreeBuilder(X, weights, min_w, max_cells, self._best_split).build()
        self.split_feature_, self.split_threshold_, self.children_, self.leaf_cell_ = tree
        self.n_cells_ = int(self.leaf_cell_.max()) + 1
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


class _TreeBuilder:
    """Build the split tree in rounds, each round splitting many cells with array operations.

    The samples of every current cell form one contiguous segment of ``perm``. A round
    takes the cells to split (all splittable ones; with a cell limit, the heaviest —
    those within half of the heaviest's weight, most populated first — up to the
    limit), finds each one's widest dimension and weighted median with segment-wise
    reductions and one sort, and reorders each segment into its two halves. A cell whose
    widest dimension gives no valid split falls back to :meth:`GridDiscretizer._best_split`
    (which tries the other dimensions). Python work is per round (about the tree's
    depth), not per cell, so 10^5–10^6 cells take seconds.
    """

    def __init__(
        self, X: np.ndarray, w: np.ndarray, min_w: float, max_cells: float, split: SplitFn
    ) -> None:
        self.X, self.w, self.min_w, self.max_cells, self.split = X, w, min_w, max_cells, split

    def build(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        X, w = self.X, self.w
        n = len(X)
        self.perm = np.arange(n)
        # X and w kept in segment order, so a round reads its rows near-sequentially.
        self.xp, self.wp = X.copy(), w.copy()
        features, thresholds, kids = [np.array([-1])], [np.array([0.0])], [np.full((1, 2), -1)]
        n_nodes, n_leaves = 1, 1
        # Per round: the nodes split, their (left, right) children, features, thresholds.
        rounds: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        # The frontier: cells that may still split, as (node, segment start, end, weight).
        node, start, end = np.array([0]), np.array([0]), np.array([n])
        weight = np.array([float(w.sum())])
        while len(node) and n_leaves < self.max_cells:
            keep = weight >= 2 * self.min_w
            node, start, end, weight = node[keep], start[keep], end[keep], weight[keep]
            if not len(node):
                break
            chosen = np.arange(len(node))
            if np.isfinite(self.max_cells):
                heavy = np.flatnonzero(weight >= 0.5 * weight.max())
                heavy = heavy[np.lexsort((node[heavy], -weight[heavy]))]
                chosen = np.sort(heavy[: int(self.max_cells - n_leaves)])
            feat, thr, ok, n_left = self._split_segments(start[chosen], end[chosen])
            rest = np.setdiff1d(np.arange(len(node)), chosen)
            split_idx = chosen[ok]
            m = len(split_idx)
            if m:
                parents = node[split_idx]
                left_ids = n_nodes + 2 * np.arange(m)
                pairs = np.stack([left_ids, left_ids + 1], axis=1)
                features.append(np.full(2 * m, -1))
                thresholds.append(np.zeros(2 * m))
                kids.append(np.full((2 * m, 2), -1))
                rounds.append((parents, pairs, feat[ok], thr[ok]))
                n_nodes += 2 * m
                n_leaves += m
            # Children join the frontier; unsplit chosen cells leave it; the rest wait.
            seg_s, seg_e = start[split_idx], end[split_idx]
            mid = seg_s + n_left[ok]
            child_w = self._segment_weights(
                np.concatenate([seg_s, mid]), np.concatenate([mid, seg_e])
            )
            first_child = n_nodes - 2 * m
            node = np.concatenate(
                [node[rest], first_child + 2 * np.arange(m), first_child + 2 * np.arange(m) + 1]
            )
            start = np.concatenate([start[rest], seg_s, mid])
            end = np.concatenate([end[rest], mid, seg_e])
            weight = np.concatenate([weight[rest], child_w[:m], child_w[m:]])
        feature = np.concatenate(features).astype(np.int64)
        threshold = np.concatenate(thresholds).astype(np.float64)
        children = np.concatenate(kids).astype(np.int64)
        for parents, pairs, f, t in rounds:
            feature[parents], threshold[parents], children[parents] = f, t, pairs
        return feature, threshold, children, _number_leaves(children, rounds)

    def _segment_weights(self, start: np.ndarray, end: np.ndarray) -> np.ndarray:
        cum = np.concatenate([[0.0], np.cumsum(self.wp)])
        return cum[end] - cum[start]

    def _split_segments(
        self, start: np.ndarray, end: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Split each segment in two; reorders ``perm`` so the left half comes first.

        Returns:
            per segment: feature, threshold, whether it split, and the left half's size.
        """
        sizes = end - start
        k = len(start)
        seg = np.repeat(np.arange(k), sizes)
        pos = (
            np.arange(len(seg))
            - np.repeat(np.cumsum(sizes) - sizes, sizes)
            + np.repeat(start, sizes)
        )
        rows, xs, ws = self.perm[pos], self.xp[pos], self.wp[pos]
        counted = ws > 0
        firsts = np.cumsum(sizes) - sizes
        if counted.all():  # the usual case: no masked copies of the rows
            hi = np.maximum.reduceat(xs, firsts, axis=0)
            lo = np.minimum.reduceat(xs, firsts, axis=0)
        else:
            hi = np.maximum.reduceat(np.where(counted[:, None], xs, -np.inf), firsts, axis=0)
            lo = np.minimum.reduceat(np.where(counted[:, None], xs, np.inf), firsts, axis=0)
        extent = hi - lo
        feat = np.argmax(extent, axis=1)
        ok = extent[np.arange(k), feat] > 0
        v = xs[np.arange(len(seg)), feat[seg]]
        # Sort within segments with one float key: segment + position in [0, 0.5] of the
        # value within the segment's range (a 2-key lexsort costs twice as much).
        low, span = lo[np.arange(k), feat], np.where(ok, extent[np.arange(k), feat], 1.0)
        with np.errstate(invalid="ignore"):
            u = np.clip(np.nan_to_num((v - low[seg]) / span[seg]), 0.0, 1.0)
        order = np.argsort(seg + 0.5 * u, kind="stable")
        vs, wsorted = v[order], ws[order]
        cum = np.cumsum(wsorted)
        seg_total = np.add.reduceat(wsorted, firsts)
        before = cum[firsts] - wsorted[firsts]
        med_pos = np.searchsorted(cum, before + 0.5 * seg_total, side="left")
        med_pos = np.minimum(np.maximum(med_pos, firsts), firsts + sizes - 1)
        median = vs[med_pos]
        vmax = hi[np.arange(k), feat]
        strict = median >= vmax  # the median is the maximum: ties go right
        left = np.where(strict[seg], v < median[seg], v <= median[seg])
        lw = np.bincount(seg, weights=ws * left, minlength=k)
        rw = seg_total - lw
        ok &= (lw >= self.min_w) & (rw >= self.min_w)
        left_max = np.maximum.reduceat(np.where(left & counted, v, -np.inf), firsts)
        right_min = np.minimum.reduceat(np.where(~left & counted, v, np.inf), firsts)
        thr = 0.5 * (left_max + right_min)
        go_left = v <= thr[seg]
        # Segments the fast path could not split: the scalar search over every dimension.
        for s in np.flatnonzero(~ok & (extent.max(axis=1) > 0)):
            part = slice(firsts[s], firsts[s] + sizes[s])
            found = self.split(xs[part], ws[part], self.min_w)
            if found is not None:
                feat[s], thr[s], go_left[part] = found
                ok[s] = True
        # Reorder each split segment: left half first (stable), then right.
        key = 2 * seg + np.where(ok[seg], ~go_left, False)
        new = np.argsort(key, kind="stable")
        self.perm[pos], self.xp[pos], self.wp[pos] = rows[new], xs[new], ws[new]
        n_left = np.bincount(seg, weights=go_left & ok[seg], minlength=k).astype(np.int64)
        return feat, thr, ok, n_left


def _number_leaves(children: np.ndarray, rounds: Sequence[tuple[np.ndarray, ...]]) -> np.ndarray:
    """Cell id of each leaf, numbered left to right (depth first); -1 for inner nodes.

    Children are always created after their parent, round by round, so leaf counts go up
    the rounds in reverse and first cell ids come down them in order.
    """
    is_leaf = children[:, 0] < 0
    leaves = is_leaf.astype(np.int64)
    for parents, pairs, *_ in reversed(rounds):
        leaves[parents] = leaves[pairs[:, 0]] + leaves[pairs[:, 1]]
    first = np.zeros(len(children), dtype=np.int64)
    for parents, pairs, *_ in rounds:
        first[pairs[:, 0]] = first[parents]
        first[pairs[:, 1]] = first[parents] + leaves[pairs[:, 0]]
    return np.where(is_leaf, first, -1)
