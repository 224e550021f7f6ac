"""--bc-init: behaviour cloning of the actor and a critic fitted to returns-to-go."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.vec_env import DummyVecEnv

from rehearsal_data.errors import InputError
from rehearsal_data.train.bc import behaviour_clone, returns_to_go, top_episodes
from rehearsal_data.train.normalize import SharedNormalizer


def test_returns_to_go_per_episode() -> None:
    reward = np.array([1.0, 1.0, 1.0, 5.0])
    episode = np.array([0, 0, 0, 1])
    step = np.array([0, 1, 2, 0])
    np.testing.assert_allclose(returns_to_go(reward, episode, step, 0.5), [1.75, 1.5, 1.0, 5.0])


def test_top_episodes_keeps_the_best_fraction() -> None:
    reward = np.array([1.0, 1.0, 10.0, 0.0, 0.0, 0.0])
    episode = np.array([0, 0, 1, 2, 2, 2])
    np.testing.assert_array_equal(
        top_episodes(reward, episode, 0.3), [False, False, True, False, False, False]
    )
    assert top_episodes(reward, episode, 1.0).all()


def _pendulum_data(n_episodes: int = 4, length: int = 50) -> dict[str, np.ndarray]:
    """A known linear 'expert' on Pendulum: action = -2 * obs[2] (clipped)."""
    rng = np.random.default_rng(0)
    obs = rng.uniform(-1, 1, size=(n_episodes * length, 3))
    action = np.clip(-2.0 * obs[:, 2:3], -2, 2)
    return {
        "obs": obs, "action": action, "reward": -np.abs(obs[:, 0]),
        "episode_id": np.repeat(np.arange(n_episodes), length), "step": np.tile(np.arange(length), n_episodes),
    }  # fmt: skip


def test_ppo_actor_mean_and_critic_fit_the_data() -> None:
    torch.manual_seed(0)
    model = PPO("MlpPolicy", DummyVecEnv([lambda: gym.make("Pendulum-v1")]), seed=0, device="cpu")
    log_std = model.policy.log_std.detach().clone()
    data = _pendulum_data()
    report = behaviour_clone(model, data, None, epochs=40, batch_size=64, seed=0)
    assert report.actor_loss_end < 0.2 * report.actor_loss_start
    assert report.critic_loss_end < report.critic_loss_start
    mean = model.policy.get_distribution(
        torch.as_tensor(data["obs"][:20], dtype=torch.float32)
    ).distribution.mean
    assert np.abs(mean.detach().numpy() - data["action"][:20]).mean() < 0.3
    torch.testing.assert_close(model.policy.log_std.detach(), log_std)  # exploration left alone


def test_discrete_actions_use_cross_entropy_and_top_fraction() -> None:
    model = PPO("MlpPolicy", DummyVecEnv([lambda: gym.make("CartPole-v1")]), seed=0, device="cpu")
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(200, 4))
    data = {
        "obs": obs, "action": (obs[:, 2:3] > 0).astype(float), "reward": np.ones(200),
        "episode_id": np.repeat(np.arange(4), 50), "step": np.tile(np.arange(50), 4),
    }  # fmt: skip
    norm = SharedNormalizer((4,), gamma=0.99)
    norm.init_from_data(obs, data["reward"], data["episode_id"], data["step"])
    report = behaviour_clone(model, data, norm, top=0.5, epochs=30, seed=0)
    assert report.episodes == 2 and report.transitions == 100
    pred, _ = model.predict(norm.normalize_obs(obs), deterministic=True)
    assert (pred == data["action"][:, 0]).mean() >= 0.85


def test_sac_actor_is_cloned_in_its_scaled_units() -> None:
    model = SAC("MlpPolicy", DummyVecEnv([lambda: gym.make("Pendulum-v1")]), seed=0, device="cpu")
    data = _pendulum_data()
    report = behaviour_clone(model, data, None, epochs=30, seed=0)
    assert report.actor_loss_end < 0.3 * report.actor_loss_start
    pred, _ = model.predict(data["obs"][:50], deterministic=True)
    assert np.abs(pred - data["action"][:50]).mean() < 0.5
    for p, q in zip(model.critic.parameters(), model.critic_target.parameters(), strict=True):
        torch.testing.assert_close(p, q)


def test_empty_dataset_is_refused() -> None:
    model = PPO("MlpPolicy", DummyVecEnv([lambda: gym.make("Pendulum-v1")]), seed=0, device="cpu")
    empty = {
        k: np.zeros((0, 3)) if k == "obs" else np.zeros((0, 1)) if k == "action" else np.zeros(0)
        for k in ("obs", "action", "reward", "episode_id", "step")
    }
    with pytest.raises(InputError, match="--bc-init: the dataset holds no transitions"):
        behaviour_clone(model, empty, None)
