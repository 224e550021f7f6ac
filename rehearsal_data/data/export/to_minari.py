"""A dataset version as a local Minari dataset, written by Minari itself (see :mod:`.export`)."""

from __future__ import annotations

import contextlib
import functools
import os
import shutil
import tempfile
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from gymnasium import spaces

from rehearsal_data.data.export.common import ExportResult, has_info, open_version
from rehearsal_data.data.schema import REQUIRED_COLUMNS, columns_from_arrow
from rehearsal_data.data.sources.base import Advance, no_progress
from rehearsal_data.data.sources.minari import datasets_root
from rehearsal_data.errors import InputError, RehearsalError

if TYPE_CHECKING:
    import gymnasium as gym

__all__ = ["export_minari"]

_MINARI_ID_FORM = "(namespace/)name-vN, e.g. rehearsal/pendulum-v0"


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
    store, version, transitions, episodes = open_version(ref)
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
    if has_info(store, version):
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
