"""The envs a run trains on, as SB3 VecEnvs sharing one normalizer.

- the real env: ``n_envs`` instances opened **once for the run** (:class:`RealEnvs`; on
  hardware each is a connection) of the env ``--env`` names (an id or spec, see
  :mod:`~rehearsal_data.data.env_spec`; :func:`make_gym_env`) or an env factory
  (:func:`make_env`). Each real phase wraps them in the data wing's
  :class:`~rehearsal_data.data.recorder.Recorder` writing into that phase's
  :class:`~rehearsal_data.data.journal.EpisodeWriter`, in a ``DummyVecEnv`` (no
  subprocesses: the machines this runs on have few cores and the recorder's journal is
  per process), then ``VecMonitor`` (episode returns) and the shared normalizer. Between
  phases the first instance serves evaluation, unrecorded (the phase's cut episode was
  recorded truncated at the phase's end); the instances are closed with the run;
- the simulator: the batched :class:`~rehearsal_data.sim.sb3_vec.SB3VecEnv` (one index
  query per batch), ``VecMonitor``, the shared normalizer.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import (
    DummyVecEnv,
    VecEnv,
    VecEnvWrapper,
    VecMonitor,
    VecNormalize,
)

from rehearsal_data.data.env_spec import resolve_env
from rehearsal_data.data.journal import EpisodeWriter
from rehearsal_data.data.recorder import Recorder
from rehearsal_data.data.spaces import check_same_spaces
from rehearsal_data.sim.coverage import cell_coverage
from rehearsal_data.sim.options import SimEnvConfig
from rehearsal_data.sim.sb3_vec import SB3VecEnv
from rehearsal_data.train.normalize import SharedNormalizer

__all__ = [
    "EnvSource",
    "RealEnvs",
    "SimEnvs",
    "check_env_spaces",
    "make_env",
    "make_gym_env",
    "recorded_env_id",
    "spaces_only_env",
]

#: What names the real system: an id or spec string, or a factory returning a gymnasium.Env.
EnvSource = str | Callable[[], Any]


def recorded_env_id(sim: str | None, dataset: str | None) -> tuple[str, str] | None:
    """The env id a run's simulator artifact, else its dataset, was made from, and which.

    ``None`` when neither is given or neither names an env (data ingested from files
    without ``--env``). A user who compiled a simulator from ``gym:Reacher-v5`` data need
    not say ``--env Reacher-v5`` again.
    """
    from rehearsal_data.data.store import TransitionStore, parse_ref
    from rehearsal_data.sim.artifact import read_manifest

    if sim is not None:
        env_id = read_manifest(Path(sim)).get("env_id")
        if env_id:
            return str(env_id), f"--sim {sim}"
    if dataset is not None:
        path, _ = parse_ref(dataset)
        if TransitionStore.exists(path):
            env_id = TransitionStore.open(path).env_id
            if env_id:
                return env_id, f"--dataset {dataset}"
    return None


def make_gym_env(env_id: str) -> gym.Env[Any, Any]:
    """The real env ``--env`` names: a Gymnasium id, ``module:Class`` or ``module:factory``.

    Resolved by :func:`rehearsal_data.data.env_spec.resolve_env`, as every command's env is.

    Raises:
        InputError: the spec names no env rehearsal can use.
        RehearsalError: the env's constructor raised.
    """
    return resolve_env(env_id, flag="--env ").make()


def make_env(env: EnvSource, name: str | None = None) -> gym.Env[Any, Any]:
    """One instance of the real env: :func:`make_gym_env` for a string, else the factory's
    env, resolved and checked by :mod:`~rehearsal_data.data.env_spec` as a spec's is.

    Args:
        env: an env id or spec, or a factory returning a ``gymnasium.Env``.
        name: how messages name a factory (default its ``module:qualname``).

    Raises:
        InputError: the spec names no env rehearsal can use, or a factory returned
            something else than an env (or spaces rehearsal cannot model).
        RehearsalError: the env's constructor (or the factory) raised.
    """
    if isinstance(env, str):
        return make_gym_env(env)
    maker = resolve_env(env, flag="env ")
    if name:
        maker = dataclasses.replace(maker, label=name)
    return maker.make()


class _SpacesOnly(gym.Env[Any, Any]):
    """An env that has the real env's spaces and is never stepped (SB3 builds a model on it)."""

    def __init__(self, observation_space: Any, action_space: Any) -> None:
        self.observation_space = observation_space
        self.action_space = action_space

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        raise RuntimeError("a placeholder env for building a model; it is never reset")

    def step(self, action: Any) -> Any:
        raise RuntimeError("a placeholder env for building a model; it is never stepped")


