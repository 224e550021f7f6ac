"""The compiled simulator on disk: a versioned, checksummed directory, no pickle.

Layout (every file but the manifest is listed in it with its sha256, and the manifest
carries the sha256 of its own content)::

    manifest.json          format, format_version, artifact_id, package_version, dataset,
                           config, spaces, env_id, max_episode_steps, parent, counts, files,
                           manifest_sha256
    transitions/*.npy      one array per column, rows sorted by the cell of ``obs``
    cell_offsets.npy       (n_cells + 1,) int64
    scaling.json           per-dimension mean and scale of observations and actions
    discretizer.json/.npz  the fitted discretizer (parameters as JSON, arrays as .npy members)
    index.faiss            the action index (``faiss.write_index``)
    coverage.npz           per-cell coverage arrays

The artifact id is the sha256 of the dataset fingerprint, the compile config, the
parent's id and the format version, so the same inputs give the same id (and, since
every step is seeded, the same files). Loading checks the manifest's own digest (over its
content, without that field: :func:`manifest_digest`), that the id is the one its inputs
give, and every file's sha256, so no byte of an artifact changes unseen. An artifact of
format version 1, made before manifests carried a digest, still loads, marked
``manifest_verified = False`` (its files are checked; recompile it to cover the manifest).

Loading memory-maps the transition arrays (``np.load(..., mmap_mode="r")``) and the
action index (FAISS's mmap flag), after each file's sha256 has been computed by streaming
it from disk (:func:`~rehearsal_data.data.integrity.sha256_file`, file reads, no array in
memory). So opening an artifact costs the checksums, not a private copy of the table, and
N processes stepping one artifact share its pages through the page cache. The mapped
arrays are read-only: an artifact is never changed in place. The checks cover the files as
they were at load; an artifact directory is never rewritten (the compiler writes a new
one and renames it into place), which is what makes mapping it safe.
``SimArtifact.load(path, mmap=False)`` reads everything into private memory instead.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterator, Mapping
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from gymnasium import spaces

from rehearsal_data.data.integrity import sha256_file
from rehearsal_data.data.spaces import space_from_dict
from rehearsal_data.errors import InputError
from rehearsal_data.sim.action_index import ActionIndex
from rehearsal_data.sim.discretizers import Discretizer, distinct_per_cell, read_npz, write_npz
from rehearsal_data.sim.scaling import Scaler

__all__ = [
    "COVERAGE_FIELDS",
    "FORMAT",
    "FORMAT_VERSION",
    "TRANSITION_COLUMNS",
    "SimArtifact",
    "artifact_id_for",
    "cell_coverage",
    "cell_slices",
    "manifest_digest",
    "read_manifest",
    "sha256_file",
    "write_artifact",
]

#: The ``format`` field every artifact's manifest carries.
FORMAT = "rehearsal.sim"
#: The newest format this code writes and reads; bumped on any incompatible change
#: (2: the manifest carries ``manifest_sha256``, required from this version on).
FORMAT_VERSION = 2
#: The manifest field holding the sha256 of the rest of the manifest.
DIGEST_FIELD = "manifest_sha256"
#: Transition columns, in ``transitions/<name>.npy``, with their dtypes.
TRANSITION_COLUMNS: dict[str, str] = {
    "obs": "float32",
    "action": "float32",
    "reward": "float64",
    "next_obs": "float32",
    "terminated": "bool",
    "truncated": "bool",
    "episode_id": "int64",
    "step": "int64",
    "cell": "int64",
    "next_cell": "int64",
}
#: Per-cell coverage arrays in ``coverage.npz``, each (n_cells,).
COVERAGE_FIELDS = (
    "transitions",  # int64 rows whose obs lies in the cell
    "distinct_actions",  # int64 distinct stored actions (exact match)
    "terminals",  # int64 rows that terminated
    "truncations",  # int64 rows the source env truncated
    "dead_ends",  # int64 non-terminal rows leading into a cell with no transitions
    "mean_reward",  # float64 (NaN for an empty cell)
    "radius",  # float64 largest scaled-obs distance from the cell's mean (NaN if empty)
)


def manifest_digest(manifest: dict[str, Any]) -> str:
    """The sha256 of a manifest's content without :data:`DIGEST_FIELD` (canonical JSON:
    sorted keys, no whitespace), so it does not depend on how the file is laid out."""
    content = {k: v for k, v in manifest.items() if k != DIGEST_FIELD}
    text = json.dumps(content, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


def artifact_id_for(
    dataset_fingerprint: str,
    config: dict[str, Any],
    parent_id: str | None,
    *,
    refit: bool = False,
    format_version: int = FORMAT_VERSION,
) -> str:
    """The artifact id: sha256 of the inputs that determine the artifact's content."""
    payload: dict[str, Any] = {
        "format": FORMAT,
        "format_version": format_version,
        "dataset_fingerprint": dataset_fingerprint,
        "config": config,
        "parent": parent_id,
    }
    if refit:  # only then, so the ids of plain and warm-started compiles stay as they were
        payload["refit"] = True
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


