"""Deterministic evaluation of a policy on an env (real, or the simulator).

Evaluation steps are never recorded and never counted in the real (training) budget:
the trainer reports them apart (``eval_steps``) and bounds them by their own budget
(``--eval-budget``): :func:`evaluate_policy` stops at ``budget`` steps, not starting an
episode the env's time limit says may not fit, and cutting one of an env without a
known limit (its steps are spent, its return is left out: a cut episode's return is not
comparable). Episodes are seeded ``seed, seed + 1, ...`` at every evaluation, so
successive evaluations differ only by the policy. On envs whose ``info`` reports a
forward velocity (Hopper's ``x_velocity``), its mean over all evaluation steps tells
hopping from standing still at a return near 1000.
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
        cut: episodes stopped by the budget (counted in ``steps``, not in ``returns``).
        not_started: episodes not started because the budget could not pay for them.
    """

    mean_return: float
    std_return: float
    episodes: int
    steps: int
    returns: tuple[float, ...]
    mean_velocity: float | None
    cut: int = 0
    not_started: int = 0

    def to_dict(self) -> dict[str, Any]:
        """The figures as JSON (the ``eval`` object of ``train --json``)."""
        return {
            "mean_return": self.mean_return,
            "std_return": self.std_return,
            "episodes": self.episodes,
            "steps": self.steps,
            "returns": list(self.returns),
            "mean_velocity": self.mean_velocity,
            "cut": self.cut,
            "not_started": self.not_started,
        }


def evaluate_policy(
    model: BaseAlgorithm,
    env: gym.Env[Any, Any] | Callable[[], gym.Env[Any, Any]],
    normalizer: SharedNormalizer | None,
    episodes: int,
    seed: int,
    velocity_key: str = "x_velocity",
    max_steps: int = 100_000,
    budget: int | None = None,
) -> EvalResult:
    """Run up to ``episodes`` deterministic episodes and report their returns.

    Args:
        model: the SB3 model whose policy acts.
        env: the env to evaluate on, used as it is and left open (the run's real env
            between phases); or a factory, whose env is closed at the end.
        normalizer: the run's shared normalizer (observations only; rewards stay raw).
        episodes: how many episodes (>= 1).
        seed: episode ``k`` resets with ``seed + k``.
        velocity_key: the info key averaged into ``mean_velocity`` when present.
        max_steps: safety stop for an env without a time limit.
        budget: env steps the evaluation may take (None: no limit). An episode is not
            started when the env's time limit (``env.spec.max_episode_steps``) exceeds
            what is left; without a known limit it is cut at the budget.
    """
    owned = not isinstance(env, gym.Env)
    if not isinstance(env, gym.Env):
        env = env()
    spec = getattr(env, "spec", None)
    limit = getattr(spec, "max_episode_steps", None)
    returns: list[float] = []
    velocities: list[float] = []
    steps = cut = not_started = 0
    try:
        for k in range(episodes):
            left = None if budget is None else budget - steps
            if left is not None and (left <= 0 or (limit is not None and limit > left)):
                not_started = episodes - k
                break
            stop = max_steps if left is None else min(max_steps, left)
            obs, _ = env.reset(seed=seed + k)
            total, done, t = 0.0, False, 0
            while not done and t < stop:
                batch = policy_inputs(normalizer, np.asarray(obs, dtype=np.float64)[None])
                action, _ = model.predict(batch, deterministic=True)
                obs, reward, terminated, truncated, info = env.step(action[0])
                total += float(reward)
                done = bool(terminated or truncated)
                if velocity_key in info:
                    velocities.append(float(info[velocity_key]))
                t += 1
            steps += t
            if not done and left is not None and t >= left:
                cut += 1  # the budget's end, not the episode's: its return is not comparable
                not_started = episodes - k - 1
                break
            returns.append(total)
    finally:
        if owned:
            env.close()
    arr = np.asarray(returns)
    return EvalResult(
        mean_return=float(arr.mean()) if len(arr) else float("nan"),
        std_return=float(arr.std()) if len(arr) else float("nan"),
        episodes=len(returns),
        steps=steps,
        returns=tuple(float(r) for r in arr),
        mean_velocity=float(np.mean(velocities)) if velocities else None,
        cut=cut,
        not_started=not_started,
    )
