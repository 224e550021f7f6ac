"""Taking a dataset elsewhere: one version as a Parquet file, or as a local Minari dataset.

Both exports read one version of a :class:`~rehearsal_data.data.store.TransitionStore`
and write something new; neither ever overwrites or rewrites anything.

- :func:`export_parquet` writes the version's rows with the store's own columns
  (``episode_id, step, obs, action, reward, next_obs, terminated, truncated, source``,
  and ``info`` when the version kept infos) to one Parquet file, written under a
  temporary name and linked into place, so the file appears whole or not at all. The
  dataset's spaces and env id ride along in the file's key-value metadata. ``rehearsal
  ingest FILE.parquet`` reads it back as the same transitions.
- :func:`export_minari` writes a Minari dataset under ``MINARI_DATASETS_PATH`` with
  Minari's own :func:`minari.create_dataset_from_buffers`. A stored episode becomes a
  Minari episode of T steps and T+1 observations (``obs[0..T-1]`` then
  ``next_obs[T-1]``). Where an episode's observations do not follow on
  (``next_obs[t] != obs[t+1]``, or its steps skip), the T+1 layout cannot hold it, so
  it is split there into several Minari episodes: every transition is kept exactly, and
  no flag is invented (a piece ends with the flags its last transition had). ``rehearsal
  ingest minari:ID`` reads the transitions back.

Example:
    >>> from rehearsal_data.data.export import export_parquet
    >>> export_parquet("data/pendulum@1", "pendulum-v1.parquet").transitions
    1000
"""

from __future__ import annotations

import contextlib
import functools
import json
import os
import secrets
import shutil
import tempfile
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow.parquet as pq
from gymnasium import spaces

from rehearsal_data.data.schema import PARQUET_META_KEY, REQUIRED_COLUMNS, columns_from_arrow
from rehearsal_data.data.sources.base import Advance, no_progress
from rehearsal_data.data.sources.minari import datasets_root
from rehearsal_data.data.spaces import space_to_dict
from rehearsal_data.data.store import FORMAT, TransitionStore, parse_ref
from rehearsal_data.errors import InputError, RehearsalError

if TYPE_CHECKING:
    import gymnasium as gym

__all__ = ["PARQUET_META_KEY", "ExportResult", "export_minari", "export_parquet"]

_MINARI_ID_FORM = "(namespace/)name-vN, e.g. rehearsal/pendulum-v0"


@dataclass(frozen=True)
class ExportResult:
    """What an export wrote; ``to_json`` gives the public ``datasets export --json`` object.

    Attributes:
        dataset: the dataset's path.
        version: the version exported.
        transitions: transitions written.
        episodes: the dataset's episodes written.
        out: the Parquet file written, or None.
        minari_id: the Minari dataset id written, or None.
        minari_episodes: Minari episodes written (more than ``episodes`` when some were
            split where their observations do not follow on), or None.
        notes: remarks for the user.
    """

    dataset: str
    version: int
    transitions: int
    episodes: int
    out: str | None = None
    minari_id: str | None = None
    minari_episodes: int | None = None
    notes: tuple[str, ...] = field(default=())

    def to_json(self) -> dict[str, Any]:
        """The ``rehearsal datasets export --json`` fields (public: add, never rename)."""
        obj: dict[str, Any] = {
            "dataset": self.dataset,
            "version": self.version,
            "transitions": self.transitions,
            "episodes": self.episodes,
        }
        if self.out is not None:
            obj["out"] = self.out
        if self.minari_id is not None:
            obj["minari_id"] = self.minari_id
            obj["minari_episodes"] = self.minari_episodes
        return obj


def _open(ref: str | os.PathLike[str]) -> tuple[TransitionStore, int, int, int]:
    """The store, the resolved version and its (transitions, episodes); refuses an empty one."""
    path, requested = parse_ref(ref)
    store = TransitionStore.open(path)
    version = store.resolve(requested)
    transitions, episodes = store.count(version)
    if transitions == 0:
        raise InputError(
            f"{path}@{version}: the version holds no transitions; nothing to export "
            f"(versions are 0..{store.version}, version 0 is the empty table)"
        )
    return store, version, transitions, episodes


def _record(store: TransitionStore, version: int) -> dict[str, Any]:
    """What the dataset says about itself, for the export's metadata."""
    return {
        "format": FORMAT,
        "dataset": str(store.path),
        "version": version,
        "fingerprint": store.fingerprint(version),
        "env_id": store.env_id,
        "observation_space": space_to_dict(store.observation_space),
        "action_space": space_to_dict(store.action_space),
        "spaces_inferred": store.spaces_inferred,
    }


# -- Parquet ----------------------------------------------------------------------------


