"""Minari source: a round trip through datasets built with Minari's own DataCollector."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

from rehearsal_data.data.sources import IngestOptions, ingest
from rehearsal_data.data.store import TransitionStore
from rehearsal_data.errors import InputError

minari = pytest.importorskip("minari")
pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")


class InfoCounter(gym.Wrapper):
    """Gives reset and step the same info keys (Minari needs one structure for all)."""

    def reset(self, **kwargs: Any):
        obs, _ = self.env.reset(**kwargs)
        self.t = 0
        return obs, {"t": np.int64(0), "x": np.float64(0.0)}

    def step(self, action: Any):
        obs, reward, terminated, truncated, _ = self.env.step(action)
        self.t += 1
        return obs, reward, terminated, truncated, {"t": np.int64(self.t), "x": np.float64(obs[0])}


def build(dataset_id: str, env_id: str, episodes: int, max_steps: int, seed: int = 0):
    env = minari.DataCollector(
        InfoCounter(gym.make(env_id, max_episode_steps=max_steps)), record_infos=True
    )
    env.action_space.seed(seed)
    for i in range(episodes):
        env.reset(seed=seed if i == 0 else None)
        while True:
            _, _, terminated, truncated, _ = env.step(env.action_space.sample())
            if terminated or truncated:
                break
    dataset = env.create_dataset(dataset_id=dataset_id, algorithm_name="random")
    env.close()
    return dataset


def test_round_trip_box(minari_root: Path, tmp_path: Path) -> None:
    dataset = build("test/pendulum-v0", "Pendulum-v1", episodes=3, max_steps=7)
    result = ingest("minari:test/pendulum-v0", tmp_path / "ds", IngestOptions(keep_info=True))
    assert (result.version, result.added_transitions, result.added_episodes) == (1, 21, 3)
    store = TransitionStore.open(tmp_path / "ds")
    assert store.env_id == "Pendulum-v1"
    assert store.observation_space == dataset.observation_space
    assert store.action_space == dataset.action_space
    got = store.read_numpy()
    for i, episode in enumerate(dataset.iterate_episodes()):
        rows = got["episode_id"] == i
        np.testing.assert_allclose(got["obs"][rows], episode.observations[:-1])
        np.testing.assert_allclose(got["next_obs"][rows], episode.observations[1:])
        np.testing.assert_allclose(got["action"][rows], episode.actions)
        np.testing.assert_allclose(got["reward"][rows], episode.rewards)
        np.testing.assert_array_equal(got["terminated"][rows], episode.terminations)
        np.testing.assert_array_equal(got["truncated"][rows], episode.truncations)
        np.testing.assert_array_equal(got["step"][rows], np.arange(7))
        # Transition t keeps the info its step returned: Minari's infos[t + 1].
        infos = [json.loads(s) for s in got["info"][rows]]
        assert [d["t"] for d in infos] == list(range(1, 8))
        np.testing.assert_allclose([d["x"] for d in infos], episode.observations[1:, 0])
    assert store.history()[-1].source["dataset_id"] == "test/pendulum-v0"


def test_round_trip_discrete_and_append(minari_root: Path, tmp_path: Path) -> None:
    dataset = build("test/cartpole-v0", "CartPole-v1", episodes=2, max_steps=30)
    first = ingest("minari:test/cartpole-v0", tmp_path / "ds")
    second = ingest("minari:test/cartpole-v0", tmp_path / "ds")
    assert (second.version, second.transitions, second.episodes) == (2, 2 * dataset.total_steps, 4)
    assert first.added_transitions == dataset.total_steps
    got = TransitionStore.open(tmp_path / "ds").read_numpy(columns=["action", "info"])
    assert set(np.unique(got["action"])) <= {0.0, 1.0}
    assert all(v is None for v in got["info"])  # infos only when asked


def test_missing_dataset_names_id_and_path(minari_root: Path, tmp_path: Path) -> None:
    message = f"minari dataset 'test/nothing-v0' not found under '{minari_root}'"
    with pytest.raises(InputError, match=re.escape(message)):
        ingest("minari:test/nothing-v0", tmp_path / "ds")
    assert not (tmp_path / "ds").exists()


def test_spaces_must_match_on_append(minari_root: Path, tmp_path: Path) -> None:
    build("test/pendulum-v0", "Pendulum-v1", episodes=1, max_steps=5)
    build("test/cartpole-v0", "CartPole-v1", episodes=1, max_steps=5)
    ingest("minari:test/pendulum-v0", tmp_path / "ds")
    with pytest.raises(InputError, match=r"observation space Box\(4,\).*the dataset has Box\(3,\)"):
        ingest("minari:test/cartpole-v0", tmp_path / "ds")
    assert TransitionStore.open(tmp_path / "ds").version == 1


def test_keep_info_without_infos_notes_it(
    minari_root: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    env = minari.DataCollector(gym.make("CartPole-v1", max_episode_steps=4))  # no infos recorded
    env.reset(seed=0)
    while not any(env.step(env.action_space.sample())[2:4]):
        pass
    env.create_dataset(dataset_id="test/bare-v0", algorithm_name="random")

    def no_download(*args: Any, **kwargs: Any) -> None:
        raise AssertionError("download_dataset was called")

    monkeypatch.setattr(minari.storage.hosting, "download_dataset", no_download)
    result = ingest("minari:test/bare-v0", tmp_path / "ds", IngestOptions(keep_info=True))
    assert result.notes == (
        "minari dataset 'test/bare-v0' records no infos; each kept info is '{}'",
    )
    infos = TransitionStore.open(tmp_path / "ds").read_numpy(columns=["info"])["info"]
    assert list(infos) == ["{}"] * result.added_transitions
