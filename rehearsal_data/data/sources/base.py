"""What every source shares: the ingest options, the result, and checks on columns.

A source turns something foreign (a Gymnasium env, a Minari dataset, a Parquet/CSV log)
into transitions for the :class:`~rehearsal_data.data.store.TransitionStore`. Readers
(Minari, files) hand back a :class:`Transitions` block — plain numpy columns in the
store's layout — and the store validates it against its spaces in one atomic append.
"""

from __future__ import annotations

import json
import math
import shutil
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from rehearsal_data.data.schema import validate_columns
from rehearsal_data.killpoints import SimulatedKill

__all__ = [
    "Advance",
    "IngestOptions",
    "IngestResult",
    "Transitions",
    "commit_block",
    "infer_spaces",
    "info_to_json",
    "no_progress",
    "undo_new_dataset",
]

#: ``advance(n)`` moves a progress bar by n steps; sources call it as they go.
Advance = Callable[[int], None]


def no_progress(n: int = 1) -> None:
    """The progress callback that shows nothing."""


@dataclass(frozen=True)
class IngestOptions:
    """How to ingest one source; the CLI flags of ``rehearsal ingest`` map 1:1 onto fields.

    Attributes:
        steps: gym only: record exactly this many transitions.
        episodes: gym only: record this many whole episodes.
        policy: gym only: ``"random"`` or the path of a saved stable-baselines3 model (.zip).
        algo: gym only: the SB3 class of ``policy`` (ppo, a2c, sac, td3, dqn); None detects it.
        deterministic: gym only: act with the model's deterministic (mode) action.
        vecnormalize: gym only: the path of an SB3 ``VecNormalize`` pickle whose observation
            statistics ``policy`` was trained with (rl-zoo3's ``vecnormalize.pkl``).
            Loading it unpickles it: give only a file you trust.
        seed: gym only: seeds the first ``reset`` and the action space.
        env_id: files only: the Gymnasium env whose spaces the data must fit.
        mapping: files only: ``(file column(s), store field)`` pairs, see ``files.py``;
            the field ``done`` is a single done column, resolved by ``done_means``.
        constants: files only: ``(flag field, value)`` pairs, a flag that is the same on
            every row (``--map truncated=false``).
        done_means: files only: what the done column means: ``"terminated"``,
            ``"truncated"`` or ``"auto"`` (see :mod:`~rehearsal_data.data.sources.ticks`).
        max_episode_steps: files only: the episode limit ``done_means="auto"`` judges by.
        next_obs: files only: ``"column"`` (a next_obs column), ``"next-row"`` or
            ``"next-row-final"`` (derived from the next row, see ``ticks.py``).
        spaces_file: files only: a .toml/.json file declaring the spaces
            (:func:`~rehearsal_data.data.spaces_file.read_spaces_file`).
        keep_info: keep each step's info dict as JSON in the ``info`` column.
    """

    steps: int | None = None
    episodes: int | None = None
    policy: str = "random"
    algo: str | None = None
    deterministic: bool = False
    vecnormalize: str | None = None
    seed: int | None = None
    env_id: str | None = None
    mapping: tuple[tuple[str, str], ...] = ()
    constants: tuple[tuple[str, bool], ...] = ()
    done_means: str | None = None
    max_episode_steps: int | None = None
    next_obs: str = "column"
    spaces_file: str | None = None
    keep_info: bool = False


@dataclass(frozen=True)
class IngestResult:
    """What one ingest added; ``to_json`` gives the public ``ingest --json`` object."""

    dataset: str
    version: int
    added_transitions: int
    added_episodes: int
    transitions: int
    episodes: int
    notes: tuple[str, ...] = field(default=())

    def to_json(self) -> dict[str, Any]:
        """The ``rehearsal ingest --json`` fields (public: add, never rename)."""
        return {
            "dataset": self.dataset,
            "version": self.version,
            "added_transitions": self.added_transitions,
            "added_episodes": self.added_episodes,
            "transitions": self.transitions,
            "episodes": self.episodes,
            "notes": list(self.notes),
        }


