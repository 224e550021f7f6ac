"""The normalizer shared by the real and the simulated env."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.vec_env import DummyVecEnv

from rehearsal_data.train.normalize import SharedNormalizer, discounted_running_returns


def _venv(seed: int) -> DummyVecEnv:
    venv = DummyVecEnv([lambda: gym.make("Pendulum-v1")])
    venv.seed(seed)
    return venv


def test_wrappers_share_one_set_of_statistics() -> None:
    norm = SharedNormalizer((3,), gamma=0.99)
    real = norm.wrap(_venv(0), update=True)
    sim = norm.wrap(_venv(1), update=False)
    assert real.obs_rms is sim.obs_rms is norm.obs_rms
    assert real.ret_rms is sim.ret_rms is norm.ret_rms
    real.reset()
    for _ in range(20):
        real.step(np.zeros((1, 1)))
    count = norm.obs_rms.count
    assert count > 20  # updated by the real env (reset + 20 steps)
    sim.reset()
    for _ in range(20):
        sim.step(np.zeros((1, 1)))
    assert norm.obs_rms.count == count  # the simulated env only reads
    # Both normalize with the same statistics.
    obs = np.array([[0.5, -0.5, 1.0]])
    np.testing.assert_allclose(real.normalize_obs(obs), sim.normalize_obs(obs))
    np.testing.assert_allclose(norm.normalize_obs(obs), real.normalize_obs(obs), rtol=1e-6)


def test_both_mode_updates_from_every_wrapper() -> None:
    norm = SharedNormalizer((3,), gamma=0.99)
    a, b = norm.wrap(_venv(0), update=True), norm.wrap(_venv(1), update=True)
    a.reset()
    before = norm.obs_rms.count
    b.reset()
    assert norm.obs_rms.count == before + 1


def test_state_round_trip_updates_existing_wrappers() -> None:
    norm = SharedNormalizer((3,), gamma=0.9)
    norm.obs_rms.update(np.random.default_rng(0).normal(size=(50, 3)))
    norm.ret_rms.update(np.arange(10.0))
    other = SharedNormalizer((3,), gamma=0.9)
    wrapper = other.wrap(_venv(0), update=False)
    other.load_state_dict(norm.state_dict())
    np.testing.assert_allclose(wrapper.obs_rms.mean, norm.obs_rms.mean)
    assert wrapper.ret_rms.var == pytest.approx(norm.ret_rms.var)
    assert other.reward_scale() == pytest.approx(1 / np.sqrt(norm.ret_rms.var + 1e-8))


def test_discounted_running_returns_restart_per_episode_in_any_row_order() -> None:
    reward = np.array([1.0, 1.0, 1.0, 2.0, 2.0])
    episode = np.array([0, 0, 0, 1, 1])
    step = np.array([0, 1, 2, 0, 1])
    expected = np.array([1.0, 1.5, 1.75, 2.0, 3.0])
    np.testing.assert_allclose(discounted_running_returns(reward, episode, step, 0.5), expected)
    perm = np.array([4, 2, 0, 3, 1])
    np.testing.assert_allclose(
        discounted_running_returns(reward[perm], episode[perm], step[perm], 0.5), expected[perm]
    )


def test_init_from_data_sets_mean_and_return_scale() -> None:
    rng = np.random.default_rng(1)
    obs = rng.normal(3.0, 2.0, size=(4000, 3))
    norm = SharedNormalizer((3,), gamma=0.99)
    norm.init_from_data(
        obs, np.ones(4000), np.repeat(np.arange(40), 100), np.tile(np.arange(100), 40)
    )
    np.testing.assert_allclose(norm.obs_rms.mean, obs.mean(axis=0), atol=1e-3)
    assert norm.obs_rms.count == pytest.approx(4000, abs=1)
    assert norm.reward_scale() < 0.1  # returns of ~60 scale rewards down