def spaces_only_env(observation_space: Any, action_space: Any, n_envs: int) -> DummyVecEnv:
    """A VecEnv of ``n_envs`` placeholders with these spaces: SB3 needs an env to build a
    model, and opening the real system for it would be one more connection."""
    return DummyVecEnv([lambda: _SpacesOnly(observation_space, action_space)] * n_envs)


def check_env_spaces(
    what: str,
    observation_space: Any,
    action_space: Any,
    env: gym.Env[Any, Any],
    env_id: str,
    inferred: bool = False,
) -> None:
    """Refuse data or an artifact made for other spaces than the env's.

    Args:
        inferred: the spaces are the data's own, not an env's (files ingested without
            ``--env``, or an artifact compiled from data that names no env); the message
            then says how to get the env's.

    Raises:
        InputError: naming ``what``, both spaces and the env.
    """
    hint = (
        f" (its data names no env, so its spaces are the data's own; files ingested "
        f"into a new dataset with --env {env_id} take the env's)"
        if inferred
        else ""
    )
    check_same_spaces(
        (env.observation_space, env.action_space),
        (observation_space, action_space),
        lambda kind, ours, theirs: (
            f"{what}: its {kind} space {theirs} does not match --env {env_id}'s {ours}{hint}"
        ),
    )


class RealEnvs:
    """The run's real env: ``n_envs`` instances, opened once, recorded in each real phase.

    Use it as a context manager (or call :meth:`close`): the instances are closed when the
    run ends, normally or not.

    Args:
        env: an env id or spec, or an env factory.
        n_envs: instances.
        name: how messages name the env.

    Attributes:
        envs: the instances (``envs[0]`` also serves evaluation between phases).
        opened: instances made so far (``n_envs``: none is ever remade).
    """

    def __init__(self, env: EnvSource, n_envs: int, name: str | None = None) -> None:
        self.envs: list[gym.Env[Any, Any]] = []
        self.recorders: list[Recorder] = []
        try:
            for _ in range(n_envs):
                self.envs.append(make_env(env, name))
        except BaseException:
            self.close()
            raise
        self.opened = len(self.envs)
        self.venv: VecEnv | None = None

    def __enter__(self) -> RealEnvs:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def observation_space(self) -> Any:
        return self.envs[0].observation_space

    @property
    def action_space(self) -> Any:
        return self.envs[0].action_space

    def phase(
        self, writer: EpisodeWriter, normalizer: SharedNormalizer | None, seed: int
    ) -> VecEnv:
        """The VecEnv of one real phase: every instance recorded into ``writer``.

        Args:
            writer: the phase's episode writer.
            normalizer: the run's shared normalizer (None: no normalization).
            seed: instance ``i`` first resets with ``seed + i``.
        """
        self.recorders = [Recorder(env, writer) for env in self.envs]
        base = DummyVecEnv([lambda r=r: r for r in self.recorders])  # type: ignore[misc]
        base.seed(seed)
        monitored = VecMonitor(base)
        self.venv = monitored if normalizer is None else normalizer.wrap(monitored, update=True)
        return self.venv

    def flush(self) -> int:
        """Record every episode in progress, cut here as truncated; returns transitions written.

        The phase's VecEnv is dropped, not closed: closing it would close the instances.
        """
        written = sum(r.flush_partial() for r in self.recorders)
        self.venv = None
        return written

    def top_up(self, count: int, act: Callable[[np.ndarray], np.ndarray]) -> int:
        """Step the first ``count`` copies once each, alone, with ``act(observations)``.

        What finishes a phase whose steps left are not a whole number of vector steps: a
        resumed phase whose killed run recorded, say, 23 transitions of 100 on 2 copies.
        The steps are recorded (and counted), not trained on, as a rollout cut by a
        phase's end. Returns ``count``.
        """
        recorders = self.recorders[:count]
        if any(r.observation is None for r in recorders):
            if self.venv is None:
                raise RuntimeError("RealEnvs.top_up: no phase is open (call phase() first)")
            self.venv.reset()  # not stepped yet in this phase
        observations = np.stack([np.asarray(r.observation) for r in recorders])
        for recorder, action in zip(recorders, act(observations), strict=True):
            recorder.step(action)
        return count

    @property
    def recorded_steps(self) -> int:
        """Transitions made durable by this phase's recorders."""
        return sum(r.recorded_steps for r in self.recorders)

    def close(self) -> None:
        """Close every instance (after :meth:`flush`, nothing is pending); an instance
        whose ``close`` raises does not keep the others open (the first error is raised)."""
        envs, self.envs = self.envs, []
        error: BaseException | None = None
        for env in envs:
            try:
                env.close()
            except Exception as exc:  # each connection is released before raising
                error = error or exc
        if error is not None:
            raise error


