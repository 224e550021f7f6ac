"""``evaluate_policy``: deterministic episodes within a budget of env steps."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3 import PPO

from rehearsal_data.train.evaluate import evaluate_policy


class Endless(gym.Env[np.ndarray, np.ndarray]):
    """An env of one's own: no spec, no time limit, reward 1 a step, never ends."""

    observation_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
    action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)

    def __init__(self) -> None:
        self.closed = False

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        super().reset(seed=seed)
        return np.zeros(2, np.float32), {}

    def step(self, action: Any) -> Any:
        return np.zeros(2, np.float32), 1.0, False, False, {}

    def close(self) -> None:
        self.closed = True


def _model(env: gym.Env[Any, Any]) -> PPO:
    return PPO("MlpPolicy", env, n_steps=16, batch_size=16, seed=0, device="cpu")


def test_an_episode_of_an_env_without_a_time_limit_is_cut_at_the_budget() -> None:
    env = Endless()
    res = evaluate_policy(_model(env), env, None, 3, seed=0, budget=50)
    assert (res.steps, res.episodes, res.cut, res.not_started) == (50, 0, 1, 2)
    assert np.isnan(res.mean_return)  # a cut episode's return is left out
    assert not env.closed  # an env given as it is stays open (the run's own)


def test_an_episode_that_the_time_limit_says_may_not_fit_is_not_started() -> None:
    made: list[gym.Env[Any, Any]] = []

    def factory() -> gym.Env[Any, Any]:
        made.append(gym.make("Pendulum-v1"))  # 200-step time limit
        return made[-1]

    res = evaluate_policy(_model(gym.make("Pendulum-v1")), factory, None, 3, seed=0, budget=450)
    assert (res.steps, res.episodes, res.cut, res.not_started) == (400, 2, 0, 1)
    assert len(res.returns) == 2 and np.isfinite(res.mean_return)
    assert len(made) == 1


def test_without_a_budget_every_episode_runs() -> None:
    res = evaluate_policy(
        _model(gym.make("Pendulum-v1")), lambda: gym.make("Pendulum-v1"), None, 2, 0
    )
    assert (res.steps, res.episodes, res.cut, res.not_started) == (400, 2, 0, 0)
