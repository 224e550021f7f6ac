"""One observation/reward normalizer shared by the real and the simulated env.

A policy that alternates between two envs must see the same input scaling in both, or
every switch changes the meaning of its inputs. SB3's :class:`VecNormalize` keeps its
statistics in two :class:`RunningMeanStd` objects (``obs_rms``, ``ret_rms``); this module
holds ONE pair and wraps every env (real, simulated, evaluation) in a ``VecNormalize``
whose ``obs_rms``/``ret_rms`` attributes *are* that pair. SB3 composes unchanged.

Which steps update the statistics is a choice (``TrainConfig.normalizer_update``):

- ``"real"`` (default): only real steps. The simulator hands out real stored
  observations, but in proportions set by where the rehearsing policy drives, and a
  policy exploiting the simulator would pull the statistics toward its favourite cells.
- ``"both"``: every step, as a single SB3 VecNormalize would.

The statistics can start from the artifact's transitions (:meth:`SharedNormalizer.init_from_data`),
so a run that rehearses before its first real step already sees normalized inputs and
rewards. The state is saved as JSON (never pickled) in each checkpoint.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

__all__ = ["SharedNormalizer", "discounted_running_returns", "policy_inputs"]


class SharedNormalizer:
    """The running statistics every env of a run is normalized with.

    Args:
        obs_shape: the observation shape, e.g. ``(11,)``.
        gamma: the algorithm's discount (reward scaling divides by the std of the
            discounted running return, as VecNormalize does).
        norm_obs: normalize observations.
        norm_reward: scale rewards.
        clip_obs: clip normalized observations to ``±clip_obs``.
        clip_reward: clip scaled rewards to ``±clip_reward``.
    """

    def __init__(
        self,
        obs_shape: tuple[int, ...],
        gamma: float,
        norm_obs: bool = True,
        norm_reward: bool = True,
        clip_obs: float = 10.0,
        clip_reward: float = 10.0,
    ) -> None:
        self.obs_rms = RunningMeanStd(shape=obs_shape)
        self.ret_rms = RunningMeanStd(shape=())
        self.gamma = gamma
        self.norm_obs = norm_obs
        self.norm_reward = norm_reward
        self.clip_obs = clip_obs
        self.clip_reward = clip_reward

    def wrap(self, venv: VecEnv, update: bool, norm_reward: bool | None = None) -> VecNormalize:
        """Wrap ``venv`` in a VecNormalize that reads (and, with ``update``, writes) the shared stats.

        Args:
            venv: the env to normalize.
            update: whether this env's steps update the statistics.
            norm_reward: override reward scaling (evaluation envs report raw rewards).
        """
        wrapped = VecNormalize(
            venv,
            training=update,
            norm_obs=self.norm_obs,
            norm_reward=self.norm_reward if norm_reward is None else norm_reward,
            clip_obs=self.clip_obs,
            clip_reward=self.clip_reward,
            gamma=self.gamma,
        )
        # The point of this class: both attributes are the same objects in every wrapper.
        # SB3 leaves obs_rms unannotated, so mypy takes its type from the first assignment
        # in VecNormalize.__init__, the Dict-space branch's dict.
        wrapped.obs_rms = self.obs_rms  # type: ignore[assignment]
        wrapped.ret_rms = self.ret_rms
        return wrapped

    def normalize_obs(self, obs: np.ndarray) -> np.ndarray:
        """``obs`` (batch, *obs_shape) → normalized and clipped, float32."""
        if not self.norm_obs:
            return np.asarray(obs, dtype=np.float32)
        out = (obs - self.obs_rms.mean) / np.sqrt(self.obs_rms.var + 1e-8)
        return np.clip(out, -self.clip_obs, self.clip_obs).astype(np.float32)

    def reward_scale(self) -> float:
        """The factor rewards are multiplied by (1 without reward scaling)."""
        if not self.norm_reward:
            return 1.0
        return float(1.0 / np.sqrt(self.ret_rms.var + 1e-8))

    def init_from_data(
        self, obs: np.ndarray, reward: np.ndarray, episode_id: np.ndarray, step: np.ndarray
    ) -> None:
        """Fold a dataset's observations and discounted running returns into the statistics.

        Args:
            obs: (n, *obs_shape) stored observations.
            reward: (n,) rewards.
            episode_id: (n,) episode of each row.
            step: (n,) step of each row within its episode.
        """
        if len(obs) == 0:
            return
        # The store keeps observations flat, (n, obs_dim); an env's may be (n, 2, 3).
        shaped = np.asarray(obs, dtype=np.float64).reshape(len(obs), *self.obs_rms.mean.shape)
        self.obs_rms.update(shaped)
        self.ret_rms.update(discounted_running_returns(reward, episode_id, step, self.gamma))

    def state_dict(self) -> dict[str, Any]:
        """The statistics as plain JSON types."""
        return {
            "obs_mean": self.obs_rms.mean.tolist(),
            "obs_var": self.obs_rms.var.tolist(),
            "obs_count": float(self.obs_rms.count),
            "ret_mean": float(self.ret_rms.mean),
            "ret_var": float(self.ret_rms.var),
            "ret_count": float(self.ret_rms.count),
            "gamma": self.gamma,
            "norm_obs": self.norm_obs,
            "norm_reward": self.norm_reward,
            "clip_obs": self.clip_obs,
            "clip_reward": self.clip_reward,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` in place (wrappers made earlier see the new values)."""
        self.obs_rms.mean = np.asarray(state["obs_mean"], dtype=np.float64).reshape(
            self.obs_rms.mean.shape
        )
        self.obs_rms.var = np.asarray(state["obs_var"], dtype=np.float64).reshape(
            self.obs_rms.var.shape
        )
        self.obs_rms.count = float(state["obs_count"])
        # 0-d arrays, as RunningMeanStd(shape=()) holds them.
        self.ret_rms.mean = np.asarray(state["ret_mean"], dtype=np.float64)
        self.ret_rms.var = np.asarray(state["ret_var"], dtype=np.float64)
        self.ret_rms.count = float(state["ret_count"])

    def save(self, path: Path) -> None:
        """Write :meth:`state_dict` as JSON."""
        path.write_text(json.dumps(self.state_dict()) + "\n")

    def load(self, path: Path) -> None:
        """Read what :meth:`save` wrote."""
        self.load_state_dict(json.loads(path.read_text()))


