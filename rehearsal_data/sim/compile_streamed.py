"""Compile past RAM: the compiler's steps over rows held on disk, never all in memory.

The in-memory compile (:mod:`rehearsal_data.sim.compiler`) holds every transition as
arrays (~200 bytes a Hopper-sized transition at its peak). This one keeps memory to
blocks of rows plus what the artifact's parts need whole (the fit sample, per-cell
arrays, the action index), and produces the same artifact, file for file:

1. **spill**: stream the dataset version once into raw column files (dataset order,
   the artifact's dtypes) in a scratch folder beside the output;
2. **fit**: the scaling over blocks of exactly the in-memory compile's size (so the sums
   round alike), the discretizer on the same seeded subsample gathered from the spill;
   ``cells="auto"`` scores each candidate on all the rows, block by block (its cells to a
   file, its per-cell distinct actions from one sort of 64-bit keys, 8 bytes a row);
3. **pass 1**: the cells of ``obs`` and ``next_obs`` to files, and the rows per cell;
4. **pass 2** (a counting sort): each block's rows written straight to their place in the
   preallocated, cell-sorted ``transitions/*.npy`` (each cell's rows keep dataset order,
   as the in-memory stable sort keeps them);
5. coverage and the action index read the sorted files in slices of whole cells.

Files are read with plain reads and written through short-lived maps, one block at a
time, so the pages a pass touches belong to the page cache, not to this process. Disk:
the scratch spill is about the artifact's size again, removed at the end.
"""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from rehearsal_data.data.spaces import action_dim, obs_dim
from rehearsal_data.errors import InputError
from rehearsal_data.sim.action_index import ActionIndex
from rehearsal_data.sim.artifact import TRANSITION_COLUMNS, cell_coverage, cell_slices
from rehearsal_data.sim.discretizers import AutoDiscretizer, Discretizer, make_discretizer
from rehearsal_data.sim.discretizers.auto import action_keys, count_distinct
from rehearsal_data.sim.scaling import Scaler

__all__ = [
    "BATCH_ROWS",
    "WRITE_ROWS",
    "Built",
    "NpyRows",
    "build_streamed",
    "fit_sample_rows",
    "new_discretizer",
]

#: Rows per block when fitting, scaling and assigning cells (both compiles: the scaling's
#: sums and the cells are computed over the same blocks, so they come out the same).
BATCH_ROWS = 65_536
#: Rows per block of the counting sort's writes: a block's rows land anywhere in the
#: output, so this bounds the pages one write maps (about 4 KiB a row at worst).
WRITE_ROWS = 16_384
#: The columns the compiler reads from its source, with their dtypes.
SOURCE_COLUMNS = {
    name: TRANSITION_COLUMNS[name] for name in TRANSITION_COLUMNS if "cell" not in name
}
Progress = Callable[[int], None]


@dataclass
class Built:
    """The parts of an artifact a compile made, before its manifest is written.

    ``columns`` is None when the transition files are already in the artifact folder.
    """

    columns: dict[str, np.ndarray] | None
    cell_offsets: np.ndarray
    scaler: Scaler
    discretizer: Any
    action_index: ActionIndex
    coverage: dict[str, np.ndarray]
    fit_transitions: int


def new_discretizer(config: Any) -> Any:
    """The unfitted discretizer a :class:`~rehearsal_data.sim.compiler.CompileConfig` asks for."""
    return make_discretizer(
        config.discretizer,
        config.cells,
        min_transitions=config.min_transitions,
        max_cells=config.max_cells,
        seed=config.seed,
    )


def fit_sample_rows(n: int, fit_sample: int, seed: int) -> tuple[np.ndarray, np.ndarray | None]:
    """The sorted rows the discretizer is fitted on, and their weights (None: all rows)."""
    if n > fit_sample:
        rng = np.random.default_rng(seed)
        rows = np.sort(rng.choice(n, size=fit_sample, replace=False))
        return rows, np.full(len(rows), n / len(rows))
    return np.arange(n), None


class NpyRows:
    """Rows of a ``.npy`` file (C order) read on demand with plain file reads.

    ``rows[a:b]`` is an array of those rows; nothing stays mapped or cached.
    """

    def __init__(self, path: Path) -> None:
        with path.open("rb") as fh:
            major, _ = np.lib.format.read_magic(fh)
            read_header = (
                np.lib.format.read_array_header_1_0
                if major == 1
                else np.lib.format.read_array_header_2_0
            )
            shape, fortran, dtype = read_header(fh)
            self.offset = fh.tell()
        if fortran:
            raise InputError(f"{path}: expected a C-ordered array")
        self.path, self.shape, self.dtype = path, tuple(shape), np.dtype(dtype)
        self.width = int(np.prod(self.shape[1:], dtype=np.int64))

    def __len__(self) -> int:
        return self.shape[0]

    def __getitem__(self, rows: slice) -> np.ndarray:
        start, stop, step = rows.indices(len(self))
        if step != 1:
            raise IndexError("NpyRows reads contiguous slices only")
        count = max(stop - start, 0)
        data = np.fromfile(
            self.path,
            dtype=self.dtype,
            count=count * self.width,
            offset=self.offset + start * self.width * self.dtype.itemsize,
        )
        return data.reshape((count, *self.shape[1:]))


