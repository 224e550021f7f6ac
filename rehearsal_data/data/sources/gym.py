"""Collect transitions on a real env, run by a random policy or a saved SB3 model.

The env is what :mod:`~rehearsal_data.data.env_spec` resolves ``gym:SPEC`` to: a
registered Gymnasium id, or the user's own ``module:Class`` / ``module:factory``.

Every finished episode goes through the :class:`~rehearsal_data.data.recorder.Recorder`
into the store's episode writer, which makes it durable at once; so a crash loses at
most the episode in progress. The whole collection becomes one new version.

Budget: ``steps=N`` records exactly N transitions — the episode the budget cuts ends
with ``truncated=True`` — and ``episodes=N`` records N whole episodes. Seeding:
``reset(seed=seed)`` on the first episode only (later resets continue the env's RNG, as
Gymnasium intends), ``action_space.seed(seed)`` for the random policy, and torch's RNG
for a model's stochastic actions.

A model acts stochastically by default (``deterministic=False``): the simulator built
from the data needs several distinct actions per state, and a deterministic policy
revisits the same ones. Pass ``deterministic=True`` to record the policy's mode.

A policy trained on normalized observations sees them normalized, as in training, and the
dataset records the raw observations the env returned; loading the policy and its
normalizer is :mod:`rehearsal_data.data.policy`'s.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import gymnasium as gym

from rehearsal_data.data.env_spec import resolve_env
from rehearsal_data.data.policy import Policy, load_policy
from rehearsal_data.data.sources.base import (
    Advance,
    IngestOptions,
    IngestResult,
    no_progress,
    undo_new_dataset,
)
from rehearsal_data.errors import InputError, RehearsalError, StorageError, os_fault

if TYPE_CHECKING:
    from rehearsal_data.data.journal import EpisodeWriter
    from rehearsal_data.data.recorder import Recorder

__all__ = ["DEFAULT_STEPS", "collect"]

#: Steps recorded when neither ``steps`` nor ``episodes`` is given.
DEFAULT_STEPS = 1000


def collect(
    env_id: str, dataset: Path, options: IngestOptions, advance: Advance = no_progress
) -> IngestResult:
    """Run the policy on ``env_id`` and record every transition into ``dataset``.

    Args:
        env_id: what :mod:`~rehearsal_data.data.env_spec` resolves: a registered
            Gymnasium id (``"Hopper-v5"``), ``module:Class`` or ``module:factory``.
        dataset: the dataset folder; created with the env's spaces and id on first ingest.
        options: ``steps`` or ``episodes`` (neither: :data:`DEFAULT_STEPS` steps), ``policy``,
            ``algo``, ``deterministic``, ``vecnormalize``, ``seed``, ``keep_info``.
        advance: progress callback: one per step with ``steps``, one per episode with ``episodes``.

    Raises:
        InputError: bad budget, an env spec that names no env, bad policy, spaces that do not match the
            existing dataset — all found before any step is taken; or the env returned
            data its own spaces refuse (NaN, out of bounds).
        RehearsalError: the env or the policy raised; what was recorded before is kept.
    """
    from rehearsal_data.data.store import TransitionStore

    steps, episodes = options.steps, options.episodes
    if steps is not None and episodes is not None:
        raise InputError("--steps and --episodes: give one of them, not both")
    if steps is None and episodes is None:
        steps = DEFAULT_STEPS
    for flag, value in (("--steps", steps), ("--episodes", episodes)):
        if value is not None and value < 1:
            raise InputError(f"{flag} must be at least 1, got {value}")
    if options.seed is not None and options.seed < 0:
        raise InputError(f"--seed must be at least 0, got {options.seed}")

    env = resolve_env(env_id, flag="gym:").make()
    try:
        act, policy_info = load_policy(
            options.policy,
            env,
            options.algo,
            options.deterministic,
            options.seed,
            options.vecnormalize,
        )
        source = {
            "kind": "gym",
            "env_id": env_id,
            **policy_info,
            "seed": options.seed,
            **({"steps": steps} if steps is not None else {"episodes": episodes}),
        }
        if TransitionStore.exists(dataset):
            store = TransitionStore.open(dataset)
            store.check_spaces(env.observation_space, env.action_space, what=f"env {env_id}")
            return _record(env, store, source, options, act, advance)
        made: list[EpisodeWriter] = []
        # A new dataset goes again if the collection fails having recorded nothing. Under
        # the dataset's lock: two first ingests into one new folder make one dataset.
        with undo_new_dataset(dataset, keep=lambda: any(map(_recorded, made))):
            store = TransitionStore.open_or_create(
                dataset,
                env.observation_space,
                env.action_space,
                env_id=env_id,
                what=f"env {env_id}",
            )
            return _record(env, store, source, options, act, advance, made)
    finally:
        env.close()


def _record(
    env: gym.Env[Any, Any],
    store: Any,
    source: dict[str, Any],
    options: IngestOptions,
    act: Policy,
    advance: Advance,
    made: list[EpisodeWriter] | None = None,
) -> IngestResult:
    """Run the rollout into ``store`` as one version (see :func:`collect`)."""
    from rehearsal_data.data.recorder import Recorder

    env_id = source["env_id"]
    writer = store.writer(source=source, keep_info=options.keep_info)
    if made is not None:
        made.append(writer)
    try:
        # The writer commits on the way out even when the rollout fails: every
        # transition the env returned is real data, kept (see EpisodeWriter.close).
        with writer:
            recorder = Recorder(env, writer, keep_info=options.keep_info)
            _run(recorder, act, source.get("steps"), source.get("episodes"), options.seed, advance)
    except InputError as exc:  # the env returned data its own spaces refuse
        raise InputError(f"gym:{env_id}: {exc}; {writer.describe_kept()}") from exc
    except Exception as exc:
        fault = os_fault(exc)
        if fault is not None:  # the disk, not the env: a full disk, a read-only folder
            raise StorageError(
                f"{fault.message(str(store.path))}; {writer.describe_kept()}"
            ) from exc
        raise RehearsalError(
            f"gym:{env_id}: the env or policy failed ({type(exc).__name__}: {exc}); {writer.describe_kept()}"
        ) from exc
    # The writer's commit moved ``store`` to the new version: no need to reopen it.
    transitions, n_episodes = store.count()
    return IngestResult(
        dataset=str(store.path),
        version=store.version,
        added_transitions=writer.recorded_transitions,
        added_episodes=writer.recorded_episodes,
        transitions=transitions,
        episodes=n_episodes,
    )


def _recorded(writer: EpisodeWriter) -> bool:
    """Whether the writer committed or journaled any real transition."""
    return bool(writer.committed_versions or writer.pending_transitions)


def _run(
    recorder: Recorder,
    act: Policy,
    steps: int | None,
    episodes: int | None,
    seed: int | None,
    advance: Advance,
) -> None:
    """The plain rollout loop; the recorder sees every transition.

    When the step budget runs out inside an episode, ``flush_partial`` records that
    episode cut there, its last transition marked truncated. Progress is reported in
    chunks (at episode ends, or every 256 steps), not per step: a bar's update costs
    about as much as recording a step.
    """
    obs, _ = recorder.reset(seed=seed)
    taken = finished = unreported = 0
    while True:
        obs, _, terminated, truncated, _ = recorder.step(act(obs))
        taken += 1
        unreported += 1
        if steps is not None:
            if taken >= steps:
                recorder.flush_partial()
                advance(unreported)
                return
            if unreported >= 256 or terminated or truncated:
                advance(unreported)
                unreported = 0
        if terminated or truncated:
            finished += 1
            if episodes is not None:
                advance(1)
                if finished >= episodes:
                    return
            obs, _ = recorder.reset()
