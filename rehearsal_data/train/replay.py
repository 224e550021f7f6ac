"""A replay buffer that mixes real and simulated transitions per gradient batch.

Off-policy rehearsal (MBPO's recipe) trains SAC or TD3 on batches drawn partly from the
real replay buffer and partly from a buffer of simulated transitions (branched rollouts
through the compiled simulator, :mod:`.rollouts`). :class:`MixedReplayBuffer` is an SB3
``ReplayBuffer`` (given to the algorithm as ``replay_buffer_class``): the transitions SB3
adds while acting on the real env go to it unchanged, and it owns a second, FIFO
:class:`SimulatedBuffer` that the rollouts fill in bulk. ``sample`` draws exactly
``round(batch_size * sim_ratio)`` rows from the simulated part once it holds any, the
rest from the real part, and concatenates them; SB3's ``train()`` is untouched.

Both parts hold raw observations and rewards, and actions in the policy's [-1, 1]
units, as SB3 does with a ``VecNormalize`` env: ``sample(env=...)`` normalizes both
halves with the same statistics. A simulated transition's ``done`` is its termination
only (a stored terminal or MOReL's HALT); a rollout cut at its horizon is not terminal,
so the critic bootstraps from it.

Example::

    from stable_baselines3 import SAC
    model = SAC("MlpPolicy", env, replay_buffer_class=MixedReplayBuffer,
                replay_buffer_kwargs={"sim_ratio": 0.5, "sim_size": 100_000})
    model.replay_buffer.simulated.extend(obs, next_obs, actions, rewards, terminated)
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize

from rehearsal_data.errors import InputError

__all__ = ["MixedReplayBuffer", "SimulatedBuffer", "last_mixed_batch", "real_states"]


class SimulatedBuffer(ReplayBuffer):
    """SB3's ``ReplayBuffer`` (one env column) with a bulk, FIFO :meth:`extend`.

    Args:
        buffer_size: transitions kept; the oldest are overwritten first.
        observation_space: the real env's observation space.
        action_space: the real env's (Box) action space.
        device: torch device of sampled batches.
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space[Any],
        action_space: spaces.Space[Any],
        device: torch.device | str = "auto",
    ) -> None:
        super().__init__(
            buffer_size,
            observation_space,
            action_space,
            device=device,
            n_envs=1,
            handle_timeout_termination=False,
        )
        #: Transitions ever added (the FIFO keeps the last ``buffer_size``).
        self.added = 0

    # SB3's BaseBuffer.extend(*args, **kwargs) is a loop of add(); this is the batched
    # form, with its own signature.
    def extend(  # type: ignore[override]
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        terminated: np.ndarray,
    ) -> int:
        """Append a batch of transitions, overwriting the oldest when full.

        Args:
            obs: (n, *obs_shape) raw observations.
            next_obs: (n, *obs_shape) raw next observations.
            actions: (n, act_dim) actions in the policy's [-1, 1] units.
            rewards: (n,) raw rewards.
            terminated: (n,) bool; the critic does not bootstrap past these.

        Returns:
            ``n``.
        """
        n = len(rewards)
        if n == 0:
            return 0
        if n > self.buffer_size:  # only the newest fit
            obs, next_obs, actions = (
                obs[-self.buffer_size :],
                next_obs[-self.buffer_size :],
                actions[-self.buffer_size :],
            )
            rewards, terminated = rewards[-self.buffer_size :], terminated[-self.buffer_size :]
            self.added += n - self.buffer_size
            n = self.buffer_size
        idx = (self.pos + np.arange(n)) % self.buffer_size
        shape = (n, 1, *self.obs_shape)
        self.observations[idx] = np.asarray(obs, dtype=self.observations.dtype).reshape(shape)
        self.next_observations[idx] = np.asarray(next_obs, dtype=self.observations.dtype).reshape(
            shape
        )
        self.actions[idx] = np.asarray(actions, dtype=self.actions.dtype).reshape(
            n, 1, self.action_dim
        )
        self.rewards[idx] = np.asarray(rewards, dtype=np.float32).reshape(n, 1)
        self.dones[idx] = np.asarray(terminated, dtype=np.float32).reshape(n, 1)
        self.added += n
        self.full = self.full or self.pos + n >= self.buffer_size
        self.pos = int((self.pos + n) % self.buffer_size)
        return n