@dataclass
class Transitions:
    """A block of transitions in the store's layout, as numpy columns.

    Attributes:
        episode_id: (n,) int64, the source's own episode key (the store renumbers).
        step: (n,) int64, 0-based index within the episode.
        obs: (n, obs_dim) float64.
        action: (n, act_dim) float64 (a Discrete action is one element holding the index).
        reward: (n,) float64.
        next_obs: (n, obs_dim) float64.
        terminated: (n,) bool.
        truncated: (n,) bool.
        info: (n,) object array of JSON strings (or None), or None when infos are not kept.
    """

    episode_id: np.ndarray
    step: np.ndarray
    obs: np.ndarray
    action: np.ndarray
    reward: np.ndarray
    next_obs: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    info: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.reward)

    @property
    def n_episodes(self) -> int:
        """Number of distinct episodes in the block."""
        return len(np.unique(self.episode_id))

    def columns(self) -> dict[str, Any]:
        """The block as a dict of columns, the form ``TransitionStore.append`` takes."""
        out: dict[str, Any] = {
            "episode_id": self.episode_id,
            "step": self.step,
            "obs": self.obs,
            "action": self.action,
            "reward": self.reward,
            "next_obs": self.next_obs,
            "terminated": self.terminated,
            "truncated": self.truncated,
        }
        if self.info is not None:
            out["info"] = self.info
        return out

    @staticmethod
    def concat(blocks: list[Transitions]) -> Transitions:
        """Join blocks whose episode ids are already distinct from each other."""
        if len(blocks) == 1:
            return blocks[0]
        keep_info = all(b.info is not None for b in blocks)
        return Transitions(
            episode_id=np.concatenate([b.episode_id for b in blocks]),
            step=np.concatenate([b.step for b in blocks]),
            obs=np.concatenate([b.obs for b in blocks]),
            action=np.concatenate([b.action for b in blocks]),
            reward=np.concatenate([b.reward for b in blocks]),
            next_obs=np.concatenate([b.next_obs for b in blocks]),
            terminated=np.concatenate([b.terminated for b in blocks]),
            truncated=np.concatenate([b.truncated for b in blocks]),
            info=np.concatenate([b.info for b in blocks]) if keep_info else None,
        )


def infer_spaces(
    block: Transitions, integer_actions: bool
) -> tuple[spaces.Box, spaces.Box | spaces.Discrete]:
    """Spaces for data that came without an env: what the data shows, nothing more.

    Observations get an unbounded ``Box``. Actions get a ``Box`` bounded by their observed
    range per dimension — or, when the file's action column is a single integer-typed
    column (``integer_actions``), a ``Discrete`` over the observed values
    (``Discrete(max + 1)`` when all are ≥ 0, else ``Discrete(max - min + 1, start=min)``).

    Args:
        block: finite transitions.
        integer_actions: whether the source typed the action as one integer column.
    """
    obs_dim = block.obs.shape[1]
    observation_space = spaces.Box(-np.inf, np.inf, shape=(obs_dim,), dtype=np.float64)
    if integer_actions and block.action.shape[1] == 1:
        lo, hi = int(block.action.min()), int(block.action.max())
        start = 0 if lo >= 0 else lo
        return observation_space, spaces.Discrete(hi - start + 1, start=start)
    low = block.action.min(axis=0)
    high = block.action.max(axis=0)
    return observation_space, spaces.Box(low=low, high=high, dtype=np.float64)


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, np.generic):
        return _jsonable(value.item())
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)  # JSON has no NaN/inf; keep the value readable
    if value is None or isinstance(value, bool | int | float | str):
        return value
    return repr(value)


