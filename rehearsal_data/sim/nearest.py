"""The nearest of a fixed set of points to each of a batch of queries, exactly, on BLAS.

The simulator answers two nearest-neighbour questions per step for every episode of a
batch: which k-means centre a moved observation falls nearest (its cell), and which
stored transition of a crowded cell lies nearest in joint (action, observation) space.
Scanning the points one query at a time (FAISS's flat and inverted-list scans) costs
several nanoseconds a point; one matrix product per block of queries scores every
(query, point) pair at BLAS speed instead::

    |q - p|² = |q|² + (|p|² - 2 q·p)          # |q|² is the same for every p: argmin of the rest

The product runs in float32 on points centred on their mean (so the scores stay near the
distances' own size and their rounding small); each query's best and second-best scores
then say whether the float32 ranking can be trusted: when they differ by more than a
bound on the product's rounding, the best is the nearest in exact arithmetic too. The
few queries whose two best scores fall within that bound (near-ties) are decided again
by float64 distances over all points, where an exact tie goes to the lowest index. So
the answer is always the float64 nearest point, lowest index first on equal distances.
A batch of a few queries (under :data:`SCAN_PAIRS` pairs: a single env's step) takes
FAISS's flat scan for its best two instead, with the same check.

Memory is bounded: one block of scores holds at most :data:`BLOCK_SCORES` values, the
queries and the points being cut into blocks to fit.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["BLOCK_SCORES", "SCAN_PAIRS", "NearestPoints"]

#: Scores (float32) one block of the product may hold: 4 MB, about an L2/L3 cache's worth.
BLOCK_SCORES = 1 << 20
#: Below this many (query, point) pairs a batch takes FAISS's flat scan instead of the
#: products: for one query against 500 points the scan is several times faster.
SCAN_PAIRS = 1 << 13
#: Queries one block of the product takes at most.
QUERY_BLOCK = 256
#: float32's unit roundoff.
_EPS32 = 2.0**-24


class NearestPoints:
    """Exact nearest point for batches of queries, among ``points`` fixed at construction.

    Args:
        points: (n, dim) the points (float32 or float64 values; kept as float64).

    Example:
        >>> import numpy as np
        >>> near = NearestPoints(np.array([[0.0, 0.0], [1.0, 0.0], [5.0, 5.0]]))
        >>> near(np.array([[0.9, 0.1], [4.0, 4.0], [0.5, 0.0]])).tolist()   # 0.5: a tie
        [1, 2, 0]
    """

    def __init__(self, points: np.ndarray) -> None:
        points = np.asarray(points, dtype=np.float64)
        n, dim = points.shape
        self.points = points
        self.n_points, self.dim = n, dim
        self._mean = points.mean(axis=0) if n else np.zeros(dim)
        centred = points - self._mean
        # [-2·pᵀ; |p|²]: a query row [q, 1] times this is |p|² - 2 q·p, one GEMM for all;
        # zero rows pad it to a multiple of 4 (BLAS runs an odd inner size much slower).
        self._width = -(-(dim + 1) // 4) * 4
        lhs = np.zeros((self._width, n), dtype=np.float32)
        lhs[:dim] = -2.0 * centred.T
        lhs[dim] = np.einsum("ij,ij->i", centred, centred)
        self._scores_of = lhs
        #: FAISS flat index of the centred points, for batches of a few queries.
        self._flat: Any = None
        #: The rounding bound's factor (see __call__).
        self._bound = 4.0 * (dim + 3) * _EPS32

    def __call__(self, queries: np.ndarray) -> np.ndarray:
        """The index of each query's nearest point.

        Args:
            queries: (m, dim) float64 (or float32) queries.

        Returns:
            (m,) int64 indices into ``points``: the nearest by float64 distance, the lowest
            index among exactly equal distances.
        """
        q = np.asarray(queries, dtype=np.float64).reshape(-1, self.dim)
        m, n = len(q), self.n_points
        if m == 0 or n <= 1:
            return np.zeros(m, dtype=np.int64)
        centred = q - self._mean
        scan = m * n < SCAN_PAIRS
        if scan and m == 1:
            return self._one(q, centred)
        sq_norms = np.einsum("ij,ij->i", centred, centred)
        best, first, second = self._scan(centred, sq_norms) if scan else self._products(centred)
        # A bound on the float32 rounding of a score |p|² - 2 q·p (or of a distance, which
        # FAISS's scan may compute either way): the inputs rounded to float32 and a dot
        # product of dim + 1 terms, each at most (|q| + |p|)² <= (2|q| + |q - p|)² in
        # size, with |q - p|² = score + |q|² largest for the second best. Doubled for
        # margin, for the best and the second best alike: within it, the two may be in
        # either order.
        reach = 2.0 * np.sqrt(sq_norms) + np.sqrt(np.maximum(second + sq_norms, 0.0))
        unsure = np.flatnonzero(second - first <= self._bound * reach * reach)
        if len(unsure):
            best[unsure] = self._exact(q[unsure])
        return best

    def _one(self, q: np.ndarray, centred: np.ndarray) -> np.ndarray:
        """:meth:`__call__` for one query (a single env's step), its check in Python floats:
        for one query, each numpy call on a one-element array costs more than the scan."""
        dist, found = self._flat_search(centred)
        sq_norm = float(centred[0] @ centred[0])
        first, second = float(dist[0, 0]) - sq_norm, float(dist[0, 1]) - sq_norm
        reach = 2.0 * math.sqrt(sq_norm) + math.sqrt(max(second + sq_norm, 0.0))  # as above
        if second - first > self._bound * reach * reach:
            return found[0, :1].astype(np.int64)
        return self._exact(q)

    def _scan(
        self, centred: np.ndarray, sq_norms: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Best index and the best two scores of a few queries, from FAISS's flat scan
        (one query at a time: faster than a product for a handful of queries)."""
        dist, found = self._flat_search(centred)
        scores = dist.astype(np.float64) - sq_norms[:, None]
        return found[:, 0].astype(np.int64), scores[:, 0], scores[:, 1]

    def _flat_search(self, centred: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The two nearest centred points by FAISS's flat scan: (distances², indices)."""
        if self._flat is None:
            import faiss

            self._flat = faiss.IndexFlatL2(self.dim)
            self._flat.add(np.ascontiguousarray(self.points - self._mean, dtype=np.float32))
        return self._flat.search(np.ascontiguousarray(centred, dtype=np.float32), 2)

    def _products(self, centred: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Best index and the best two scores of each query, from blocked products."""
        m, n = len(centred), self.n_points
        best = np.zeros(m, dtype=np.int64)
        rows = np.zeros((m, self._width), dtype=np.float32)
        rows[:, : self.dim] = centred
        rows[:, self.dim] = 1.0
        first = np.full(m, np.inf, dtype=np.float32)
        second = np.full(m, np.inf, dtype=np.float32)
        # Blocks of at most QUERY_BLOCK queries (a thin product, few queries against many
        # points, runs far below BLAS speed), written into one buffer: a fresh array per
        # block would cost its page faults every time.
        query_block = min(m, QUERY_BLOCK)
        point_block = min(n, max(1, BLOCK_SCORES // query_block))
        buffer = np.empty(query_block * point_block, dtype=np.float32)
        for p0 in range(0, n, point_block):
            lhs = self._scores_of[:, p0 : p0 + point_block]
            for q0 in range(0, m, query_block):
                part = slice(q0, q0 + query_block)
                shape = (len(rows[part]), lhs.shape[1])
                scores = buffer[: shape[0] * shape[1]].reshape(shape)
                np.matmul(rows[part], lhs, out=scores)
                at = np.arange(len(scores))
                arg = scores.argmin(axis=1)
                low = scores[at, arg]
                scores[at, arg] = np.inf
                low2 = scores.min(axis=1)
                # Merge with the earlier point blocks; on equal scores the earlier block
                # (lower index) keeps the place and the pair counts as a near-tie.
                better = low < first[part]
                second[part] = np.where(
                    better, np.minimum(first[part], low2), np.minimum(second[part], low)
                )
                first[part] = np.where(better, low, first[part])
                best[part] = np.where(better, arg + p0, best[part])
        return best, first.astype(np.float64), second.astype(np.float64)

    def _exact(self, queries: np.ndarray) -> np.ndarray:
        """Float64 nearest for a few queries (argmin: the lowest index on equal distances)."""
        out = np.empty(len(queries), dtype=np.int64)
        step = max(1, BLOCK_SCORES // (self.n_points * self.dim))
        for s in range(0, len(queries), step):
            diff = self.points[None, :, :] - queries[s : s + step, None, :]
            out[s : s + step] = np.einsum("ijk,ijk->ij", diff, diff).argmin(axis=1)
        return out
