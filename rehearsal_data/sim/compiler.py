"""Store snapshot + config → simulator artifact.

The steps (each seeded, so the same inputs give the same artifact):

1. stream the dataset version in batches into float32 arrays (the store's float64
   tables and pyarrow buffers are never held whole);
2. fit the per-dimension scaling (exact, over all rows) and the discretizer (on a
   seeded subsample of at most ``fit_sample`` rows, weighted so cell sizes count real
   transitions; with ``cells="auto"`` every candidate granularity is scored on all the
   rows, assigned in batches) — or reuse both from a parent artifact (warm start);
3. assign the cells of ``obs`` (kept from the auto rule's scoring of the chosen
   candidate, when it ran) and ``next_obs`` in batches;
4. sort the rows by cell (stable, so rows keep dataset order within a cell);
5. build the action index and the per-cell coverage arrays, and write the artifact.

That compile holds every transition in memory (about 1.7× the artifact's size at its
peak). A *streamed* compile (:mod:`rehearsal_data.sim.compile_streamed`) does the same
steps over rows spilled to disk, with a two-pass counting sort by cell instead of the
in-memory sort, and writes the very same artifact (same files, same id) in a fraction
of the memory. ``streamed=None`` (the default) picks it when the in-memory compile's
estimated peak (:func:`in_memory_estimate`) exceeds half the memory available.

Example::

    from rehearsal_data.data.store import TransitionStore
    from rehearsal_data.sim.compiler import CompileConfig, compile_sim

    store = TransitionStore.open("data/hopper")
    artifact = compile_sim(store, None, "runs/sim", CompileConfig(cells=2048))
"""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
import warnings
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from rehearsal_data.data.env_spec import episode_limit
from rehearsal_data.data.schema import REQUIRED_COLUMNS, columns_from_arrow
from rehearsal_data.data.spaces import (
    action_dim,
    check_same_spaces,
    check_supported,
    obs_dim,
    space_to_dict,
)
from rehearsal_data.errors import InputError
from rehearsal_data.sim.action_index import ActionIndex
from rehearsal_data.sim.artifact import (
    TRANSITION_COLUMNS,
    SimArtifact,
    artifact_id_for,
    cell_coverage,
    read_manifest,
    write_artifact,
)
from rehearsal_data.sim.compile_streamed import (
    BATCH_ROWS,
    Built,
    build_streamed,
    fit_sample_rows,
    new_discretizer,
)
from rehearsal_data.sim.discretizers import DISCRETIZERS, AutoDiscretizer
from rehearsal_data.sim.scaling import SCALING_METHODS, Scaler

__all__ = ["CompileConfig", "compile_arrays", "compile_sim", "in_memory_estimate"]

Progress = Callable[[int], None]
#: The in-memory compile's peak over the artifact's size (measured at 10M Hopper-sized
#: transitions: 1.4× with k-means cells, 1.6× with the 1M-cell grid; rounded up).
IN_MEMORY_PEAK_RATIO = 1.75


