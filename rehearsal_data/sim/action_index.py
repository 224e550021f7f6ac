"""For a cell and a proposed action, the nearest stored action taken from that cell.

A FAISS ``IndexIVFFlat`` whose inverted lists *are* the cells fits exactly: the stored
(scaled) actions are added to the list of the cell their observation lies in
(``add_core`` with the cell as the preassigned list, the artifact row as the id), and a
query searches only the list of the given cell (``search_preassigned`` with
``nprobe = 1``). The coarse quantizer is never consulted; it holds each cell's mean
action only so the index is a valid, trained IVF index on disk.

Distances are Euclidean (L2, **not squared**) between scaled actions.

Example:
    >>> import numpy as np
    >>> actions = np.array([[0.0], [1.0], [5.0]], dtype=np.float32)   # rows sorted by cell
    >>> index = ActionIndex.build(actions, cell_offsets=np.array([0, 2, 3]))
    >>> rows, dist = index.search(np.array([0, 1]), np.array([[0.9], [0.0]], dtype=np.float32))
    >>> rows[:, 0].tolist(), np.round(dist[:, 0], 3).tolist()
    ([1, 2], [0.1, 5.0])
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

import faiss
import numpy as np

from rehearsal_data.errors import InputError

__all__ = ["ActionIndex"]


class ActionIndex:
    """Nearest stored action per cell, batched, on FAISS.

    Args:
        index: an ``IndexIVFFlat`` (L2) with one inverted list per cell whose ids are
            artifact rows.
    """

    def __init__(self, index: faiss.IndexIVFFlat) -> None:
        if index.metric_type != faiss.METRIC_L2:
            raise InputError("the action index must use the L2 metric")
        index.nprobe = 1
        # Both the cells and the parallel loop over queries are chosen by us; searching
        # one list per query is cheap, so FAISS's per-query threads only add overhead for
        # small batches (the vector env's usual case).
        index.parallel_mode = 0
        self.index = index

    @property
    def n_cells(self) -> int:
        """The number of cells (inverted lists)."""
        return int(self.index.nlist)

    @property
    def dim(self) -> int:
        """The width of a (scaled) action."""
        return int(self.index.d)

    @property
    def ntotal(self) -> int:
        """The number of stored actions."""
        return int(self.index.ntotal)

    @classmethod
    def build(cls, scaled_actions: np.ndarray, cell_offsets: np.ndarray) -> ActionIndex:
        """Index actions already sorted by cell.

        Args:
            scaled_actions: (n, act_dim) float32, rows sorted by cell.
            cell_offsets: (n_cells + 1,) int64; rows of cell c are
                ``cell_offsets[c]:cell_offsets[c + 1]``.

        Returns:
            the index; row ids are positions in ``scaled_actions``.
        """
        x = np.ascontiguousarray(scaled_actions, dtype=np.float32)
        offsets = np.asarray(cell_offsets, dtype=np.int64)
        if x.ndim != 2 or offsets.ndim != 1 or len(offsets) < 2 or offsets[-1] != len(x):
            raise InputError(
                f"action index: expected (n, dim) actions and (n_cells + 1,) offsets ending at n, "
                f"got {x.shape} and {offsets.shape}"
            )
        return cls.build_from([x], offsets, x.shape[1])

    @classmethod
    def build_from(
        cls, chunks: Iterable[np.ndarray], cell_offsets: np.ndarray, dim: int
    ) -> ActionIndex:
        """Index actions sorted by cell, given as consecutive blocks of rows that each end
        on a cell boundary (a compile that does not hold all the rows at once); the same
        index as :meth:`build` on the blocks laid end to end.

        Args:
            chunks: (m_i, dim) float32 blocks, in row order, each ending where a cell ends.
            cell_offsets: (n_cells + 1,) int64 offsets of the whole table.
            dim: the width of a scaled action.
        """
        offsets = np.asarray(cell_offsets, dtype=np.int64)
        if offsets.ndim != 1 or len(offsets) < 2:
            raise InputError(f"action index: expected (n_cells + 1,) offsets, got {offsets.shape}")
        counts = np.diff(offsets)
        if np.any(counts < 0):
            raise InputError("action index: cell_offsets must be non-decreasing")
        n_cells = len(counts)
        quantizer = faiss.IndexFlatL2(dim)
        index = faiss.IndexIVFFlat(quantizer, dim, n_cells, faiss.METRIC_L2)
        index.is_trained = True
        index.own_fields = True
        # The IVF index owns (and frees) its quantizer now; `this` is SWIG's proxy handle,
        # which faiss's stubs do not declare.
        quantizer.this.disown()  # type: ignore[attr-defined]
        centroids = np.zeros((n_cells, dim), dtype=np.float32)
        start = 0
        for chunk in chunks:
            x = np.ascontiguousarray(chunk, dtype=np.float32)
            stop = start + len(x)
            lo = int(np.searchsorted(offsets, start, side="right")) - 1
            hi = int(np.searchsorted(offsets, stop, side="left"))
            if x.ndim != 2 or x.shape[1] != dim or stop > offsets[-1] or offsets[hi] != stop:
                raise InputError(
                    f"action index: a block of shape {x.shape} at row {start} does not end on a "
                    f"cell boundary of {offsets[-1]} rows of width {dim}"
                )
            if not len(x):
                continue
            # Each occupied cell's mean action (one contiguous run of rows per cell).
            occupied = lo + np.flatnonzero(counts[lo:hi] > 0)
            sums = np.add.reduceat(x.astype(np.float64), offsets[occupied] - start, axis=0)
            centroids[occupied] = sums / counts[occupied][:, None]
            cells = np.repeat(np.arange(lo, hi, dtype=np.int64), counts[lo:hi])
            ids = np.arange(start, stop, dtype=np.int64)
            index.add_core(len(x), faiss.swig_ptr(x), faiss.swig_ptr(ids), faiss.swig_ptr(cells))
            start = stop
        if start != offsets[-1]:
            raise InputError(
                f"action index: {start} rows given, cell_offsets end at {int(offsets[-1])}"
            )
        quantizer.add(centroids)
        return cls(index)

    def search(
        self, cells: np.ndarray, scaled_actions: np.ndarray, k: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        """The ``k`` stored actions nearest to each query, within its cell.

        Args:
            cells: (b,) int cell ids in ``[0, n_cells)``.
            scaled_actions: (b, act_dim) float32 proposed actions, scaled like the stored ones.
            k: neighbours per query.

        Returns:
            ``rows`` (b, k) int64 artifact rows, nearest first, and ``distances`` (b, k)
            float32 L2 distances (not squared). Where a cell holds fewer than ``k``
            actions the missing entries are row -1 and distance ``inf``.
        """
        cells = np.asarray(cells, dtype=np.int64).reshape(-1)
        xq = np.ascontiguousarray(scaled_actions, dtype=np.float32)
        if xq.ndim != 2 or xq.shape != (len(cells), self.dim):
            raise InputError(
                f"action index: expected ({len(cells)}, {self.dim}) actions for {len(cells)} "
                f"cells, got {xq.shape}"
            )
        if len(cells) and (cells.min() < 0 or cells.max() >= self.n_cells):
            raise InputError(
                f"action index: cell ids must lie in [0, {self.n_cells}), got "
                f"[{cells.min()}, {cells.max()}]"
            )
        if k < 1:
            raise InputError(f"action index: k must be at least 1, got {k}")
        if not len(cells):
            return np.zeros((0, k), dtype=np.int64), np.zeros((0, k), dtype=np.float32)
        list_nos = np.ascontiguousarray(cells.reshape(-1, 1))
        # IVFFlat's L2 results do not depend on coarse distances; zeros skip computing them.
        coarse = np.zeros((len(cells), 1), dtype=np.float32)
        # faiss's stubs declare the raw SWIG signature; at import faiss replaces it with
        # the numpy form search_preassigned(x, k, Iq, Dq) -> (D, I) (faiss/class_wrappers.py).
        search_preassigned: Any = self.index.search_preassigned
        sq_dist, rows = search_preassigned(xq, k, list_nos, coarse)
        missing = rows < 0
        dist = np.sqrt(np.maximum(sq_dist, 0.0)).astype(np.float32)
        dist[missing] = np.inf
        return rows.astype(np.int64, copy=False), dist

    def save(self, path: str | Path) -> None:
        """Write the index with ``faiss.write_index``."""
        faiss.write_index(self.index, str(path))

    @classmethod
    def load(cls, path: str | Path, *, mmap: bool = False) -> ActionIndex:
        """Read an index written by :meth:`save`.

        Args:
            path: the ``index.faiss`` file.
            mmap: map the inverted lists (the stored actions and their row ids) from the
                file instead of reading them into memory, so processes share them
                (FAISS's ``IO_FLAG_MMAP_IFC``, or ``IO_FLAG_MMAP`` on a FAISS without it;
                both serve ``IndexIVFFlat``, with the same search results).
        """
        flags = 0
        if mmap:
            flags = getattr(faiss, "IO_FLAG_MMAP_IFC", faiss.IO_FLAG_MMAP)
        try:
            index = faiss.read_index(str(path), flags)
        except RuntimeError as exc:
            raise InputError(
                f"{path}: not a FAISS index ({' '.join(str(exc).split())[:200]})"
            ) from None
        # read_index already returns the concrete class (and owns it; a downcast proxy
        # would not keep the memory alive).
        if not isinstance(index, faiss.IndexIVFFlat):
            raise InputError(f"{path}: expected a FAISS IndexIVFFlat, got {type(index).__name__}")
        return cls(index)