def info_to_json(info: dict[str, Any]) -> str:
    """One step's info dict as a JSON string (numpy values become plain numbers/lists)."""
    return json.dumps(_jsonable(info), sort_keys=True)


@contextmanager
def undo_new_dataset(dataset: Path, keep: Callable[[], bool]) -> Iterator[None]:
    """Remove the dataset this block creates at ``dataset`` if the block fails, unless
    ``keep()`` says it holds something to keep (real transitions in its journal).

    Only what the block made goes: a folder that was not there is removed, an empty one
    that was is emptied again, one that held anything is not touched. So a refused or failed first ingest leaves no empty
    version-0 dataset behind to block or confuse the next one. A dataset another process
    committed to meanwhile (two first ingests into one new folder make one dataset, see
    ``TransitionStore.open_or_create``) is theirs too and stays; a simulated kill
    (:class:`~rehearsal_data.killpoints.SimulatedKill`) takes nothing back, as ``SIGKILL``
    would not.
    """
    dataset = Path(dataset)
    existed = dataset.exists() or dataset.is_symlink()
    was_empty = dataset.is_dir() and not any(dataset.iterdir())
    try:
        yield
    except SimulatedKill:
        raise
    except BaseException:
        # A folder that held anything before is never touched (the create refused it).
        if not keep() and (not existed or was_empty) and not _has_commits(dataset):
            if not existed:
                shutil.rmtree(dataset, ignore_errors=True)
            elif dataset.is_dir():
                for child in dataset.iterdir():
                    if child.is_dir() and not child.is_symlink():
                        shutil.rmtree(child, ignore_errors=True)
                    else:
                        child.unlink(missing_ok=True)
        raise


def _has_commits(dataset: Path) -> bool:
    """Whether ``dataset`` is a dataset with a committed version beyond its creation."""
    from rehearsal_data.data.store import TransitionStore

    try:
        return TransitionStore.exists(dataset) and TransitionStore.open(dataset).version > 0
    except Exception:  # half created: nothing in it to keep
        return False


def commit_block(
    dataset: Path,
    block: Transitions,
    observation_space: spaces.Space[Any],
    action_space: spaces.Space[Any],
    env_id: str | None,
    source: dict[str, Any],
    *,
    spaces_inferred: bool = False,
    notes: tuple[str, ...] = (),
) -> IngestResult:
    """Append a whole block as one version, creating the dataset if it does not exist.

    A new dataset is created only after the block has been validated against the spaces,
    so refused input leaves no empty dataset behind. An existing dataset's spaces must
    match the given ones (the store says how they differ).

    Raises:
        InputError: the block does not fit the spaces (nothing is written).
    """
    from rehearsal_data.data.store import TransitionStore

    where = str(source.get("path") or source.get("dataset_id") or dataset)
    columns = block.columns()
    if TransitionStore.exists(dataset):
        store = TransitionStore.open(dataset)
        # The spaces are the env's when --env gave them, not the file's: say whose they are.
        whose = f"env {env_id} (--env)" if source.get("spaces") == "env" else where
        store.check_spaces(observation_space, action_space, what=whose)
        version = store.append(columns, source=source)
    else:
        validate_columns(columns, observation_space, action_space, where=where)
        # The block is in memory and its files stay where they are: a first commit that
        # fails (a full disk) takes the dataset it created with it. Another ingest may
        # create it meanwhile: then this one appends to it.
        with undo_new_dataset(dataset, keep=lambda: False):
            store = TransitionStore.open_or_create(
                dataset,
                observation_space,
                action_space,
                env_id=env_id,
                spaces_inferred=spaces_inferred,
                what=where,
            )
            version = store.append(columns, source=source)
    transitions, episodes = store.count(version)
    return IngestResult(
        dataset=str(dataset),
        version=version,
        added_transitions=len(block),
        added_episodes=block.n_episodes,
        transitions=transitions,
        episodes=episodes,
        notes=notes,
    )
