"""Deterministic evaluation of a policy on a separate env (real, or the simulator).

The run's evaluation env is never recorded and never counted in the real budget: its
steps are reported apart (``eval_steps``). Episodes are seeded ``seed, seed + 1, ...`` at
every evaluation, so successive evaluations differ only by the policy. On envs whose
``info`` reports a forward velocity (Hopper's ``x_velocity``), its mean over all
evaluation steps tells hopping from standing still at a return near 1000.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm

from rehearsal_data.train.normalize import SharedNormalizer, policy_inputs

__all__ = ["EvalResult", "evaluate_policy"]


@dataclass(frozen=True)
class EvalResult:
    """What an evaluation measured.

    Attributes:
        mean_return: mean undiscounted episode return.
        std_return: its standard deviation over episodes.
        episodes: episodes run.
        steps: env steps taken.
        returns: each episode's return.
        mean_velocity: mean of ``info[velocity_key]`` over all steps, None if absent.
    """

    mean_return: float
    std_return: float
    episodes: int
    steps: int
    returns: tuple[float, ...]
    mean_velocity: float | None

    def to_dict(self) -> dict[str, Any]:
        """The figures as JSON (the ``eval`` object of ``train --json``)."""
        return {
            "mean_return": self.mean_return,
            "std_return": self.std_return,
            "episodes": self.episodes,
            "steps": self.steps,
            "returns": list(self.returns),
            "mean_velocity": self.mean_velocity,
        }


def evaluate_policy(
    model: BaseAlgorithm,
    make_env: Callable[[], gym.Env[Any, Any]],
    normalizer: SharedNormalizer | None,
    episodes: int,
    seed: int,
    velocity_key: str = "x_velocity",
    max_steps: int = 100_000,
) -> EvalResult:
    """Run ``episodes`` deterministic episodes and report their returns.

    Args:
        model: the SB3 model whose policy acts.
        make_env: builds the evaluation env (closed at the end).
        normalizer: the run's shared normalizer (observations only; rewards stay raw).
        episodes: how many episodes (>= 1).
        seed: episode ``k`` resets with ``seed + k``.
        velocity_key: the info key averaged into ``mean_velocity`` when present.
        max_steps: safety stop for an env without a time limit.
    """
    env = make_env()
    returns: list[float] = []
    velocities: list[float] = []
    steps = 0
    try:
        for k in range(episodes):
            obs, _ = env.reset(seed=seed + k)
            total, done, t = 0.0, False, 0
            while not done and t < max_steps:
                batch = policy_inputs(normalizer, np.asarray(obs, dtype=np.float64)[None])
                action, _ = model.predict(batch, deterministic=True)
                obs, reward, terminated, truncated, info = env.step(action[0])
                total += float(reward)
                done = bool(terminated or truncated)
                if velocity_key in info:
                    velocities.append(float(info[velocity_key]))
                t += 1
            steps += t
            returns.append(total)
    finally:
        env.close()
    arr = np.asarray(returns)
    return EvalResult(
        mean_return=float(arr.mean()),
        std_return=float(arr.std()),
        episodes=len(returns),
        steps=steps,
        returns=tuple(float(r) for r in arr),
        mean_velocity=float(np.mean(velocities)) if velocities else None,
    )
