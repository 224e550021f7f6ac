"""Run a trained policy on the system: ``rehearsal run``.

The policy is what ``ingest --policy`` takes — a ``rehearsal train`` run folder (its last
complete checkpoint), a checkpoint or ``RUN_DIR/best`` folder, an SB3 model zip, or
``"random"`` for a baseline — loaded by :func:`rehearsal_data.data.policy.load_policy`
with the observation normalizer it trained with, so it sees what it saw in training. It
acts deterministically (its mode) for ``episodes`` whole episodes, episode ``k`` reset
with ``seed + k`` as the trainer's evaluations are.

The env is opened once, for the whole run, and closed at the end, also on errors. On a
real system every one of these steps is a real trial; with ``record`` each is recorded,
as the trainer records its real phases: each finished episode is durable at once, and the
run is one new version of the dataset, its source the policy. A run that fails keeps
what it recorded before the failure.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rehearsal_data.data.env_spec import EnvLike, resolve_env
from rehearsal_data.data.policy import Policy, load_policy
from rehearsal_data.errors import InputError, RehearsalError

__all__ = ["DeployResult", "run_policy"]

#: Safety stop for an episode of an env that never ends one (it is cut there, truncated).
MAX_EPISODE_STEPS = 100_000


@dataclass(frozen=True)
class DeployResult:
    """What a run of the policy did.

    Attributes:
        env: the env's spec (or the factory's ``module:qualname``).
        policy: how the policy was loaded (path, run and checkpoint, algo, normalizer).
        seed: episode ``k`` was reset with ``seed + k``.
        returns: each episode's undiscounted return.
        lengths: each episode's steps.
        dataset: the dataset recorded into, or None.
        version: the version the run added, or None (not recording).
        transitions: the dataset's transitions in all after the run, or None.
    """

    env: str
    policy: dict[str, Any]
    seed: int
    returns: tuple[float, ...]
    lengths: tuple[int, ...]
    dataset: str | None = None
    version: int | None = None
    transitions: int | None = None

    @property
    def episodes(self) -> int:
        return len(self.returns)

    @property
    def steps(self) -> int:
        """Env steps taken: real trials, on a real system."""
        return int(sum(self.lengths))

    @property
    def mean_return(self) -> float:
        return float(np.mean(self.returns))

    @property
    def std_return(self) -> float:
        return float(np.std(self.returns))

    def to_json(self) -> dict[str, Any]:
        """The public object of ``rehearsal run --json``."""
        return {
            "env": self.env,
            "policy": self.policy,
            "seed": self.seed,
            "episodes": self.episodes,
            "steps": self.steps,
            "returns": list(self.returns),
            "lengths": list(self.lengths),
            "mean_return": self.mean_return,
            "std_return": self.std_return,
            "record": None
            if self.dataset is None
            else {
                "dataset": self.dataset,
                "version": self.version,
                "added_transitions": self.steps if self.version is not None else 0,
                "transitions": self.transitions,
            },
        }


def run_policy(
    policy: str,
    env: EnvLike,
    episodes: int,
    seed: int = 0,
    record: str | Path | None = None,
    algo: str | None = None,
    vecnormalize: str | None = None,
    on_episode: Callable[[int, float, int], None] | None = None,
) -> DeployResult:
    """Run ``policy`` on ``env`` for ``episodes`` deterministic episodes.

    Args:
        policy: a run folder, checkpoint or ``best/`` folder, an SB3 model zip, or
            ``"random"``.
        env: a spec (``Pendulum-v1``, ``module:Class``, ``module:factory``) or a factory.
        episodes: whole episodes to run (>= 1).
        seed: episode ``k`` resets with ``seed + k``; also seeds the policy.
        record: a dataset folder to record every transition into, as one new version
            (created with the env's spaces if it does not exist); None records nothing.
        algo, vecnormalize: as for ``ingest --policy`` (the SB3 class if it cannot be read
            from the zip; an SB3 ``VecNormalize`` pickle for a model from elsewhere).
        on_episode: called after each episode with its index, return and length.

    Raises:
        InputError: ``episodes < 1``, a seed outside gymnasium's range, an env spec that names no env, a policy that
            cannot be loaded or was made for other spaces than the env's, a dataset whose
            spaces are not the env's; all found before the first step.
        RehearsalError: the env or the policy failed during the run (what was recorded
            before is kept, and the message says where).
    """
    from rehearsal_data.data.recorder import Recorder
    from rehearsal_data.data.store import TransitionStore, parse_ref

    if episodes < 1:
        raise InputError(f"--episodes: expected an integer >= 1, got {episodes}")
    if not 0 <= seed <= 2**32 - 1 - episodes:  # gymnasium's reset takes 0 .. 2**32 - 1
        raise InputError(
            f"--seed: expected an integer from 0 to {2**32 - 1 - episodes}, got {seed}"
        )
    maker = resolve_env(env)
    if record is not None:
        path, version = parse_ref(str(record))
        if version is not None:
            raise InputError(
                f"--record {str(record)!r}: a run appends a new version; give the dataset "
                f"folder without '@VERSION' ({str(path)!r})"
            )
    real = maker.make()
    try:
        act, description = load_policy(
            policy,
            real,
            algo,
            deterministic=policy != "random",
            seed=seed,
            vecnormalize=vecnormalize,
        )
        if record is None:
            returns, lengths = _episodes(real, act, episodes, seed, on_episode)
            return DeployResult(maker.label, description, seed, returns, lengths)
        dataset = Path(record)
        if TransitionStore.exists(dataset):
            store = TransitionStore.open(dataset)
            store.check_spaces(
                real.observation_space, real.action_space, what=f"--env {maker.label}"
            )
        else:
            store = TransitionStore.create(
                dataset, real.observation_space, real.action_space, env_id=maker.label
            )
        source = {
            "kind": "run",
            "env_id": maker.label,
            **description,
            "seed": seed,
            "episodes": episodes,
        }
        writer = store.writer(source=source)
        try:
            with writer:
                recorder = Recorder(real, writer)
                returns, lengths = _episodes(recorder, act, episodes, seed, on_episode)
        except InputError as exc:  # the env returned data its own spaces refuse
            raise InputError(f"--env {maker.label}: {exc}; {writer.describe_kept()}") from exc
        except Exception as exc:
            raise RehearsalError(
                f"--env {maker.label}: the env or policy failed ({type(exc).__name__}: "
                f"{exc}); {writer.describe_kept()}"
            ) from exc
        transitions, _ = store.count()
        return DeployResult(
            maker.label,
            description,
            seed,
            returns,
            lengths,
            dataset=str(dataset),
            version=writer.committed_versions[-1] if writer.committed_versions else None,
            transitions=transitions,
        )
    finally:
        real.close()


def _episodes(
    env: Any,
    act: Policy,
    episodes: int,
    seed: int,
    on_episode: Callable[[int, float, int], None] | None,
) -> tuple[tuple[float, ...], tuple[int, ...]]:
    """The plain loop: ``episodes`` whole episodes; each one's return and length."""
    returns: list[float] = []
    lengths: list[int] = []
    for k in range(episodes):
        obs, _ = env.reset(seed=seed + k)
        total, t, done = 0.0, 0, False
        while not done and t < MAX_EPISODE_STEPS:
            obs, reward, terminated, truncated, _ = env.step(act(np.asarray(obs)))
            total += float(reward)
            done = bool(terminated or truncated)
            t += 1
        if not done and hasattr(env, "flush_partial"):
            env.flush_partial()  # the safety stop cut it: recorded as truncated there
        returns.append(total)
        lengths.append(t)
        if on_episode is not None:
            on_episode(k, total, t)
    return tuple(returns), tuple(lengths)
