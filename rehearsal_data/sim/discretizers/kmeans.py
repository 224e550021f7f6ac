"""k-means cells: each observation belongs to its nearest centroid.

The paper's discretizer. The centroids are fitted with FAISS's k-means rather than
scikit-learn's ``MiniBatchKMeans``: on 1M×11 observations and 2048 cells FAISS fits in
about 6 s where ``MiniBatchKMeans`` took 53 s on the same 2 cores, and both are seeded
(``benchmarks/compile_sim.py --kmeans-baseline``). FAISS trains on a seeded subsample of
``max_points_per_cell`` points per centroid: 64 rather than FAISS's 256 made a
4096-cell fit on 1M Hopper-like observations 4× faster (55 s → 13 s) for a 2.5% higher
mean squared distance to the centroids. Assignment is an exact nearest-centroid search,
batched: FAISS ``IndexFlatL2`` for :meth:`transform`, blocked matrix products
(:class:`~rehearsal_data.sim.nearest.NearestPoints`) for the simulator's per-step
:meth:`assign`; the two agree but on centres equally near to within float32 rounding.
"""

from __future__ import annotations

from numbers import Integral
from typing import Any

import faiss
import numpy as np
from sklearn.utils import check_random_state
from sklearn.utils._param_validation import Interval

from rehearsal_data.errors import InputError
from rehearsal_data.sim.discretizers.base import Discretizer
from rehearsal_data.sim.nearest import NearestPoints

__all__ = ["KMeansDiscretizer"]


class KMeansDiscretizer(Discretizer):
    """Cells are the Voronoi regions of ``n_cells`` k-means centroids.

    Args:
        n_cells: the number of cells (centroids). Must not exceed the number of samples.
        max_iter: k-means iterations.
        max_points_per_cell: FAISS fits on at most this many samples per centroid
            (a uniform, seeded subsample); the rest only get assigned.
        random_state: seed (int, ``RandomState`` or ``None``).

    Attributes:
        n_cells_: the number of cells.
        cell_centers_: (n_cells, n_features_in_) float32 centroids.
        n_iter_: k-means iterations run.
        n_features_in_: observation width seen in ``fit``.

    Example:
        >>> import numpy as np
        >>> X = np.array([[0.0], [0.1], [10.0], [10.1]])
        >>> d = KMeansDiscretizer(n_cells=2, random_state=0).fit(X)
        >>> cells = d.transform(X)
        >>> bool(cells[0] == cells[1] and cells[2] == cells[3] and cells[0] != cells[2])
        True
    """

    kind = "kmeans"

    _parameter_constraints: dict[str, list[Any]] = {  # noqa: RUF012  (scikit-learn's convention)
        "n_cells": [Interval(Integral, 1, None, closed="left")],
        "max_iter": [Interval(Integral, 1, None, closed="left")],
        "max_points_per_cell": [Interval(Integral, 1, None, closed="left")],
        "random_state": ["random_state"],
    }

    def __init__(
        self,
        n_cells: int = 8,
        *,
        max_iter: int = 20,
        max_points_per_cell: int = 64,
        random_state: Any = 0,
    ) -> None:
        self.n_cells = n_cells
        self.max_iter = max_iter
        self.max_points_per_cell = max_points_per_cell
        self.random_state = random_state

    def fit(self, X: Any, y: Any = None, sample_weight: Any = None) -> KMeansDiscretizer:
        """Fit the centroids.

        Args:
            X: (n, dim) scaled observations.
            y: ignored.
            sample_weight: (n,) non-negative weights, or None.

        Returns:
            self.

        Raises:
            InputError: when ``n_cells`` exceeds the number of samples.
        """
        self._validate_params()
        X, weights = self._validate_fit_input(X, sample_weight)
        if self.n_cells > len(X):
            raise InputError(
                f"--cells {self.n_cells} exceeds the {len(X)} transitions to discretize; "
                "use fewer cells"
            )
        seed = int(check_random_state(self.random_state).randint(2**31 - 1))
        x32 = np.ascontiguousarray(X, dtype=np.float32)
        if self.n_cells == 1:
            centers = np.average(x32, axis=0, weights=weights if weights.sum() > 0 else None)
            self.cell_centers_ = centers.reshape(1, -1).astype(np.float32)
        else:
            kmeans = faiss.Kmeans(
                x32.shape[1],
                int(self.n_cells),
                niter=int(self.max_iter),
                seed=seed,
                max_points_per_centroid=int(self.max_points_per_cell),
                # FAISS warns on stderr below 39 points per centroid; sparse data is a
                # legitimate input here (coverage reports it), not a misuse.
                min_points_per_centroid=1,
                verbose=False,
            )
            kmeans.train(x32, weights=np.ascontiguousarray(weights, dtype=np.float32))
            self.cell_centers_ = np.ascontiguousarray(kmeans.centroids, dtype=np.float32)
        self.n_cells_ = int(self.n_cells)
        self.n_iter_ = int(self.max_iter)  # FAISS runs every iteration (no early stop)
        return self

    def __getstate__(self) -> dict[str, Any]:
        # The cached centre search is rebuilt on demand; it holds a FAISS index (no pickle).
        state = dict(super().__getstate__())
        state.pop("_center_index", None)
        return state

    def _center_search(self, index: faiss.IndexFlatL2, X: np.ndarray) -> np.ndarray:
        if len(X) == 0:
            return np.zeros(0, dtype=np.int64)
        _, labels = index.search(np.ascontiguousarray(X, dtype=np.float32), 1)
        return labels[:, 0]

    def _new_center_index(self) -> faiss.IndexFlatL2:
        index = faiss.IndexFlatL2(self.cell_centers_.shape[1])
        index.add(self.cell_centers_)
        return index

    def _assign(self, X: np.ndarray) -> np.ndarray:
        return self._center_search(self._new_center_index(), X)

    def _assign_fast(self, X: np.ndarray) -> np.ndarray:
        # The simulator's calls: batches of moved observations every step. FAISS's flat
        # search scans the centres one query at a time (~50 ms for 1024 queries against
        # 4096 centres here); blocked matrix products with a float64 check of near-ties
        # give the float64 nearest centre in a fraction of that. Built on first use and
        # again after a refit.
        cached = getattr(self, "_center_index", None)
        if cached is None or cached[0] is not self.cell_centers_:
            cached = self._center_index = (self.cell_centers_, NearestPoints(self.cell_centers_))
        return cached[1](X)