def policy_inputs(normalizer: SharedNormalizer | None, obs: np.ndarray) -> np.ndarray:
    """Raw observations (batch, *obs_shape) → what the policy sees: normalized by the run's
    shared statistics, or as they are without a normalizer; float32."""
    if normalizer is None:
        return np.asarray(obs, dtype=np.float32)
    return normalizer.normalize_obs(obs)


def discounted_running_returns(
    reward: np.ndarray, episode_id: np.ndarray, step: np.ndarray, gamma: float
) -> np.ndarray:
    """The running discounted return ``R_t = gamma * R_{t-1} + r_t`` within each episode.

    This is the quantity VecNormalize tracks to scale rewards, computed over stored data.

    Args:
        reward: (n,) rewards, in any row order.
        episode_id: (n,) episode of each row.
        step: (n,) step of each row.
        gamma: discount.

    Returns:
        (n,) float64, in the order of the inputs.
    """
    order = np.lexsort((step, episode_id))
    r = np.asarray(reward, dtype=np.float64)[order]
    ep = np.asarray(episode_id)[order]
    out = np.empty_like(r)
    running = 0.0
    for i in range(len(r)):
        if i == 0 or ep[i] != ep[i - 1]:
            running = 0.0
        running = gamma * running + r[i]
        out[i] = running
    result = np.empty_like(out)
    result[order] = out
    return result