class SimArtifact:
    """A loaded simulator artifact. Make one with :meth:`load` (or the compiler).

    Attributes:
        path: the artifact directory.
        manifest: the parsed ``manifest.json``.
        artifact_id: its id (hex sha256). parent_id: the parent's id or None.
        observation_space, action_space: the spaces it was compiled for.
        env_id: the source env's id or None. max_episode_steps: its episode limit or None.
        obs: (n, obs_dim) float32, sorted by cell of ``obs``. action: (n, act_dim) float32
            (a Discrete action is one column holding the integer). reward: (n,) float64.
            next_obs: (n, obs_dim) float32. terminated, truncated: (n,) bool.
            episode_id, step: (n,) int64. cell, next_cell: (n,) int64.
        cell_offsets: (n_cells + 1,) int64; rows of cell c are
            ``cell_offsets[c]:cell_offsets[c + 1]``.
        scaler: the :class:`~rehearsal_data.sim.scaling.Scaler` (observations and actions).
        discretizer: the fitted :class:`~rehearsal_data.sim.discretizers.Discretizer`
            (it maps *scaled* observations to cells; :meth:`assign_cells` maps raw ones).
        action_index: the :class:`~rehearsal_data.sim.action_index.ActionIndex`.
        coverage: dict of per-cell arrays, see :data:`COVERAGE_FIELDS`.
    """

    def __init__(self, path: Path, manifest: dict[str, Any], *, mmap: bool = True) -> None:
        self.path = path
        self.manifest = manifest
        self.artifact_id: str = manifest["artifact_id"]
        self.parent_id: str | None = manifest.get("parent")
        self.env_id: str | None = manifest.get("env_id")
        self.max_episode_steps: int | None = manifest.get("max_episode_steps")
        self.observation_space: spaces.Space[Any] = space_from_dict(
            manifest["spaces"]["observation"]
        )
        self.action_space: spaces.Space[Any] = space_from_dict(manifest["spaces"]["action"])
        #: False for an artifact of format version 1 (no digest of the manifest to check).
        self.manifest_verified: bool = DIGEST_FIELD in manifest
        #: Whether the arrays and the index are memory-mapped (read-only) or private copies.
        self.mmap = mmap
        for name in TRANSITION_COLUMNS:
            setattr(self, name, _load_npy(path / "transitions" / f"{name}.npy", mmap))
        self.cell_offsets: np.ndarray = _load_npy(path / "cell_offsets.npy", mmap)
        self.scaler = Scaler.from_dict(_load_json(path / "scaling.json"))
        self.discretizer = Discretizer.load(path, "discretizer")
        self.action_index = ActionIndex.load(path / "index.faiss", mmap=mmap)
        self.coverage: dict[str, np.ndarray] = read_npz(path / "coverage.npz")
        self._check_consistent()

    # The transition arrays are set in __init__ by name; these annotations document them.
    obs: np.ndarray
    action: np.ndarray
    reward: np.ndarray
    next_obs: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    episode_id: np.ndarray
    step: np.ndarray
    cell: np.ndarray
    next_cell: np.ndarray

    @classmethod
    def load(cls, path: str | Path, *, mmap: bool = True) -> SimArtifact:
        """Open an artifact directory, verifying its format, its manifest's digest and id,
        and every file's sha256.

        Args:
            path: the artifact directory.
            mmap: memory-map the transition arrays and the action index (read-only,
                shared between processes); False reads them into private memory.

        Raises:
            InputError: not an artifact, a foreign or newer format (both versions named),
                a manifest that differs from its digest, a missing or corrupt file (named).
        """
        path = Path(path)
        manifest = read_manifest(path)
        for name, expected in sorted(manifest["files"].items()):
            file = path / name
            if not file.is_file():
                raise InputError(f"artifact {path}: file {name} listed in manifest.json is missing")
            if sha256_file(file) != expected:
                raise InputError(
                    f"artifact {path}: {name} is corrupt (sha256 differs from manifest.json); "
                    "recompile with rehearsal compile-sim"
                )
        return cls(path, manifest, mmap=mmap)

    @property
    def n_cells(self) -> int:
        """The number of cells."""
        return len(self.cell_offsets) - 1

    @property
    def n_transitions(self) -> int:
        """The number of stored transitions (rows)."""
        return len(self.reward)

    def scale_obs(self, obs: np.ndarray) -> np.ndarray:
        """(m, obs_dim) raw observations → (m, obs_dim) float32 scaled."""
        return self.scaler.transform_obs(obs)

    def scale_action(self, action: np.ndarray) -> np.ndarray:
        """(m, act_dim) raw actions → (m, act_dim) float32 scaled."""
        return self.scaler.transform_action(action)

    def assign_cells(self, obs: np.ndarray) -> np.ndarray:
        """(m, obs_dim) raw observations → (m,) int64 cell ids."""
        return self.discretizer.assign(self.scaler.transform_obs(obs))

    def search(
        self, cells: np.ndarray, scaled_actions: np.ndarray, k: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        """Nearest stored actions within each cell; see :meth:`ActionIndex.search`."""
        return self.action_index.search(cells, scaled_actions, k)

    def summary(self) -> dict[str, Any]:
        """The public JSON object of ``compile-sim --json`` (fields are added, never renamed)."""
        manifest = self.manifest
        return {
            "artifact_id": self.artifact_id,
            "path": str(self.path),
            "cells": self.n_cells,
            "transitions": self.n_transitions,
            "dataset": {
                "path": manifest["dataset"]["path"],
                "version": manifest["dataset"]["version"],
            },
            "parent": self.parent_id,
            "discretizer": manifest.get("discretizer"),
            "config": manifest["config"],
            "empty_cells": int((self.coverage["transitions"] == 0).sum()),
            "env_id": self.env_id,
            "max_episode_steps": self.max_episode_steps,
            "manifest_verified": self.manifest_verified,
        }

    def _check_consistent(self) -> None:
        n = len(self.reward)
        bad = [name for name in TRANSITION_COLUMNS if len(getattr(self, name)) != n]
        if bad or self.cell_offsets[-1] != n or self.action_index.ntotal != n:
            raise InputError(f"artifact {self.path}: arrays disagree on the number of transitions")
        if self.action_index.n_cells != self.n_cells or self.discretizer.n_cells_ != self.n_cells:
            raise InputError(
                f"artifact {self.path}: index, discretizer and cells disagree on n_cells"
            )

    def __repr__(self) -> str:
        return (
            f"SimArtifact({str(self.path)!r}, id={self.artifact_id[:12]}, cells={self.n_cells}, "
            f"transitions={self.n_transitions})"
        )


class ObsScaler(Protocol):
    """What :func:`cell_coverage` needs of a scaler (a :class:`.scaling.Scaler` is one)."""

    def transform_obs(self, obs: np.ndarray) -> np.ndarray: ...


def cell_coverage(
    columns: Mapping[str, Any],
    cell_offsets: np.ndarray,
    scaler: ObsScaler,
    batch: int = 65_536,
) -> dict[str, np.ndarray]:
    """The per-cell coverage arrays (:data:`COVERAGE_FIELDS`) of rows sorted by cell.

    Reads the columns only in slices of about ``batch`` rows (the cells' centres in
    slices of exactly ``batch`` rows, everything else in slices of whole cells), so a
    column may be an array on disk read slice by slice; the figures do not depend on
    how the rows are held.

    Args:
        columns: ``obs`` (n, obs_dim), ``action`` (n, act_dim), ``reward``, ``terminated``,
            ``truncated``, ``cell``, ``next_cell`` (n,), rows sorted by ``cell``: arrays, or
            anything sliced like one (``columns["obs"][a:b]`` gives an array).
        cell_offsets: (n_cells + 1,) int64.
        scaler: scales ``obs`` for the radius.

    Returns:
        dict of (n_cells,) arrays.
    """
    offsets = np.asarray(cell_offsets, dtype=np.int64)
    n, n_cells = int(offsets[-1]), len(offsets) - 1
    counts = np.diff(offsets).astype(np.int64)
    obs, cell = columns["obs"], columns["cell"]
    # Centres of each cell's scaled observations (summed in fixed slices of rows).
    sums = np.zeros((n_cells, obs.shape[1]))
    for start in range(0, n, batch):
        scaled = scaler.transform_obs(obs[start : start + batch]).astype(np.float64)
        c = np.asarray(cell[start : start + batch])
        for j in range(scaled.shape[1]):
            sums[:, j] += np.bincount(c, weights=scaled[:, j], minlength=n_cells)
    centers = sums / np.maximum(counts, 1)[:, None]
    reward_sum = np.zeros(n_cells)
    figures = {name: np.zeros(n_cells, dtype=np.int64) for name in _COUNTED}
    radius = np.full(n_cells, np.nan)
    # Everything else over slices of whole cells: a cell's rows are one contiguous run,
    # summed in row order as one pass over all the rows would.
    for lo, hi in cell_slices(offsets, batch):
        a, b = int(offsets[lo]), int(offsets[hi])
        if a == b:
            continue
        c = np.asarray(cell[a:b])
        local = c - lo
        terminated = np.asarray(columns["terminated"][a:b])
        leads_nowhere = (counts[np.asarray(columns["next_cell"][a:b])] == 0) & ~terminated
        k = hi - lo
        reward_sum[lo:hi] = np.bincount(local, weights=columns["reward"][a:b], minlength=k)
        for name, flags in (
            ("terminals", terminated),
            ("truncations", np.asarray(columns["truncated"][a:b])),
            ("dead_ends", leads_nowhere),
        ):
            figures[name][lo:hi] = np.bincount(local, weights=flags, minlength=k).astype(np.int64)
        figures["distinct_actions"][lo:hi] = distinct_per_cell(
            c, np.asarray(columns["action"][a:b]), n_cells
        )[lo:hi]
        scaled = scaler.transform_obs(obs[a:b]).astype(np.float64)
        dist = np.linalg.norm(scaled - centers[c], axis=1)
        occupied = np.flatnonzero(counts[lo:hi] > 0)
        radius[lo + occupied] = np.maximum.reduceat(dist, offsets[lo + occupied] - a)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_reward = reward_sum / counts
    return {
        "transitions": counts,
        "distinct_actions": figures["distinct_actions"],
        "terminals": figures["terminals"],
        "truncations": figures["truncations"],
        "dead_ends": figures["dead_ends"],
        "mean_reward": mean_reward,
        "radius": radius,
    }


#: The integer per-cell figures :func:`cell_coverage` counts slice by slice.
_COUNTED = ("distinct_actions", "terminals", "truncations", "dead_ends")


def cell_slices(cell_offsets: np.ndarray, rows: int) -> Iterator[tuple[int, int]]:
    """Consecutive ranges of whole cells ``[lo, hi)`` of about ``rows`` rows each (one
    cell larger than ``rows`` is a range of its own), covering every cell.

    Args:
        cell_offsets: (n_cells + 1,) int64 non-decreasing row offsets.
        rows: the rows wanted per range.
    """
    offsets = np.asarray(cell_offsets, dtype=np.int64)
    n_cells, lo = len(offsets) - 1, 0
    while lo < n_cells:
        hi = int(np.searchsorted(offsets, offsets[lo] + rows, side="right")) - 1
        hi = min(max(hi, lo + 1), n_cells)
        yield lo, hi
        lo = hi


def write_artifact(
    directory: Path,
    *,
    manifest: dict[str, Any],
    columns: Mapping[str, np.ndarray] | None,
    cell_offsets: np.ndarray,
    scaler: Scaler,
    discretizer: Discretizer,
    action_index: ActionIndex,
    coverage: dict[str, np.ndarray],
) -> None:
    """Write every file of an artifact into an empty ``directory``, the manifest last.

    Args:
        directory: an existing empty directory (the compiler writes into a temporary one
            and renames it, so a crash never leaves a half artifact under the final name).
        manifest: the manifest's fields except ``format``, ``format_version``,
            ``package_version`` and ``files``, which are filled in here.
        columns: every :data:`TRANSITION_COLUMNS` array, rows sorted by cell; or None
            when ``transitions/<name>.npy`` are already in ``directory`` (a streamed
            compile writes them in place).
        cell_offsets, scaler, discretizer, action_index, coverage: the other parts.
    """
    (directory / "transitions").mkdir(exist_ok=columns is None)
    written: list[Path] = []
    for name, dtype in TRANSITION_COLUMNS.items():
        file = directory / "transitions" / f"{name}.npy"
        if columns is not None:
            np.save(file, np.ascontiguousarray(columns[name], dtype=dtype), allow_pickle=False)
        elif not file.is_file():
            raise FileNotFoundError(f"write_artifact: {file} was not written")
        written.append(file)
    np.save(
        directory / "cell_offsets.npy", np.asarray(cell_offsets, dtype=np.int64), allow_pickle=False
    )
    written.append(directory / "cell_offsets.npy")
    scaling = directory / "scaling.json"
    scaling.write_text(json.dumps(scaler.to_dict(), indent=2, sort_keys=True) + "\n")
    written.append(scaling)
    written.extend(discretizer.save(directory, "discretizer"))
    action_index.save(directory / "index.faiss")
    written.append(directory / "index.faiss")
    write_npz(directory / "coverage.npz", {k: coverage[k] for k in COVERAGE_FIELDS})
    written.append(directory / "coverage.npz")
    full = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "package_version": _package_version(),
        **manifest,
        "files": {f.relative_to(directory).as_posix(): sha256_file(f) for f in sorted(written)},
    }
    full[DIGEST_FIELD] = manifest_digest(full)
    (directory / "manifest.json").write_text(json.dumps(full, indent=2, sort_keys=True) + "\n")


