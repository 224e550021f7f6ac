from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from rehearsal_data.data.recorder import Recorder
from rehearsal_data.data.store import TransitionStore
from rehearsal_data.errors import InputError


def _store(tmp_path: Path, env: gym.Env) -> TransitionStore:
    return TransitionStore.create(
        tmp_path / "ds",
        env.observation_space,
        env.action_space,
        env_id=env.spec.id if env.spec else None,
    )


def test_records_every_transition_exactly(tmp_path: Path) -> None:
    env = gym.make("CartPole-v1")
    store = _store(tmp_path, env)
    seen = []
    with store.writer({"kind": "gym", "env_id": "CartPole-v1"}) as w:
        rec = Recorder(env, w)
        obs, _ = rec.reset(seed=3)
        rec.action_space.seed(3)
        for _ in range(120):
            a = rec.action_space.sample()
            nxt, r, term, trunc, _ = rec.step(a)
            seen.append((obs, a, r, nxt, term, trunc))
            obs = nxt
            if term or trunc:
                obs, _ = rec.reset()
        assert rec.recorded_steps + rec.steps_in_progress == 120
    data = TransitionStore.open(store.path).read_numpy()
    assert len(data["reward"]) == 120  # the last, cut episode was kept on close
    np.testing.assert_allclose(data["obs"], np.array([s[0] for s in seen]))
    np.testing.assert_allclose(data["action"][:, 0], [s[1] for s in seen])
    np.testing.assert_allclose(data["next_obs"], np.array([s[3] for s in seen]))
    assert data["terminated"].tolist() == [s[4] for s in seen]
    # Every episode but the cut last one ends terminated; the cut one ends truncated.
    assert data["truncated"][-1]
    ends = np.flatnonzero(data["terminated"] | data["truncated"])
    assert ends[-1] == 119


def test_episode_is_durable_before_step_returns(tmp_path: Path) -> None:
    env = gym.make("CartPole-v1")
    store = _store(tmp_path, env)
    w = store.writer({"kind": "gym"})
    rec = Recorder(env, w)
    rec.reset(seed=0)
    done = False
    while not done:
        _, _, term, trunc, _ = rec.step(0)
        done = term or trunc
    assert w.pending_transitions == rec.recorded_steps > 0
    w.close()


def test_reset_mid_episode_keeps_the_piece(tmp_path: Path) -> None:
    env = gym.make("Pendulum-v1")
    store = _store(tmp_path, env)
    with store.writer({"kind": "gym"}) as w:
        rec = Recorder(env, w)
        rec.reset(seed=0)
        for _ in range(7):
            rec.step(np.array([0.5], np.float32))
        rec.reset()
        assert rec.recorded_steps == 7
    data = TransitionStore.open(store.path).read_numpy()
    assert data["step"].tolist() == list(range(7))
    assert data["truncated"].tolist() == [False] * 6 + [True]


def test_box_actions_are_clipped_and_recorded_as_applied(tmp_path: Path) -> None:
    env = gym.make("Pendulum-v1")
    store = _store(tmp_path, env)
    with store.writer({"kind": "gym"}) as w:
        rec = Recorder(env, w)
        rec.reset(seed=0)
        rec.step(np.array([5.0], np.float32))
    assert TransitionStore.open(store.path).read_numpy()["action"].tolist() == [[2.0]]


def test_keep_info(tmp_path: Path) -> None:
    env = gym.make("Hopper-v5")
    store = _store(tmp_path, env)
    with store.writer({"kind": "gym"}, keep_info=True) as w:
        rec = Recorder(env, w, keep_info=True)
        rec.reset(seed=0)
        for _ in range(3):
            rec.step(env.action_space.sample())
    import json

    info = json.loads(TransitionStore.open(store.path).read_numpy()["info"][0])
    assert "x_velocity" in info


def test_refuses_env_of_other_spaces(tmp_path: Path) -> None:
    store = _store(tmp_path, gym.make("CartPole-v1"))
    with (
        store.writer({"kind": "gym"}) as w,
        pytest.raises(InputError, match="has observation space"),
    ):
        Recorder(gym.make("Pendulum-v1"), w)


class _NanAfter(gym.Env):
    """A 1-D env whose observation turns NaN at global step ``bad_step``."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (1,), np.float64)
    action_space = gym.spaces.Discrete(2)

    def __init__(self, bad_step: int) -> None:
        self.bad_step, self.t, self.k = bad_step, 0, 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.k = 0
        return np.zeros(1), {}

    def step(self, action):
        self.t += 1
        self.k += 1
        obs = np.full(1, np.nan if self.t == self.bad_step else float(self.k))
        return obs, 1.0, self.k >= 3, False, {}


def test_refused_episode_does_not_block_the_good_ones(tmp_path: Path) -> None:
    env = _NanAfter(bad_step=5)
    store = TransitionStore.create(tmp_path / "ds", env.observation_space, env.action_space)
    with store.writer({"kind": "gym"}) as w:
        rec = Recorder(env, w)
        rec.reset()
        for _ in range(3):  # one good episode
            rec.step(0)
        rec.reset()
        rec.step(0)
        with pytest.raises(InputError, match="NaN"):
            rec.step(0)  # step 5 is NaN; the episode is cut here... and refused at its end
            rec.step(0)
    data = TransitionStore.open(store.path).read_numpy()
    assert len(data["reward"]) == 3  # the good episode, committed on close