class MixedReplayBuffer(ReplayBuffer):
    """The real replay buffer, plus a simulated one mixed into every sampled batch.

    Args:
        buffer_size, observation_space, action_space, device, n_envs,
            optimize_memory_usage, handle_timeout_termination: as SB3's ``ReplayBuffer``
            (the real part).
        sim_ratio: the share of each batch drawn from the simulated part, in [0, 1).
            0 makes this a plain replay buffer.
        sim_size: transitions the simulated part keeps (FIFO).

    Attributes:
        simulated: the :class:`SimulatedBuffer`.
        real_sampled: real transitions handed out in batches so far.
        sim_sampled: simulated transitions handed out in batches so far.
        last_batch: the last batch handed out and its ``(real, simulated)`` rows (None
            before the first): what :mod:`.conservative` and :mod:`.actor_states` read
            at the update (:func:`last_mixed_batch`).
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space[Any],
        action_space: spaces.Space[Any],
        device: torch.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        sim_ratio: float = 0.0,
        sim_size: int = 100_000,
    ) -> None:
        if optimize_memory_usage:
            raise InputError(
                "optimize_memory_usage: not supported with rehearsal's mixed replay buffer"
            )
        if not (isinstance(sim_ratio, int | float) and 0.0 <= sim_ratio < 1.0):
            raise InputError(f"sim_ratio: expected a share in [0, 1), got {sim_ratio!r}")
        if isinstance(sim_size, bool) or not isinstance(sim_size, int) or sim_size < 1:
            raise InputError(f"sim_size: expected an integer >= 1, got {sim_size!r}")
        super().__init__(
            buffer_size,
            observation_space,
            action_space,
            device=device,
            n_envs=n_envs,
            optimize_memory_usage=False,
            handle_timeout_termination=handle_timeout_termination,
        )
        self.sim_ratio = float(sim_ratio)
        self.simulated = SimulatedBuffer(sim_size, observation_space, action_space, device=device)
        self.real_sampled = 0
        self.sim_sampled = 0
        self.last_batch: tuple[ReplayBufferSamples, int, int] | None = None

    def split(self, batch_size: int) -> tuple[int, int]:
        """``(real, simulated)`` rows of a batch of ``batch_size`` as things stand now."""
        if self.sim_ratio == 0.0 or self.simulated.size() == 0:
            return batch_size, 0
        n_sim = round(batch_size * self.sim_ratio)
        return batch_size - n_sim, n_sim

    def sample(self, batch_size: int, env: VecNormalize | None = None) -> ReplayBufferSamples:
        """A batch of real and simulated transitions, at :attr:`sim_ratio` (real first)."""
        n_real, n_sim = self.split(batch_size)
        real = super().sample(n_real, env=env)
        self.real_sampled += n_real
        if n_sim == 0:
            self.last_batch = (real, n_real, 0)
            return real
        sim = self.simulated.sample(n_sim, env=env)
        self.sim_sampled += n_sim
        # Fields SB3 leaves None (e.g. n-step ``discounts``) stay None.
        batch = ReplayBufferSamples._make(
            None if a is None or b is None else torch.cat((a, b), dim=0)
            for a, b in zip(real, sim, strict=True)
        )
        self.last_batch = (batch, n_real, n_sim)
        return batch


def last_mixed_batch(model: Any) -> tuple[ReplayBufferSamples, int] | None:
    """The batch ``model``'s mixed buffer handed out last and its real rows (they come
    first); None if it is no :class:`MixedReplayBuffer`, has handed out nothing yet, or
    the batch lacked simulated or real rows."""
    buffer = getattr(model, "replay_buffer", None)
    if not isinstance(buffer, MixedReplayBuffer) or buffer.last_batch is None:
        return None
    batch, n_real, n_sim = buffer.last_batch
    if n_sim == 0 or n_real == 0:
        return None
    return batch, n_real


def real_states(buffer: ReplayBuffer, recent_n: int = 0) -> np.ndarray:
    """The raw observations in a replay buffer, the ``recent_n`` most recent (0: all).

    Returns:
        (m, *obs_shape) observations, newest first, where m is at most ``recent_n`` times
        the buffer's ``n_envs``.
    """
    filled = buffer.buffer_size if buffer.full else buffer.pos
    take = filled if recent_n <= 0 else min(filled, recent_n)
    if take == 0:
        return np.zeros((0, *buffer.obs_shape), dtype=buffer.observations.dtype)
    idx = (buffer.pos - 1 - np.arange(take)) % buffer.buffer_size
    obs = buffer.observations[idx]  # (take, n_envs, *obs_shape)
    return obs.reshape(take * buffer.n_envs, *buffer.obs_shape)