def build_streamed(
    batches: Callable[[], Iterator[dict[str, np.ndarray]]],
    n: int,
    observation_space: spaces.Space[Any],
    action_space: spaces.Space[Any],
    config: Any,
    fitted: tuple[Scaler, Any, int] | None,
    directory: Path,
    progress: Progress | None = None,
) -> Built:
    """Compile ``n`` rows streamed by ``batches`` into ``directory``'s transition files.

    Args:
        batches: yields the source's rows in dataset order (the store's columns).
        n: how many rows it yields.
        observation_space, action_space: the data's spaces.
        config: the :class:`~rehearsal_data.sim.compiler.CompileConfig`.
        fitted: a parent's (scaler, discretizer, fit_transitions) to reuse, or None to fit.
        directory: the artifact's (temporary) folder; ``transitions/`` is written here,
            the scratch spill beside it.
        progress: called with the rows read, batch by batch.

    Returns:
        the artifact's parts (``columns`` None: the transitions are on disk).
    """
    widths = {"obs": obs_dim(observation_space), "next_obs": obs_dim(observation_space)}
    widths["action"] = action_dim(action_space)
    scratch = Path(
        tempfile.mkdtemp(prefix=f"{directory.name}.", suffix=".spill", dir=directory.parent)
    )
    try:
        spill = _spill(batches, n, widths, scratch, progress)
        if fitted is not None:
            scaler, discretizer, fit_transitions = fitted
            reused = False
        else:
            discrete = isinstance(action_space, spaces.Discrete)
            scaler, discretizer, reused = _fit(spill, n, config, discrete, scratch)
            fit_transitions = n
        counts = _assign(spill, n, scaler, discretizer, scratch, reuse_cells=reused)
        offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        out = directory / "transitions"
        out.mkdir()
        _counting_sort(spill, n, widths, offsets, scratch, out)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    sorted_rows = {name: NpyRows(out / f"{name}.npy") for name in TRANSITION_COLUMNS}
    coverage = cell_coverage(sorted_rows, offsets, scaler)
    action = sorted_rows["action"]
    index = ActionIndex.build_from(
        (
            scaler.transform_action(action[int(offsets[lo]) : int(offsets[hi])])
            for lo, hi in cell_slices(offsets, BATCH_ROWS)
        ),
        offsets,
        widths["action"],
    )
    return Built(None, offsets, scaler, discretizer, index, coverage, fit_transitions)


def _spill(
    batches: Callable[[], Iterator[dict[str, np.ndarray]]],
    n: int,
    widths: dict[str, int],
    scratch: Path,
    progress: Progress | None,
) -> dict[str, NpyRows]:
    """Write the source's rows, in dataset order and the artifact's dtypes, to ``.npy``
    files (appended batch by batch, the header written first for the known count)."""
    files = {name: scratch / f"{name}.npy" for name in SOURCE_COLUMNS}
    handles = {}
    try:
        for name, file in files.items():
            fh = file.open("wb")
            handles[name] = fh
            shape = (n, widths[name]) if name in widths else (n,)
            header = {"descr": np.dtype(SOURCE_COLUMNS[name]).str, "fortran_order": False}
            np.lib.format.write_array_header_1_0(fh, {**header, "shape": shape})
        filled = 0
        for batch in batches():
            m = len(batch["reward"])
            if filled + m > n:
                raise InputError(f"dataset: more rows than its count of {n}")
            for name, fh in handles.items():
                shape = (m, widths[name]) if name in widths else (m,)
                block = np.asarray(batch[name]).reshape(shape)
                np.ascontiguousarray(block.astype(SOURCE_COLUMNS[name], copy=False)).tofile(fh)
            filled += m
            if progress is not None:
                progress(m)
        if filled != n:
            raise InputError(f"dataset: read {filled} rows, its count says {n}")
    finally:
        for fh in handles.values():
            fh.close()
    return {name: NpyRows(file) for name, file in files.items()}


def _blocks(n: int, rows: int = BATCH_ROWS) -> Iterator[tuple[int, int]]:
    for start in range(0, n, rows):
        yield start, min(start + rows, n)


def _fit(
    spill: dict[str, NpyRows], n: int, config: Any, discrete: bool, scratch: Path
) -> tuple[Scaler, Any, bool]:
    """Fit the scaling and the discretizer as the in-memory compile does, on the spill.

    Returns:
        (scaler, discretizer, whether ``scratch/cell`` already holds every row's cell).
    """
    obs, action = spill["obs"], spill["action"]
    scaler = Scaler(method=config.scaling, discrete_actions=discrete)
    for start, stop in _blocks(n):
        scaler.partial_fit(obs[start:stop], action[start:stop])
    scaler.finish()
    discretizer = new_discretizer(config)
    rows, weight = fit_sample_rows(n, config.fit_sample, config.seed)
    picked = []
    for start, stop in _blocks(n):
        lo, hi = np.searchsorted(rows, [start, stop])
        if hi > lo:
            picked.append(obs[start:stop][rows[lo:hi] - start])
    x = scaler.transform_obs(np.concatenate(picked))
    del picked
    if not isinstance(discretizer, AutoDiscretizer):
        return scaler, discretizer.fit(x, sample_weight=weight), False
    scorer = _SpillScorer(spill, n, scaler, scratch / "cell.bin")
    discretizer.fit(x, sample_weight=weight, scorer=scorer)
    return scaler, discretizer, scorer.last is discretizer.discretizer_


