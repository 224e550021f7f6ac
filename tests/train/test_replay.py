"""The mixed replay buffer: exact real:sim split per batch, FIFO simulated part, recent states."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium import spaces

from rehearsal_data.errors import InputError
from rehearsal_data.train.replay import MixedReplayBuffer, SimulatedBuffer, real_states

OBS = spaces.Box(-10.0, 10.0, shape=(3,), dtype=np.float32)
ACT = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)


def _buffer(ratio: float, sim_size: int = 50) -> MixedReplayBuffer:
    buf = MixedReplayBuffer(200, OBS, ACT, device="cpu", sim_ratio=ratio, sim_size=sim_size)
    for i in range(100):  # real rewards are 0..99
        obs = np.full((1, 3), i, dtype=np.float32)
        buf.add(obs, obs + 1, np.zeros((1, 2)), np.array([float(i)]), np.array([False]), [{}])
    return buf


def _fill_sim(buf: MixedReplayBuffer, n: int, reward: float = 1000.0) -> None:
    obs = np.zeros((n, 3))
    buf.simulated.extend(obs, obs, np.zeros((n, 2)), np.full(n, reward), np.zeros(n, dtype=bool))


@pytest.mark.parametrize(
    ("ratio", "batch", "n_sim"), [(0.5, 64, 32), (0.8, 256, 205), (0.05, 10, 0)]
)
def test_each_batch_holds_exactly_the_ratio_of_simulated_rows(ratio, batch, n_sim) -> None:
    buf = _buffer(ratio)
    _fill_sim(buf, 40)
    for _ in range(5):
        rewards = buf.sample(batch).rewards.numpy().ravel()
        assert len(rewards) == batch
        assert (rewards == 1000.0).sum() == n_sim == round(batch * ratio)
    assert buf.sim_sampled == 5 * n_sim and buf.real_sampled == 5 * (batch - n_sim)


def test_an_empty_simulated_part_or_ratio_zero_samples_real_only() -> None:
    buf = _buffer(0.5)
    assert (buf.sample(32).rewards.numpy() < 100).all()  # nothing simulated yet
    plain = _buffer(0.0)
    _fill_sim(plain, 40)
    assert (plain.sample(32).rewards.numpy() < 100).all()


def test_simulated_part_is_a_fifo_of_the_newest_rows_and_done_is_termination_only() -> None:
    sim = SimulatedBuffer(5, OBS, ACT, device="cpu")
    obs = np.arange(7, dtype=np.float64)[:, None].repeat(3, axis=1)
    done = np.array([0, 0, 0, 0, 0, 1, 0], dtype=bool)
    assert sim.extend(obs[:4], obs[:4], np.zeros((4, 2)), np.arange(4.0), done[:4]) == 4
    sim.extend(obs[4:], obs[4:], np.zeros((3, 2)), np.arange(4.0, 7.0), done[4:])
    assert sim.size() == 5 and sim.full and sim.added == 7
    assert sorted(sim.rewards[:, 0].tolist()) == [2.0, 3.0, 4.0, 5.0, 6.0]  # 0 and 1 overwritten
    assert sim.dones[sim.rewards[:, 0] == 5.0, 0].tolist() == [1.0]
    assert sim.dones.sum() == 1
    # A batch larger than the buffer keeps its newest rows.
    sim.extend(obs, obs, np.zeros((7, 2)), np.arange(10.0, 17.0), np.zeros(7, dtype=bool))
    assert sorted(sim.rewards[:, 0].tolist()) == [12.0, 13.0, 14.0, 15.0, 16.0]


def test_real_states_are_the_most_recent_first() -> None:
    buf = _buffer(0.5)
    recent = real_states(buf, 3)
    assert recent[:, 0].tolist() == [99.0, 98.0, 97.0]
    assert len(real_states(buf, 0)) == 100
    empty = MixedReplayBuffer(10, OBS, ACT, device="cpu")
    assert real_states(empty, 5).shape == (0, 3)


def test_bad_buffer_options_are_refused() -> None:
    with pytest.raises(InputError, match=r"sim_ratio: expected a share in \[0, 1\), got 1.0"):
        MixedReplayBuffer(10, OBS, ACT, sim_ratio=1.0)
    with pytest.raises(InputError, match="sim_size: expected an integer >= 1, got 0"):
        MixedReplayBuffer(10, OBS, ACT, sim_size=0)
    with pytest.raises(InputError, match="optimize_memory_usage: not supported"):
        MixedReplayBuffer(10, OBS, ACT, optimize_memory_usage=True)