@dataclass(frozen=True)
class CompileConfig:
    """How to compile; ``rehearsal compile-sim``'s flags map 1:1 onto these fields.

    Args:
        discretizer: ``"kmeans"``, ``"grid"`` or ``"auto"`` (an auto-sized grid).
        cells: number of cells, or ``"auto"`` (granularity chosen by the rule in
            :mod:`rehearsal_data.sim.discretizers.auto`).
        scaling: ``"standard"`` (per-dimension standardization) or ``"none"``.
        seed: seed of every random choice (subsample, k-means).
        min_transitions: the grid's smallest cell; the auto rule's target mean cell size.
        max_cells: cap on the cells ``cells="auto"`` may pick (None: 4096 for k-means,
            none for the grid).
        fit_sample: the discretizer is fitted on at most this many rows.
    """

    discretizer: str = "kmeans"
    cells: int | str = "auto"
    scaling: str = "standard"
    seed: int = 0
    min_transitions: float = 10
    max_cells: int | None = None
    fit_sample: int = 1_000_000

    def __post_init__(self) -> None:
        if self.discretizer not in DISCRETIZERS:
            raise InputError(
                f"--discretizer must be one of {sorted(DISCRETIZERS)}, got {self.discretizer!r}"
            )
        if self.scaling not in SCALING_METHODS:
            raise InputError(
                f"--scaling must be one of {list(SCALING_METHODS)}, got {self.scaling!r}"
            )
        if self.cells != "auto":
            cells = self.cells
            if isinstance(cells, str) and cells.strip().isdigit():
                cells = int(cells)
            if isinstance(cells, bool) or not isinstance(cells, int) or cells < 1:
                raise InputError(
                    f"--cells must be a positive integer or 'auto', got {self.cells!r}"
                )
            object.__setattr__(self, "cells", cells)
        if self.discretizer == "auto" and self.cells != "auto":
            raise InputError(f"--discretizer auto picks the cells itself; got --cells {self.cells}")
        if not self.min_transitions > 0:
            raise InputError(f"--min-transitions must be positive, got {self.min_transitions}")
        if self.max_cells is not None and self.max_cells < 1:
            raise InputError(f"--max-cells must be a positive integer, got {self.max_cells}")
        if self.fit_sample < 1:
            raise InputError(f"--fit-sample must be a positive integer, got {self.fit_sample}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise InputError(f"--seed must be an integer >= 0, got {self.seed!r}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready fields."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> CompileConfig:
        """Build from :meth:`to_dict`'s output (unknown keys are refused)."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise InputError(
                f"compile config: unknown field(s) {unknown}; expected {sorted(known)}"
            )
        return cls(**data)


@dataclass
class _Source:
    """What the compiler reads: a row count, a way to stream them, and their provenance."""

    n: int
    batches: Callable[[], Iterator[dict[str, np.ndarray]]]
    observation_space: spaces.Space[Any]
    action_space: spaces.Space[Any]
    env_id: str | None
    fingerprint: str
    dataset: dict[str, Any]


def compile_sim(
    store: Any,
    version: int | None,
    out_dir: str | Path,
    config: CompileConfig | None = None,
    parent: SimArtifact | str | Path | None = None,
    *,
    refit: bool = False,
    batch_size: int = BATCH_ROWS,
    progress: Progress | None = None,
    streamed: bool | None = None,
) -> SimArtifact:
    """Compile a version of a :class:`~rehearsal_data.data.store.TransitionStore`.

    Args:
        store: the opened store.
        version: the dataset version (None: latest).
        out_dir: where the artifact goes: a new or empty directory, or one already holding
            the very same artifact (then it is returned as is, nothing is rewritten).
        config: how to compile (default :class:`CompileConfig()`).
        parent: a parent artifact (or its path) to warm-start from: its scaling and
            discretizer are reused, and its id is recorded.
        refit: with a parent, fit the scaling and the discretizer anew on this data
            (with the parent's compile options) instead of reusing them; the parent is
            still recorded. For a dataset that has outgrown the parent's cells.
        batch_size: rows per streamed batch.
        progress: called with the number of rows read, batch by batch.
        streamed: True: compile from rows spilled to disk, in bounded memory; False: in
            memory; None: streamed when :func:`in_memory_estimate` exceeds half the
            memory available now. The artifact is the same either way.

    Returns:
        the loaded artifact.

    Raises:
        InputError: an empty dataset, more cells than transitions, spaces that differ
            from the parent's, or an ``out_dir`` holding something else.
    """
    resolved = store.resolve(version)
    n, _ = store.count(resolved)

    widths = store.vector_widths()

    def batches() -> Iterator[dict[str, np.ndarray]]:
        for batch in store.scan(resolved, columns=list(REQUIRED_COLUMNS), batch_size=batch_size):
            yield columns_from_arrow(batch, widths)

    source = _Source(
        n=int(n),
        batches=batches,
        observation_space=store.observation_space,
        action_space=store.action_space,
        env_id=store.env_id,
        fingerprint=store.fingerprint(resolved),
        dataset={"path": str(Path(store.path).resolve()), "version": int(resolved)},
    )
    return _compile(
        source, Path(out_dir), config or CompileConfig(), parent, progress, refit, streamed
    )


def compile_arrays(
    columns: Mapping[str, np.ndarray],
    out_dir: str | Path,
    config: CompileConfig | None = None,
    *,
    observation_space: spaces.Space[Any],
    action_space: spaces.Space[Any],
    env_id: str | None = None,
    dataset: Mapping[str, Any] | None = None,
    parent: SimArtifact | str | Path | None = None,
    streamed: bool | None = None,
) -> SimArtifact:
    """Compile transitions given as numpy arrays (no store needed; for tests and notebooks).

    Args:
        columns: ``obs`` (n, obs_dim), ``action`` (n, act_dim) (or (n,) for Discrete),
            ``reward`` (n,), ``next_obs`` (n, obs_dim), ``terminated`` (n,), and optionally
            ``truncated`` (n,), ``episode_id`` (n,), ``step`` (n,).
        out_dir, config, parent, streamed: as for :func:`compile_sim`.
        observation_space, action_space: the spaces of the data.
        env_id: the source env's id, if any.
        dataset: provenance to record (``path``, ``version``); default ``{"path": None,
            "version": None}``. The fingerprint is the sha256 of the arrays.

    Returns:
        the loaded artifact.
    """
    check_supported(observation_space, action_space)
    cols = _check_columns(columns, obs_dim(observation_space), action_dim(action_space))
    digest = hashlib.sha256()
    for name in sorted(cols):
        digest.update(name.encode())
        digest.update(np.ascontiguousarray(cols[name]).tobytes())
    n = len(cols["reward"])

    def batches() -> Iterator[dict[str, np.ndarray]]:
        for start in range(0, n, BATCH_ROWS):
            yield {k: v[start : start + BATCH_ROWS] for k, v in cols.items()}

    source = _Source(
        n=n,
        batches=batches,
        observation_space=observation_space,
        action_space=action_space,
        env_id=env_id,
        fingerprint=f"arrays:{digest.hexdigest()}",
        dataset=dict(dataset) if dataset is not None else {"path": None, "version": None},
    )
    return _compile(source, Path(out_dir), config or CompileConfig(), parent, None, False, streamed)


def _compile(
    source: _Source,
    out_dir: Path,
    config: CompileConfig,
    parent: SimArtifact | str | Path | None,
    progress: Progress | None,
    refit: bool = False,
    streamed: bool | None = None,
) -> SimArtifact:
    check_supported(source.observation_space, source.action_space)
    if isinstance(parent, str | Path):
        parent = SimArtifact.load(parent)
    if source.n == 0:
        raise InputError(
            f"dataset {source.dataset.get('path')} holds no transitions; ingest some first"
        )
    if isinstance(config.cells, int) and parent is None and config.cells > source.n:
        raise InputError(
            f"--cells {config.cells} exceeds the {source.n} transitions in the dataset; use fewer cells"
        )
    if parent is not None:
        _check_parent(parent, source)
        # Warm start inherits the parent's compile options: its scaling and discretizer
        # are reused as they are (or, with refit, fitted anew with the same options), so
        # the manifest must describe those, not the flags.
        config = CompileConfig.from_dict(parent.manifest["config"])
    refit = bool(refit and parent is not None)
    artifact_id = artifact_id_for(
        source.fingerprint,
        config.to_dict(),
        parent.artifact_id if parent else None,
        refit=refit,
    )
    existing = _existing_artifact(out_dir, artifact_id)
    if existing is not None:
        return existing

    fitted = None
    if parent is not None and not refit:
        fit_transitions = int(
            parent.manifest.get("fit_transitions", parent.manifest["transitions"])
        )
        fitted = (parent.scaler, parent.discretizer, fit_transitions)
    od, ad = obs_dim(source.observation_space), action_dim(source.action_space)
    if streamed is None:
        streamed = in_memory_estimate(source.n, od, ad) > _available_memory() / 2
    with _atomic_directory(out_dir) as tmp:
        if streamed:
            built = build_streamed(
                source.batches,
                source.n,
                source.observation_space,
                source.action_space,
                config,
                fitted,
                tmp,
                progress,
            )
        else:
            built = _build_in_memory(source, config, fitted, progress)
        n_cells = int(built.discretizer.n_cells_)
        empty = int(np.sum(built.coverage["transitions"] == 0))
        if empty:
            warnings.warn(
                f"{empty} of {n_cells} cells hold no transitions (entering one ends an episode "
                "as a dead end); consider fewer cells",
                stacklevel=2,
            )
        manifest = {
            "artifact_id": artifact_id,
            "dataset": source.dataset,
            "dataset_fingerprint": source.fingerprint,
            "config": config.to_dict(),
            "discretizer": built.discretizer.kind,
            "spaces": {
                "observation": space_to_dict(source.observation_space),
                "action": space_to_dict(source.action_space),
            },
            "env_id": source.env_id,
            "max_episode_steps": episode_limit(source.env_id),
            "parent": parent.artifact_id if parent else None,
            "refit": refit,
            "fit_transitions": built.fit_transitions,
            "cells": n_cells,
            "transitions": source.n,
            "empty_cells": empty,
        }
        write_artifact(
            tmp,
            manifest=manifest,
            columns=built.columns,
            cell_offsets=built.cell_offsets,
            scaler=built.scaler,
            discretizer=built.discretizer,
            action_index=built.action_index,
            coverage=built.coverage,
        )
    del built
    return SimArtifact.load(out_dir)


def in_memory_estimate(n: int, obs_width: int, action_width: int) -> int:
    """Bytes the in-memory compile of ``n`` transitions is expected to peak at (about
    :data:`IN_MEMORY_PEAK_RATIO` times the artifact's transition table)."""
    row = 4 * (2 * obs_width + action_width) + 8 * 5 + 2  # the artifact's bytes a row
    return int(IN_MEMORY_PEAK_RATIO * row * n)


def _available_memory() -> int:
    """``MemAvailable`` from ``/proc/meminfo`` in bytes (Linux); unbounded elsewhere."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 2**62


def _build_in_memory(
    source: _Source,
    config: CompileConfig,
    fitted: tuple[Scaler, Any, int] | None,
    progress: Progress | None,
) -> Built:
    """Steps 1-5 of the module doc with every row in memory."""
    # 1. stream the rows into float32 arrays.
    cols = _read_all(source, progress)
    discrete = isinstance(source.action_space, spaces.Discrete)
    # 2. scaling and discretizer: fitted here, or the parent's.
    if fitted is not None:
        scaler, discretizer, fit_transitions = fitted
    else:
        fit_transitions = source.n
        scaler = Scaler(method=config.scaling, discrete_actions=discrete)
        for start in range(0, source.n, BATCH_ROWS):
            stop = start + BATCH_ROWS
            scaler.partial_fit(cols["obs"][start:stop], cols["action"][start:stop])
        scaler.finish()
        discretizer, obs_cells = _fit_discretizer(cols, scaler, config, source.n)
        if obs_cells is not None:
            cols["cell"] = obs_cells
        del obs_cells
    # 3. cells of obs and next_obs.
    for name, target in (("obs", "cell"), ("next_obs", "next_cell")):
        if target in cols:
            continue
        cols[target] = _assign_all(discretizer, scaler, cols[name])
    # 4. sort by cell, one column at a time to bound the extra memory to one column.
    order = np.argsort(cols["cell"], kind="stable")
    for name in TRANSITION_COLUMNS:
        cols[name] = cols[name][order]
    del order
    n_cells = int(discretizer.n_cells_)
    counts = np.bincount(cols["cell"], minlength=n_cells)
    cell_offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    # 5. coverage, action index. Coverage first: its temporaries and the index's copy of
    # the actions never coexist.
    coverage = cell_coverage(cols, cell_offsets, scaler)
    scaled_action = np.empty(cols["action"].shape, dtype=np.float32)
    for start in range(0, source.n, BATCH_ROWS):
        stop = start + BATCH_ROWS
        scaled_action[start:stop] = scaler.transform_action(cols["action"][start:stop])
    index = ActionIndex.build(scaled_action, cell_offsets)
    del scaled_action
    return Built(cols, cell_offsets, scaler, discretizer, index, coverage, fit_transitions)


def _fit_discretizer(
    cols: dict[str, np.ndarray], scaler: Scaler, config: CompileConfig, n: int
) -> tuple[Any, np.ndarray | None]:
    """Fit the discretizer; also returns the cells of every ``obs`` if they were computed.

    The fit sees at most ``fit_sample`` rows. With ``cells="auto"`` each candidate is
    scored on all ``n`` rows (each assigned once per candidate, in batches), so the rule
    counts distinct actions on the full data, not on the sample; the chosen candidate's
    cells are returned for reuse.
    """
    discretizer = new_discretizer(config)
    rows, weight = fit_sample_rows(n, config.fit_sample, config.seed)
    x = scaler.transform_obs(cols["obs"][rows])
    if not isinstance(discretizer, AutoDiscretizer):
        return discretizer.fit(x, sample_weight=weight), None
    last: list[tuple[Any, np.ndarray]] = []

    def score_cells(candidate: Any) -> np.ndarray:
        last.clear()  # one candidate's cells at a time
        cells = _assign_all(candidate, scaler, cols["obs"])
        last.append((candidate, cells))
        return cells

    # Distinct actions are counted on the stored actions, as the coverage counts them.
    discretizer.fit(x, sample_weight=weight, score_cells=score_cells, score_y=cols["action"])
    del x
    if last and last[0][0] is discretizer.discretizer_:
        return discretizer, last[0][1]
    return discretizer, None


def _assign_all(discretizer: Any, scaler: Scaler, obs: np.ndarray) -> np.ndarray:
    """Cell ids of every row of ``obs`` (unscaled), scaled and assigned in batches."""
    cells = np.empty(len(obs), dtype=np.int64)
    for start in range(0, len(obs), BATCH_ROWS):
        stop = start + BATCH_ROWS
        cells[start:stop] = discretizer.transform(scaler.transform_obs(obs[start:stop]))
    return cells


def _read_all(source: _Source, progress: Progress | None) -> dict[str, np.ndarray]:
    od, ad = obs_dim(source.observation_space), action_dim(source.action_space)
    n = source.n
    cols: dict[str, np.ndarray] = {
        "obs": np.empty((n, od), dtype=np.float32),
        "action": np.empty((n, ad), dtype=np.float32),
        "reward": np.empty(n, dtype=np.float64),
        "next_obs": np.empty((n, od), dtype=np.float32),
        "terminated": np.empty(n, dtype=bool),
        "truncated": np.empty(n, dtype=bool),
        "episode_id": np.empty(n, dtype=np.int64),
        "step": np.empty(n, dtype=np.int64),
    }
    filled = 0
    for batch in source.batches():
        m = len(batch["reward"])
        if filled + m > n:
            raise InputError(
                f"dataset {source.dataset.get('path')}: more rows than its count of {n}"
            )
        for name, arr in cols.items():
            arr[filled : filled + m] = np.asarray(batch[name]).reshape(
                arr[filled : filled + m].shape
            )
        filled += m
        if progress is not None:
            progress(m)
    if filled != n:
        raise InputError(
            f"dataset {source.dataset.get('path')}: read {filled} rows, its count says {n}"
        )
    return cols


def _check_columns(columns: Mapping[str, np.ndarray], od: int, ad: int) -> dict[str, np.ndarray]:
    required = ("obs", "action", "reward", "next_obs", "terminated")
    missing = [c for c in required if c not in columns]
    if missing:
        raise InputError(
            f"transitions: missing column(s) {', '.join(missing)}; expected {', '.join(required)}"
        )
    n = len(np.asarray(columns["reward"]).reshape(-1))
    shapes = {"obs": (n, od), "action": (n, ad), "next_obs": (n, od)}
    cols: dict[str, np.ndarray] = {}
    for name, shape in shapes.items():
        arr = np.asarray(columns[name], dtype=np.float64)
        arr = arr.reshape(shape) if arr.size == n * shape[1] else arr
        if arr.shape != shape:
            raise InputError(f"transitions: column {name} must have shape {shape}, got {arr.shape}")
        cols[name] = arr
    cols["reward"] = np.asarray(columns["reward"], dtype=np.float64).reshape(n)
    for name in ("obs", "action", "next_obs", "reward"):
        if not np.all(np.isfinite(cols[name])):
            row = int(np.flatnonzero(~np.isfinite(cols[name]).reshape(n, -1).all(axis=1))[0])
            raise InputError(f"transitions: column {name} holds NaN or inf (first at row {row})")
    cols["terminated"] = np.asarray(columns["terminated"], dtype=bool).reshape(n)
    cols["truncated"] = np.asarray(columns.get("truncated", np.zeros(n, bool)), dtype=bool).reshape(
        n
    )
    cols["episode_id"] = np.asarray(columns.get("episode_id", np.zeros(n)), dtype=np.int64).reshape(
        n
    )
    default_step = np.arange(n)
    cols["step"] = np.asarray(columns.get("step", default_step), dtype=np.int64).reshape(n)
    return cols


def _check_parent(parent: SimArtifact, source: _Source) -> None:
    check_same_spaces(
        (source.observation_space, source.action_space),
        (parent.observation_space, parent.action_space),
        lambda what, mine, theirs: (
            f"--parent {parent.path}: its {what} space {theirs} differs from the dataset's {mine}"
        ),
    )


def _existing_artifact(out_dir: Path, artifact_id: str) -> SimArtifact | None:
    """The artifact already in ``out_dir`` if it is this one; None if ``out_dir`` is free."""
    if not out_dir.exists():
        return None
    if not out_dir.is_dir():
        raise InputError(f"--out {out_dir}: exists and is not a directory")
    if not any(out_dir.iterdir()):
        return None
    try:
        found = read_manifest(out_dir).get("artifact_id")
    except InputError:
        found = None
    if found != artifact_id:
        raise InputError(
            f"--out {out_dir}: not empty and not this artifact (found id {str(found)[:12]}, compiling "
            f"{artifact_id[:12]}); choose a new directory (rehearsal never rewrites data)"
        )
    return SimArtifact.load(out_dir)


@contextmanager
def _atomic_directory(out_dir: Path) -> Iterator[Path]:
    """Yield a temporary sibling directory to write into, then rename it to ``out_dir``."""
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", suffix=".tmp", dir=out_dir.parent))
    try:
        yield tmp
        os.chmod(tmp, 0o755)  # mkdtemp makes it private; an artifact is meant to be shared
        if out_dir.exists():
            out_dir.rmdir()  # empty (checked before compiling); fails loudly otherwise
        os.replace(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