class _SpacesAs(VecEnvWrapper):
    """Present the real env's space objects (the artifact's may differ only in dtype)."""

    def __init__(self, venv: VecEnv, observation_space: Any, action_space: Any) -> None:
        super().__init__(venv, observation_space=observation_space, action_space=action_space)

    def reset(self) -> Any:
        return self.venv.reset()

    def step_wait(self) -> Any:
        obs, rewards, dones, infos = self.venv.step_wait()
        # The simulator's observations: one array (a Box space), never a dict or tuple.
        obs = np.asarray(obs).astype(self.observation_space.dtype, copy=False)
        return obs, rewards, dones, infos


class SimEnvs:
    """The batched simulator over one artifact.

    Args:
        artifact: a loaded artifact.
        n_envs: simulated episodes stepped as one batch.
        config: the simulator's options.
        normalizer: the run's shared normalizer.
        update: whether simulated steps update the normalizer's statistics.
        seed: seeds the simulator's first reset.
        real_spaces: ``(observation_space, action_space)`` of the real env, presented to SB3.
        well_covered: distinct actions a cell needs to count as well covered.
    """

    def __init__(
        self,
        artifact: Any,
        n_envs: int,
        config: SimEnvConfig,
        normalizer: SharedNormalizer | None,
        update: bool,
        seed: int,
        real_spaces: tuple[Any, Any],
        well_covered: int,
    ) -> None:
        self.sim = SB3VecEnv.from_artifact(artifact, num_envs=n_envs, config=config)
        self.sim.seed(seed)
        tables = self.sim.venv.tables
        need = well_covered
        if isinstance(tables.action_space, spaces.Discrete):
            need = min(need, int(tables.action_space.n))
        #: (n_cells,) bool: a cell with at least ``need`` distinct stored actions.
        self.covered: np.ndarray = cell_coverage(tables).distinct_actions >= need
        wrapped: VecEnv = _SpacesAs(self.sim, *real_spaces)
        monitored = VecMonitor(wrapped)
        self.venv: VecEnv | VecNormalize = (
            monitored if normalizer is None else normalizer.wrap(monitored, update=update)
        )

    def close(self) -> None:
        self.venv.close()
