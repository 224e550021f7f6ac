"""PhaseBudget makes a phase exactly N steps; PhaseStats measures it."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import A2C, PPO, SAC
from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor

from rehearsal_data.train.callbacks import PhaseBudget, PhaseStats, RealProgress


def _venv(env_id: str, n: int = 1) -> VecMonitor:
    venv = DummyVecEnv([lambda: gym.make(env_id)] * n)
    venv.seed(0)
    return VecMonitor(venv)


@pytest.mark.parametrize(("quota", "rollouts_trained"), [(100, 1), (128, 2), (64, 1), (30, 0)])
def test_ppo_phase_is_exact_and_trains_every_complete_rollout(
    quota: int, rollouts_trained: int
) -> None:
    model = PPO(
        "MlpPolicy",
        _venv("CartPole-v1"),
        n_steps=64,
        batch_size=64,
        n_epochs=1,
        seed=0,
        device="cpu",
    )
    counted: list[int] = []
    model.learn(quota, callback=PhaseBudget(quota, counted.append))
    assert model.num_timesteps == quota
    assert sum(counted) == quota
    assert model._n_updates == rollouts_trained  # a cut rollout is not trained on


def test_consecutive_phases_with_reset_num_timesteps_false_stay_exact() -> None:
    model = A2C("MlpPolicy", _venv("CartPole-v1", n=2), n_steps=5, seed=0, device="cpu")
    total = 0
    for quota in (12, 30, 8):
        model.set_env(_venv("CartPole-v1", n=2))
        model.learn(quota, reset_num_timesteps=False, callback=PhaseBudget(quota))
        total += quota
        assert model.num_timesteps == total


def test_sac_phase_is_exact() -> None:
    model = SAC(
        "MlpPolicy", _venv("Pendulum-v1"), learning_starts=10, batch_size=16, seed=0, device="cpu"
    )
    model.learn(37, callback=PhaseBudget(37))
    assert model.num_timesteps == 37
    model.learn(5, reset_num_timesteps=False, callback=PhaseBudget(5))
    assert model.num_timesteps == 42


def test_phase_stats_reads_episode_returns_and_coverage() -> None:
    stats = PhaseStats(covered=np.array([True, False, True]))
    stats.locals = {
        "infos": [
            {"cell": 0, "action_distance": 0.5, "uncertainty": 0.2},
            {"cell": 1, "action_distance": 1.5, "uncertainty": 0.6, "episode": {"r": 3.0, "l": 7}},
            {"cell": 1, "action_distance": float("nan"), "end_reason": "halted"},
        ]
    }
    stats._on_step()
    assert stats.mean_return == 3.0
    assert stats.well_covered_share == pytest.approx(1 / 3)
    assert stats.visited_covered_share == pytest.approx(1 / 2)
    assert stats.mean_action_distance == pytest.approx(1.0)
    assert stats.mean_uncertainty == pytest.approx(0.4)
    assert PhaseStats().mean_uncertainty is None  # the real env reports none
    assert stats.summary()["halts"] == 1


def test_real_progress_counts_down_to_zero() -> None:
    p = RealProgress(200)
    assert p.remaining == 1.0
    p.real_steps = 50
    assert p.remaining == 0.75
    p.real_steps = 250
    assert p.remaining == 0.0