class _SpillScorer:
    """The auto rule's scorer over the spill: each candidate's cells of every row (to
    ``cells_file``, kept for reuse) and its distinct actions per cell."""

    def __init__(self, spill: dict[str, NpyRows], n: int, scaler: Scaler, cells_file: Path):
        self.spill, self.total, self.scaler, self.cells_file = spill, n, scaler, cells_file
        self.last: Discretizer | None = None

    def __call__(self, candidate: Discretizer) -> tuple[np.ndarray, np.ndarray]:
        self.last = None
        n_cells = int(candidate.n_cells_)
        keys = np.empty(self.total, dtype=np.uint64)
        counts = np.zeros(n_cells, dtype=np.int64)
        bits = 1
        with self.cells_file.open("wb") as fh:
            for start, stop in _blocks(self.total):
                scaled = self.scaler.transform_obs(self.spill["obs"][start:stop])
                cells = np.asarray(candidate.transform(scaled), dtype=np.int64)
                cells.tofile(fh)
                keys[start:stop], bits = action_keys(
                    cells, self.spill["action"][start:stop], n_cells
                )
                counts += np.bincount(cells, minlength=n_cells)
        keys.sort()
        distinct = count_distinct(keys, bits, n_cells)
        self.last = candidate
        return counts, distinct


def _assign(
    spill: dict[str, NpyRows],
    n: int,
    scaler: Scaler,
    discretizer: Any,
    scratch: Path,
    reuse_cells: bool,
) -> np.ndarray:
    """Pass 1: the cells of ``obs`` (unless reused) and ``next_obs`` to ``scratch/cell.bin``
    and ``scratch/next_cell.bin``; returns the (n_cells,) rows per cell."""
    n_cells = int(discretizer.n_cells_)
    counts = np.zeros(n_cells, dtype=np.int64)
    targets = [("next_obs", "next_cell")] + ([] if reuse_cells else [("obs", "cell")])
    for name, target in targets:
        with (scratch / f"{target}.bin").open("wb") as fh:
            for start, stop in _blocks(n):
                scaled = scaler.transform_obs(spill[name][start:stop])
                cells = np.asarray(discretizer.transform(scaled), dtype=np.int64)
                cells.tofile(fh)
    for start, stop in _blocks(n):
        counts += np.bincount(_cells(scratch / "cell.bin", start, stop), minlength=n_cells)
    return counts


def _cells(file: Path, start: int, stop: int) -> np.ndarray:
    return np.fromfile(file, dtype=np.int64, count=stop - start, offset=start * 8)


def _counting_sort(
    spill: dict[str, NpyRows],
    n: int,
    widths: dict[str, int],
    offsets: np.ndarray,
    scratch: Path,
    out: Path,
) -> None:
    """Pass 2: write every row to its place in the cell-sorted ``out/<column>.npy``."""
    for name, dtype in TRANSITION_COLUMNS.items():
        shape = (n, widths[name]) if name in widths else (n,)
        created = np.lib.format.open_memmap(
            out / f"{name}.npy", mode="w+", dtype=dtype, shape=shape
        )
        del created  # the file exists at its full size; blocks are written below
    cursor = offsets[:-1].copy()
    for start, stop in _blocks(n, WRITE_ROWS):
        cells = _cells(scratch / "cell.bin", start, stop)
        order = np.argsort(cells, kind="stable")
        ordered = cells[order]
        first = np.flatnonzero(np.r_[True, ordered[1:] != ordered[:-1]])
        group = np.repeat(np.arange(len(first)), np.diff(np.r_[first, len(ordered)]))
        # Each row's place: its cell's next free row plus its rank among the block's
        # rows of that cell (dataset order within a cell, as a stable sort keeps it).
        dest = cursor[ordered] + (np.arange(len(ordered)) - first[group])
        cursor[ordered[first]] += np.diff(np.r_[first, len(ordered)])
        block: dict[str, np.ndarray] = {
            "cell": ordered,
            "next_cell": _cells(scratch / "next_cell.bin", start, stop)[order],
        }
        for name in SOURCE_COLUMNS:
            block[name] = spill[name][start:stop][order]
        for name, values in block.items():
            # A short-lived map per block: its pages go back to the page cache when it
            # closes (a shared map's dirty pages are written back by the kernel; no
            # msync per block, which would wait for the disk), so they never add up in
            # this process's memory.
            target = np.lib.format.open_memmap(out / f"{name}.npy", mode="r+")
            target[dest] = values
            del target
