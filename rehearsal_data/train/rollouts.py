"""Off-policy rehearsal: branched rollouts through the simulator into a simulated replay.

MBPO's recipe on the compiled simulator. Every ``every`` real steps, ``count`` rollouts
start at real observations sampled from the real replay buffer (uniformly among its
``recent_n`` most recent, 0: all of it), are stepped ``horizon`` steps by the current
policy through the batched transition rule (:class:`~rehearsal_data.sim.dynamics.SimDynamics`,
one call per step for the whole batch) and their transitions fill the simulated part of
the :class:`~.replay.MixedReplayBuffer`, which mixes them into every gradient batch at
``ratio``. The simulated part keeps ``keep`` rounds (FIFO).

- A rollout stops early at a stored termination or HALT (recorded terminal: no
  bootstrap), at a dead end (the step is kept, not terminal) and, with
  ``max_uncertainty``, before a step whose uncertainty u(s, a) exceeds it and, with
  ``max_distance``, before a step whose state is farther than that from the stored
  transition answering it (in units of the data's spread); such a step is dropped.
  Reaching the horizon is a time limit, never a terminal.
- Pessimism (``pessimism="penalty"`` or ``"halt"``) and the uncertainty weights are the
  run's simulator options, applied to these steps as to PPO's simulated episodes.
- The policy acts as it explores: SAC samples its stochastic policy, TD3 adds Gaussian
  noise of ``noise`` (in [-1, 1] action units) to its deterministic actor.
- ``horizon`` may grow with the real steps spent (MBPO's Hopper schedule is
  ``"1,15,20000,100000"``: 1 until 20k real steps, then linearly to 15 at 100k).

The rollouts are driven by :class:`RolloutCallback`, a plain SB3 callback on the real
phase's ``learn`` call; SB3's own loop and ``train()`` are untouched.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from rehearsal_data.killpoints import kill_point
from rehearsal_data.sim.dynamics import END_REASONS, SimDynamics
from rehearsal_data.sim.options import SimEnvConfig
from rehearsal_data.sim.tables import SimTables
from rehearsal_data.train.replay import MixedReplayBuffer, real_states
from rehearsal_data.train.rollout_options import RolloutConfig

__all__ = ["RolloutCallback", "RolloutStats", "Rollouts"]

_DEAD_END = END_REASONS.index("dead_end")


@dataclass
class RolloutStats:
    """What the rollouts of a stretch of training made (summed over rounds)."""

    rounds: int = 0
    started: int = 0
    transitions: int = 0
    dropped: int = 0
    terminated: int = 0
    dead_ends: int = 0
    reward_sum: float = 0.0
    uncertainty_sum: float = 0.0
    distance_sum: float = 0.0
    seconds: float = 0.0

    @property
    def mean_reward(self) -> float | None:
        """Mean raw reward of the simulated transitions kept."""
        return self.reward_sum / self.transitions if self.transitions else None

    @property
    def mean_uncertainty(self) -> float | None:
        """Mean uncertainty u(s, a) of the simulated transitions kept."""
        return self.uncertainty_sum / self.transitions if self.transitions else None

    @property
    def mean_distance(self) -> float | None:
        """Mean stitch distance of the simulated transitions kept, in units of the data's
        spread (what ``max_distance`` cuts)."""
        return self.distance_sum / self.transitions if self.transitions else None

    def add(self, other: RolloutStats) -> None:
        """Fold ``other``'s counts into these."""
        for f in dataclasses.fields(self):
            setattr(self, f.name, getattr(self, f.name) + getattr(other, f.name))