def read_manifest(path: Path) -> dict[str, Any]:
    """Read and check an artifact's ``manifest.json`` (format, version, digest and id),
    without the files.

    Raises:
        InputError: not an artifact, a foreign or newer format, or a manifest that is not
            what was written (its digest or its id differs).
    """
    manifest_path = path / "manifest.json"
    if not manifest_path.is_file():
        raise InputError(
            f"{path}: not a simulator artifact (no manifest.json); make one with rehearsal compile-sim"
        )
    manifest = _load_json(manifest_path)
    fmt, version = manifest.get("format"), manifest.get("format_version")
    if fmt != FORMAT:
        raise InputError(
            f"{manifest_path}: format is {fmt!r}, expected {FORMAT!r}; not a rehearsal simulator"
        )
    if not isinstance(version, int) or version < 1:
        raise InputError(
            f"{manifest_path}: format_version must be a positive integer, got {version!r}"
        )
    if version > FORMAT_VERSION:
        raise InputError(
            f"{manifest_path}: format_version {version} is newer than this rehearsal reads "
            f"(format_version {FORMAT_VERSION}); upgrade rehearsal or recompile the artifact"
        )
    required = ("artifact_id", "spaces", "files") + ((DIGEST_FIELD,) if version >= 2 else ())
    missing = [k for k in required if k not in manifest]
    if missing:
        raise InputError(f"{manifest_path}: missing field(s) {', '.join(missing)}")
    if version >= 2:
        _check_digest_and_id(manifest_path, manifest, version)
    return manifest


