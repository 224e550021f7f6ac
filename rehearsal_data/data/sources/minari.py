"""A local Minari dataset, read episode by episode into the store's layout.

Minari keeps N+1 observations per episode of N steps (the reset observation first);
they become N transitions with ``obs = observations[:-1]`` and
``next_obs = observations[1:]``. Minari's infos also have N+1 entries (the reset's info
first), so transition t keeps ``infos[t + 1]`` — the info its ``step`` returned.

Only local data is read: the dataset is looked up under ``MINARI_DATASETS_PATH`` (or
``~/.minari/datasets``) with ``download=False``, so no network access is ever attempted.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from rehearsal_data.data.sources.base import (
    Advance,
    IngestOptions,
    IngestResult,
    Transitions,
    commit_block,
    info_to_json,
    no_progress,
)
from rehearsal_data.data.spaces import check_supported
from rehearsal_data.errors import InputError

__all__ = ["MinariData", "datasets_root", "ingest", "read_minari"]


@dataclass
class MinariData:
    """What a Minari source read.

    Attributes:
        block: every transition of every episode, in episode order.
        observation_space: the dataset's observation space (a Box).
        action_space: the dataset's action space (Box or Discrete).
        env_id: the id of the env the dataset was collected on, or None.
        source: the tag recorded with the version (kind, dataset id, path).
        notes: remarks for the user.
    """

    block: Transitions
    observation_space: spaces.Box
    action_space: spaces.Box | spaces.Discrete
    env_id: str | None
    source: dict[str, Any]
    notes: list[str]


def datasets_root() -> Path:
    """Where Minari keeps local datasets (``MINARI_DATASETS_PATH`` or ``~/.minari/datasets``)."""
    env = os.environ.get("MINARI_DATASETS_PATH")
    return Path(env) if env else Path.home() / ".minari" / "datasets"


def read_minari(
    dataset_id: str, keep_info: bool = False, advance: Advance = no_progress
) -> MinariData:
    """Read every episode and step of a local Minari dataset.

    Args:
        dataset_id: e.g. ``"mujoco/hopper/expert-v0"``.
        keep_info: keep each step's info as JSON in the ``info`` column.
        advance: progress callback, called with the number of steps read.

    Raises:
        InputError: the dataset is not found locally (naming the path searched), cannot be
            read, has unsupported spaces, or holds no steps.
    """
    root = datasets_root()
    if not dataset_id or not (root / dataset_id / "data").is_dir():
        raise InputError(
            f"minari dataset {dataset_id!r} not found under {str(root)!r} "
            "(set MINARI_DATASETS_PATH to the folder that holds it; rehearsal never downloads)"
        )
    import minari  # heavy import (jax); only when a Minari source is used

    try:
        dataset = minari.load_dataset(dataset_id, download=False)
    except (FileNotFoundError, ValueError, KeyError, OSError) as exc:
        raise InputError(
            f"minari dataset {dataset_id!r} cannot be read: {' '.join(str(exc).split())}"
        ) from None
    obs_space, act_space = dataset.observation_space, dataset.action_space
    try:
        check_supported(obs_space, act_space)
    except InputError as exc:
        raise InputError(f"minari dataset {dataset_id!r}: {exc}") from None
    env_spec = dataset.env_spec
    env_id = env_spec.id if env_spec is not None else None

    blocks: list[Transitions] = []
    notes: list[str] = []
    no_infos = False
    for index, episode in enumerate(dataset.iterate_episodes()):
        n = len(episode)
        if n == 0:
            continue
        observations = np.asarray(episode.observations, dtype=np.float64).reshape(n + 1, -1)
        actions = np.asarray(episode.actions, dtype=np.float64).reshape(n, -1)
        info = None
        if keep_info:
            info = _step_infos(episode.infos, n)
            no_infos = no_infos or not episode.infos
        blocks.append(
            Transitions(
                episode_id=np.full(n, index, dtype=np.int64),
                step=np.arange(n, dtype=np.int64),
                obs=observations[:-1],
                action=actions,
                reward=np.asarray(episode.rewards, dtype=np.float64).reshape(n),
                next_obs=observations[1:],
                terminated=np.asarray(episode.terminations, dtype=bool).reshape(n),
                truncated=np.asarray(episode.truncations, dtype=bool).reshape(n),
                info=info,
            )
        )
        advance(n)
    if not blocks:
        raise InputError(f"minari dataset {dataset_id!r} holds no steps (an empty source)")
    if no_infos:
        notes.append(f"minari dataset {dataset_id!r} records no infos; each kept info is '{{}}'")
    source = {
        "kind": "minari",
        "dataset_id": dataset_id,
        "path": str(root / dataset_id),
        "minari_version": str(dataset.minari_version),
        "env_id": env_id,
    }
    return MinariData(Transitions.concat(blocks), obs_space, act_space, env_id, source, notes)


def ingest(
    dataset_id: str, dataset: Path, options: IngestOptions, advance: Advance = no_progress
) -> IngestResult:
    """Append every transition of a local Minari dataset to ``dataset`` as one version.

    The dataset is created on first ingest with the Minari dataset's spaces and env id.

    Raises:
        InputError: see :func:`read_minari`; or the spaces differ from the existing dataset's.
    """
    data = read_minari(dataset_id, keep_info=options.keep_info, advance=advance)
    return commit_block(
        dataset,
        data.block,
        data.observation_space,
        data.action_space,
        data.env_id,
        data.source,
        notes=tuple(data.notes),
    )


def _step_infos(infos: dict[str, Any], n: int) -> np.ndarray:
    """Per-step JSON strings from Minari's dict of (n+1, ...) arrays, dropping the reset's entry."""
    out = np.empty(n, dtype=object)
    for t in range(n):
        out[t] = info_to_json(_index(infos, t + 1))
    return out


def _index(tree: Any, i: int) -> Any:
    if isinstance(tree, dict):
        return {k: _index(v, i) for k, v in tree.items()}
    return tree[i]
