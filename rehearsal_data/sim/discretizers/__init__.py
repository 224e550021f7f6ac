"""Discretizers: map scaled observations to integer cell ids (scikit-learn transformers).

``DISCRETIZERS`` maps each name used in configs and on the command line to its class;
:func:`make_discretizer` builds one from a :class:`~rehearsal_data.sim.compiler.CompileConfig`'s
fields.
"""

from __future__ import annotations

from typing import Any

from rehearsal_data.errors import InputError
from rehearsal_data.sim.discretizers.auto import (
    KMEANS_MAX_CELLS,
    AutoDiscretizer,
    distinct_per_cell,
)
from rehearsal_data.sim.discretizers.base import Discretizer, read_npz, write_npz
from rehearsal_data.sim.discretizers.grid import GridDiscretizer
from rehearsal_data.sim.discretizers.kmeans import KMeansDiscretizer

__all__ = [
    "DISCRETIZERS",
    "KMEANS_MAX_CELLS",
    "AutoDiscretizer",
    "Discretizer",
    "GridDiscretizer",
    "KMeansDiscretizer",
    "distinct_per_cell",
    "make_discretizer",
    "read_npz",
    "write_npz",
]

#: Discretizer name → class.
DISCRETIZERS: dict[str, type[Discretizer]] = {
    KMeansDiscretizer.kind: KMeansDiscretizer,
    GridDiscretizer.kind: GridDiscretizer,
    AutoDiscretizer.kind: AutoDiscretizer,
}


def make_discretizer(
    kind: str,
    cells: int | str,
    *,
    min_transitions: float = 10,
    max_cells: int | None = None,
    seed: int = 0,
) -> Discretizer:
    """Build an unfitted discretizer from the compile options.

    Args:
        kind: ``"kmeans"``, ``"grid"`` or ``"auto"`` (an auto-sized grid).
        cells: a number of cells, or ``"auto"`` (the rule of :mod:`.auto`).
        min_transitions: the grid's smallest cell, and the auto rule's target cell size.
        max_cells: cap on the number of cells for ``cells="auto"``.
        seed: random seed.

    Raises:
        InputError: for an unknown kind or a bad cell count.
    """
    if kind not in DISCRETIZERS:
        raise InputError(f"--discretizer must be one of {sorted(DISCRETIZERS)}, got {kind!r}")
    if cells == "auto" or kind == "auto":
        if kind == "auto" and cells != "auto":
            raise InputError(f"--discretizer auto picks the cells itself; got --cells {cells}")
        base = "kmeans" if kind == "kmeans" else "grid"
        return AutoDiscretizer(
            base=base, target_per_cell=min_transitions, max_cells=max_cells, random_state=seed
        )
    n_cells = _cell_count(cells)
    if kind == "kmeans":
        return KMeansDiscretizer(n_cells=n_cells, random_state=seed)
    return GridDiscretizer(min_transitions=min_transitions, n_cells=n_cells)


def _cell_count(cells: Any) -> int:
    try:
        n = int(cells)
    except (TypeError, ValueError):
        raise InputError(f"--cells must be a positive integer or 'auto', got {cells!r}") from None
    if n < 1 or str(n) != str(cells).strip():
        raise InputError(f"--cells must be a positive integer or 'auto', got {cells!r}")
    return n