def _check_out(out: Path) -> None:
    if out.suffix.lower() != ".parquet":
        raise InputError(
            f"--out {str(out)!r}: expected a .parquet file name, got suffix {out.suffix!r}"
        )
    if out.exists() or out.is_symlink():
        raise InputError(
            f"--out {str(out)!r} already exists; rehearsal never overwrites (give a new file name)"
        )
    parent = out.parent
    if not parent.is_dir():
        raise InputError(f"--out {str(out)!r}: the folder {str(parent)!r} does not exist")


def _has_info(store: TransitionStore, version: int) -> bool:
    """Whether any row of ``version`` kept its info (the column is all null otherwise)."""
    return any(
        batch.column(0).null_count < batch.num_rows
        for batch in store.scan(version, columns=["info"])
    )


def export_parquet(
    ref: str | os.PathLike[str], out: str | os.PathLike[str], advance: Advance = no_progress
) -> ExportResult:
    """Write the rows of ``PATH[@VERSION]`` to a new Parquet file, with the store's columns.

    Vectors are ``fixed_size_list<float64>[width]`` columns (a ``Discrete`` action is one
    element holding the integer); ``info`` is written only when some row kept one. The
    file's key-value metadata ``rehearsal`` holds the dataset's path, version,
    fingerprint, env id and spaces as JSON. The file is written under a temporary name in
    the same folder and linked into place, so it appears whole or not at all, and an
    existing file is never replaced.

    Args:
        ref: the dataset, optionally ``@VERSION`` (default latest).
        out: the new file (``.parquet``); its folder must exist.
        advance: progress callback, called with the number of rows written.

    Raises:
        InputError: no dataset, an unknown or empty version, ``out`` exists, has another
            suffix, or its folder is missing (nothing is written).
    """
    out = Path(out)
    _check_out(out)
    store, version, transitions, episodes = _open(ref)
    names = [*REQUIRED_COLUMNS, "source"]
    if _has_info(store, version):
        names.append("info")
    # Not mkstemp: its 0600 mode would stay on the file; this one gets the umask's mode.
    tmp = out.parent / f".{out.name}.{secrets.token_hex(6)}.tmp"
    os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
    try:
        writer: pq.ParquetWriter | None = None
        meta = {PARQUET_META_KEY: json.dumps(_record(store, version)).encode()}
        written = 0
        try:
            for batch in store.scan(version, columns=names):
                if writer is None:
                    writer = pq.ParquetWriter(tmp, batch.schema.with_metadata(meta))
                writer.write_batch(batch)
                written += batch.num_rows
                advance(batch.num_rows)
        finally:
            if writer is not None:
                writer.close()
        if written != transitions:  # the store's own count disagrees with its rows
            raise RehearsalError(
                f"{store.path}@{version}: read {written} rows, the version records {transitions}"
            )
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        _link_new(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    return ExportResult(str(store.path), version, transitions, episodes, out=str(out))


def _link_new(tmp: Path, out: Path) -> None:
    """Put ``tmp`` at ``out`` atomically, failing rather than replacing an existing ``out``."""
    try:
        os.link(tmp, out)  # unlike rename, link refuses an existing target
    except FileExistsError:
        raise InputError(
            f"--out {str(out)!r} already exists; rehearsal never overwrites (give a new file name)"
        ) from None
    except OSError:  # a filesystem without hard links: rename, after checking once more
        if out.exists():
            raise InputError(
                f"--out {str(out)!r} already exists; rehearsal never overwrites "
                "(give a new file name)"
            ) from None
        os.rename(tmp, out)
    with contextlib.suppress(OSError):  # make the new name durable where the OS allows it
        dir_fd = os.open(out.parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)


# -- Minari -----------------------------------------------------------------------------


def _check_minari_id(dataset_id: str) -> str | None:
    """Minari's own check of an id, requiring the ``-vN``; returns the namespace (or None)."""
    from minari.dataset.minari_dataset import parse_dataset_id

    try:
        # Minari's pattern makes the version optional, then fails on int(None).
        namespace, _, _ = parse_dataset_id(dataset_id)
    except (ValueError, TypeError):
        raise InputError(
            f"--minari {dataset_id!r}: not a Minari dataset id (expected {_MINARI_ID_FORM}; "
            "letters, digits, '-' and '_', a namespace of two or more characters)"
        ) from None
    return namespace


def _env_for_spec(env_id: str | None) -> tuple[gym.Env[Any, Any] | None, str | None]:
    """The env to take Minari's env spec from, or None with a note saying why there is none."""
    if env_id is None:
        return None, None
    import gymnasium as gym

    try:
        return gym.make(env_id), None
    except Exception as exc:  # unregistered, a missing extra, a failing constructor: no spec
        return None, (
            f"env {env_id!r} cannot be made here ({type(exc).__name__}: "
            f"{' '.join(str(exc).split())}); the Minari dataset has no env spec"
        )


def _joined(parts: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    if len(parts) == 1:
        return parts[0]
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


@dataclass
class _Episodes:
    """Turns the store's rows, batch by batch, into Minari episode buffers."""

    observation_space: spaces.Box
    action_space: spaces.Box | spaces.Discrete
    split_episodes: int = 0
    pieces: int = 0
    rounded: int = 0
    #: The rows of the episode still going on, one part per batch (joined once it ends, so
    #: an episode spanning many batches is copied once, not once per batch).
    _pending: list[dict[str, np.ndarray]] = field(default_factory=list)

    def add(self, rows: dict[str, np.ndarray]) -> list[Any]:
        """Buffers of the episodes ``rows`` completes (the last one may go on in the next batch)."""
        done = rows["episode_id"] != rows["episode_id"][-1]  # a prefix: rows are in order
        if not done.any():
            self._pending.append(rows)
            return []
        parts = [*self._pending, {k: v[done] for k, v in rows.items()}]
        self._pending = [{k: v[~done] for k, v in rows.items()}]
        return self._buffers(_joined(parts))

    def finish(self) -> list[Any]:
        """Buffers of the last episode."""
        parts, self._pending = self._pending, []
        return self._buffers(_joined(parts)) if parts else []

    def _buffers(self, rows: dict[str, np.ndarray]) -> list[Any]:
        from minari.data_collector.episode_buffer import EpisodeBuffer

        n = rows["episode_id"].shape[0]
        if n == 0:
            return []
        # A piece starts at each new episode, and where the observations do not follow on.
        same_episode = rows["episode_id"][1:] == rows["episode_id"][:-1]
        follows = (
            same_episode
            & (rows["step"][1:] == rows["step"][:-1] + 1)
            & np.all(rows["next_obs"][:-1] == rows["obs"][1:], axis=1)
        )
        starts = np.flatnonzero(np.r_[True, ~follows])
        breaks = np.flatnonzero(same_episode & ~follows)
        self.split_episodes += np.unique(rows["episode_id"][breaks]).size
        self.pieces += starts.size
        ends = np.r_[starts[1:], n]
        out = []
        for a, b in zip(starts.tolist(), ends.tolist(), strict=True):
            observations = np.concatenate([rows["obs"][a:b], rows["next_obs"][b - 1 : b]])
            out.append(
                EpisodeBuffer(
                    observations=self._cast(observations, self.observation_space),
                    actions=self._cast(rows["action"][a:b], self.action_space),
                    rewards=rows["reward"][a:b].astype(np.float64),
                    terminations=rows["terminated"][a:b].astype(bool),
                    truncations=rows["truncated"][a:b].astype(bool),
                )
            )
        return out

    def _cast(self, values: np.ndarray, space: spaces.Box | spaces.Discrete) -> np.ndarray:
        """Rows of flat float64 vectors as the space's shape and dtype, counting rounded values."""
        if isinstance(space, spaces.Discrete):
            return values[:, 0].astype(np.int64)
        cast = values.reshape(values.shape[0], *space.shape).astype(space.dtype)
        self.rounded += int(np.count_nonzero(cast.reshape(values.shape) != values))
        return cast


@contextlib.contextmanager
def _minari_root(path: Path) -> Iterator[None]:
    """Point Minari at ``path`` for the duration (its API writes only under this variable)."""
    before = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(path)
    try:
        yield
    finally:
        if before is None:
            del os.environ["MINARI_DATASETS_PATH"]
        else:
            os.environ["MINARI_DATASETS_PATH"] = before


def export_minari(
    ref: str | os.PathLike[str], dataset_id: str, advance: Advance = no_progress
) -> ExportResult:
    """Write the transitions of ``PATH[@VERSION]`` as a new local Minari dataset.

    The dataset is made with :func:`minari.create_dataset_from_buffers` (Minari's default
    storage, no JPEG encoding) in a hidden folder under the Minari root and renamed into
    place at the end, so it appears whole or not at all; it never reaches the network.
    Its spaces are the store's (observations and actions cast to their dtype; a
    ``Discrete`` action becomes an int64). Its env spec is that of the store's env id
    when ``gym.make`` can make it here, else there is none (and a note says why).

    Each stored episode becomes one Minari episode, or several where its observations do
    not follow on (``next_obs[t] != obs[t+1]`` or a skipped step): Minari keeps T+1
    observations per episode of T steps, which cannot hold a jump, so the episode is
    split there and every transition is kept. Infos are not exported (Minari wants the
    reset's info too, which the store does not have); a note says so when there were some.

    Args:
        ref: the dataset, optionally ``@VERSION`` (default latest).
        dataset_id: the new Minari id, ``(namespace/)name-vN``.
        advance: progress callback, called with the number of rows read.

    Raises:
        InputError: no dataset, an unknown or empty version, a malformed id, or an id
            that already exists locally (nothing is written).
    """
    import minari  # heavy (jax); only when a Minari export is asked for

    namespace = _check_minari_id(dataset_id)
    root = datasets_root()
    if (root / dataset_id).exists():
        raise InputError(
            f"--minari {dataset_id!r}: a Minari dataset with this id already exists under "
            f"{str(root)!r}; rehearsal never overwrites (give a new id or version)"
        )
    store, version, transitions, episodes = _open(ref)
    obs_space, act_space = store.observation_space, store.action_space
    if not isinstance(obs_space, spaces.Box) or not isinstance(
        act_space, spaces.Box | spaces.Discrete
    ):  # the store refuses other spaces; this keeps the types honest
        raise RehearsalError(f"{store.path}: unexpected spaces {obs_space!r}, {act_space!r}")
    env, env_note = _env_for_spec(store.env_id)
    notes = [env_note] if env_note else []
    widths = store.vector_widths()
    names = list(REQUIRED_COLUMNS)
    builder = _Episodes(obs_space, act_space)
    root.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=".rehearsal-export-", dir=root))
    try:
        create = functools.partial(
            minari.create_dataset_from_buffers,
            dataset_id=dataset_id,
            env=env,
            observation_space=obs_space,
            action_space=act_space,
            algorithm_name="rehearsal datasets export",
            description=f"the transitions of the rehearsal dataset {str(store.path)!r} at "
            f"version {version} ({store.fingerprint(version)})",
            jpeg_encoding=False,
        )
        dataset: Any = None
        with _minari_root(staging), warnings.catch_warnings():
            # Minari nags about metadata an export cannot know (author, code permalink).
            warnings.filterwarnings("ignore", message=r".* is set to None", category=UserWarning)
            warnings.filterwarnings("ignore", message=r"env_spec is None", category=UserWarning)
            # One batch of episodes at a time: the first makes the dataset, the rest extend it.
            for batch in store.scan(version, columns=names):
                dataset = _write(dataset, builder.add(columns_from_arrow(batch, widths)), create)
                advance(batch.num_rows)
            _write(dataset, builder.finish(), create)
        target = root / dataset_id
        made = [p for p in target.parents if root in p.parents and not p.exists()]
        target.parent.mkdir(parents=True, exist_ok=True)
        try:
            os.rename(staging / dataset_id, target)  # fails if the id appeared meanwhile
        except OSError as exc:
            for p in made:  # deepest first: the namespace folders this export made
                with contextlib.suppress(OSError):
                    p.rmdir()
            raise InputError(
                f"--minari {dataset_id!r}: cannot create it under {str(root)!r} "
                f"({' '.join(str(exc).split())})"
            ) from None
        if namespace is not None:
            _register_namespace(namespace)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
        if env is not None:
            env.close()
    if builder.split_episodes:
        notes.append(
            f"{builder.split_episodes} episode(s) have observations that do not follow on "
            "(next_obs[t] != obs[t+1]) and were split there: "
            f"{builder.pieces} Minari episodes from {episodes}; every transition is kept"
        )
    if builder.rounded:
        notes.append(
            f"{builder.rounded} value(s) changed when cast to the spaces' dtypes "
            f"({_dtypes(obs_space, act_space)})"
        )
    if _has_info(store, version):
        notes.append(
            "the version's infos are not exported to Minari (the Parquet export keeps them)"
        )
    return ExportResult(
        str(store.path),
        version,
        transitions,
        episodes,
        minari_id=dataset_id,
        minari_episodes=builder.pieces,
        notes=tuple(notes),
    )


def _write(dataset: Any, buffers: list[Any], create: Callable[..., Any]) -> Any:
    """Add episode buffers to the Minari dataset, making it with the first ones."""
    if not buffers:
        return dataset
    if dataset is None:
        return create(buffer=buffers)
    dataset.update_dataset_from_buffer(buffers)
    return dataset


def _register_namespace(namespace: str) -> None:
    """Register a namespace new to the root, as ``create_dataset_from_buffers`` does."""
    from minari.namespace import create_namespace, list_local_namespaces

    if namespace not in list_local_namespaces():
        create_namespace(namespace)


def _dtypes(*spaces_: spaces.Space[Any]) -> str:
    return ", ".join(str(s.dtype) for s in spaces_ if isinstance(s, spaces.Box))