class Rollouts:
    """Branched rollouts of a model's policy through one artifact's transition rule.

    Args:
        tables: the artifact's tables.
        sim_config: the run's simulator options (lookup, next_obs, pessimism, ...); its
            start distribution and horizon are not used (rollouts start at replay states
            and stop at :meth:`RolloutConfig.horizon_at`).
        config: the rollout options.
        seed: seeds the start draws, the exploration noise and the lookup's draws.
    """

    def __init__(
        self, tables: SimTables, sim_config: SimEnvConfig, config: RolloutConfig, seed: int
    ) -> None:
        self.tables = tables
        self.config = config
        # The horizon is the rollouts' own; a start rule that needs states would be unused.
        dyn_config = dataclasses.replace(
            sim_config,
            horizon=None,
            time_limit=None,
            start="any",
            start_states=None,
        )
        self.dynamics = SimDynamics(tables, dyn_config)
        #: D_o, the stored observations' spread: the unit of ``max_distance``.
        self.obs_scale = self.dynamics.uncertainty.obs_scale
        self.rng = np.random.default_rng(seed)

    def run(
        self,
        model: Any,
        buffer: MixedReplayBuffer,
        normalize_obs: Any,
        horizon: int,
    ) -> RolloutStats:
        """One round: start ``count`` rollouts at real replay states and fill ``buffer.simulated``.

        Args:
            model: the SB3 SAC or TD3 model (its current policy acts).
            buffer: the model's mixed replay buffer (real starts are read from it).
            normalize_obs: raw (n, *obs_shape) observations → the policy's inputs.
            horizon: steps per rollout this round.

        Returns:
            The round's :class:`RolloutStats`.
        """
        started = time.monotonic()
        cfg, t = self.config, self.tables
        stats = RolloutStats(rounds=1)
        states = real_states(buffer, cfg.recent_n)
        if len(states) == 0:
            stats.seconds = time.monotonic() - started
            return stats
        obs_shape = states.shape[1:]
        pick = self.rng.integers(0, len(states), size=cfg.count)
        obs = states[pick].reshape(cfg.count, -1).astype(np.float64)
        cells = t.assign_cells(obs)
        alive = t.counts[cells] > 0
        stats.started = int(alive.sum())
        obs, cells = obs[alive], cells[alive]
        steps = np.zeros(len(obs), dtype=np.int64)
        for _ in range(horizon):
            if len(obs) == 0:
                break
            actions, scaled = self._act(model, normalize_obs(obs.reshape(len(obs), *obs_shape)))
            uniforms = (
                self.rng.random(len(obs)) if self.dynamics.random_steps else np.zeros(len(obs))
            )
            b = self.dynamics.step(cells, obs, steps, actions, uniforms)
            distance = b.stitch_distance / self.obs_scale
            keep = np.ones(len(obs), dtype=bool)
            if cfg.max_uncertainty is not None:
                keep &= b.uncertainty <= cfg.max_uncertainty
            if cfg.max_distance is not None:
                keep &= distance <= cfg.max_distance
            stats.dropped += int((~keep).sum())
            n = buffer.simulated.extend(
                obs[keep].reshape(-1, *obs_shape),
                b.next_obs[keep].reshape(-1, *obs_shape),
                scaled[keep],
                b.reward[keep],
                b.terminated[keep],
            )
            stats.transitions += n
            stats.reward_sum += float(b.reward[keep].sum())
            stats.uncertainty_sum += float(b.uncertainty[keep].sum())
            stats.distance_sum += float(distance[keep].sum())
            stats.terminated += int(b.terminated[keep].sum())
            dead = b.end_reason == _DEAD_END
            stats.dead_ends += int(dead[keep].sum())
            go_on = keep & ~b.terminated & ~dead
            obs, cells, steps = b.next_obs[go_on], b.next_cells[go_on], b.steps[go_on]
        stats.seconds = time.monotonic() - started
        return stats

    def _act(self, model: Any, policy_obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Exploring actions: ``(env units, the policy's [-1, 1] units)``, (n, act_dim)."""
        policy = model.policy
        # SAC samples its squashed Gaussian; TD3's actor is deterministic.
        actions, _ = policy.predict(policy_obs, deterministic=False)
        scaled = policy.scale_action(actions)
        if not hasattr(model, "ent_coef") and self.config.noise > 0:  # TD3: Gaussian noise
            scaled = np.clip(scaled + self.rng.normal(0.0, self.config.noise, scaled.shape), -1, 1)
            actions = policy.unscale_action(scaled)
        return np.asarray(actions, dtype=np.float64), np.asarray(scaled, dtype=np.float32)


class RolloutCallback(BaseCallback):
    """Run a rollout round every ``config.every`` real steps during a real phase.

    Args:
        rollouts: the current artifact's :class:`Rollouts`.
        normalize_obs: raw observations → the policy's inputs.
        real_steps: the run's real steps before this phase (rounds fall on multiples of
            ``every`` of the run's count, so a resumed run keeps its rhythm).
        stats: where the rounds' figures are added.
        on_transitions: called with each round's simulated transitions (a progress
            display: rollouts are simulated steps too).
        learner: the model whose policy steps the rollouts and whose mixed replay buffer
            they fill (None: the model whose ``learn`` call this callback is on; another
            when a real-only twin acts, :mod:`.twin`).
    """

    def __init__(
        self,
        rollouts: Rollouts,
        normalize_obs: Any,
        real_steps: int,
        stats: RolloutStats,
        on_transitions: Callable[[int], object] | None = None,
        learner: Any = None,
    ) -> None:
        super().__init__()
        self.learner = learner
        self.rollouts = rollouts
        self.normalize_obs = normalize_obs
        self.real_steps = real_steps
        self.stats = stats
        self.on_transitions = on_transitions

    @property
    def rehearsing(self) -> Any:
        """The model that rehearses: ``learner``, else the acting one."""
        return self.model if self.learner is None else self.learner

    @property
    def buffer(self) -> MixedReplayBuffer:
        """The rehearsing model's replay buffer (the trainer builds off-policy models with
        this one)."""
        buffer = getattr(self.rehearsing, "replay_buffer", None)
        if not isinstance(buffer, MixedReplayBuffer):
            raise TypeError(f"expected a MixedReplayBuffer, got {type(buffer).__name__}")
        return buffer

    def _on_training_start(self) -> None:
        # After a restart the simulated buffer is empty: refill it before the first update.
        if self.buffer.simulated.size() == 0:
            self._round()

    def _on_step(self) -> bool:
        n = self.training_env.num_envs
        before, self.real_steps = self.real_steps, self.real_steps + n
        every = self.rollouts.config.every
        if self.real_steps // every > before // every:
            self._round()
        return True

    def _round(self) -> None:
        horizon = self.rollouts.config.horizon_at(self.real_steps)
        made = self.rollouts.run(self.rehearsing, self.buffer, self.normalize_obs, horizon)
        kill_point("rollout")
        self.stats.add(made)
        if self.on_transitions is not None:
            self.on_transitions(made.transitions)