def _check_digest_and_id(manifest_path: Path, manifest: dict[str, Any], version: int) -> None:
    recompile = "recompile with rehearsal compile-sim"
    try:
        digest = manifest_digest(manifest)
    except ValueError:  # NaN or infinity, which rehearsal never writes
        digest = None
    if digest != manifest[DIGEST_FIELD]:
        raise InputError(
            f"{manifest_path}: corrupt ({DIGEST_FIELD} differs from the manifest's content); "
            f"{recompile}"
        )
    try:
        expected = artifact_id_for(
            manifest["dataset_fingerprint"],
            manifest["config"],
            manifest["parent"],
            refit=bool(manifest["refit"]),
            format_version=version,
        )
    except (KeyError, TypeError):
        expected = None
    if expected != manifest["artifact_id"]:
        raise InputError(
            f"{manifest_path}: artifact_id is not the one its dataset, config and parent "
            f"give; {recompile}"
        )


def _package_version() -> str:
    try:
        return version("rehearsal")
    except PackageNotFoundError:  # a source tree that was not installed
        return "0.0.0"


def _load_json(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: not readable JSON ({exc})") from None
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a JSON object, got {type(data).__name__}")
    return data


def _load_npy(path: Path, mmap: bool = False) -> np.ndarray:
    try:
        return np.load(path, mmap_mode="r" if mmap else None, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: not a readable .npy array ({exc})") from None
