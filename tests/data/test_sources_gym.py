"""Collection on real Gymnasium envs: budgets, seeding, policies, durability, refusals."""

from __future__ import annotations

import gc
import json
import re
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from rehearsal_data.data.policy import detect_algo
from rehearsal_data.data.sources import IngestOptions, ingest
from rehearsal_data.data.store import TransitionStore
from rehearsal_data.errors import InputError, RehearsalError


class LineEnv(gym.Env):
    """x' = x + a, reward = -|x'|, terminated when |x'| > limit; optionally crashes at a global step."""

    observation_space = spaces.Box(-np.inf, np.inf, (2,), np.float64)
    action_space = spaces.Box(-1.0, 1.0, (1,), np.float64)
    total_steps = 0

    def __init__(self, crash_at: int | None = None, limit: float = 2.0) -> None:
        self.crash_at = crash_at
        self.limit = limit

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.x = float(self.np_random.uniform(-0.5, 0.5))
        self.t = 0
        return np.array([self.x, 0.0]), {}

    def step(self, action: Any):
        LineEnv.total_steps += 1
        if self.crash_at is not None and LineEnv.total_steps >= self.crash_at:
            raise RuntimeError("the robot fell over")
        self.x += float(np.asarray(action).reshape(-1)[0])
        self.t += 1
        return (
            np.array([self.x, float(self.t)]),
            -abs(self.x),
            abs(self.x) > self.limit,
            False,
            {"x": self.x},
        )


@pytest.fixture(autouse=True)
def line_env() -> None:
    LineEnv.total_steps = 0
    if "test/Line-v0" not in gym.registry:
        gym.register("test/Line-v0", entry_point=LineEnv, max_episode_steps=20)


def read(path: Path) -> dict[str, np.ndarray]:
    return TransitionStore.open(path).read_numpy()


def test_steps_budget_is_exact_and_cut_episode_is_truncated(tmp_path: Path) -> None:
    result = ingest("gym:Pendulum-v1", tmp_path / "ds", IngestOptions(steps=450, seed=0))
    assert (result.version, result.added_transitions, result.added_episodes) == (1, 450, 3)
    got = read(tmp_path / "ds")
    ends = np.flatnonzero(got["truncated"])
    np.testing.assert_array_equal(ends, [199, 399, 449])
    assert got["step"][-1] == 49 and not got["terminated"].any()
    store = TransitionStore.open(tmp_path / "ds")
    assert store.env_id == "Pendulum-v1"
    assert store.history()[-1].source == {
        "kind": "gym",
        "env_id": "Pendulum-v1",
        "policy": "random",
        "seed": 0,
        "steps": 450,
    }


def test_episodes_budget_and_discrete_actions(tmp_path: Path) -> None:
    result = ingest("gym:CartPole-v1", tmp_path / "ds", IngestOptions(episodes=3, seed=1))
    assert result.added_episodes == 3
    got = read(tmp_path / "ds")
    assert set(np.unique(got["action"])) == {0.0, 1.0}
    last_rows = np.r_[np.flatnonzero(np.diff(got["episode_id"])), len(got["reward"]) - 1]
    assert (got["terminated"] | got["truncated"])[last_rows].all()
    assert TransitionStore.open(tmp_path / "ds").action_space == spaces.Discrete(2)


def test_same_seed_same_data(tmp_path: Path) -> None:
    for name, seed in (("a", 3), ("b", 3), ("c", 4)):
        ingest("gym:MountainCarContinuous-v0", tmp_path / name, IngestOptions(steps=50, seed=seed))
    a, b, c = (read(tmp_path / n) for n in "abc")
    np.testing.assert_array_equal(a["obs"], b["obs"])
    np.testing.assert_array_equal(a["action"], b["action"])
    assert not np.array_equal(a["action"], c["action"])


def test_hand_made_env_transitions_are_exact(tmp_path: Path) -> None:
    ingest("gym:test/Line-v0", tmp_path / "ds", IngestOptions(steps=60, seed=0, keep_info=True))
    got = read(tmp_path / "ds")
    np.testing.assert_allclose(got["next_obs"][:, 0], got["obs"][:, 0] + got["action"][:, 0])
    np.testing.assert_allclose(got["reward"], -np.abs(got["next_obs"][:, 0]))
    np.testing.assert_array_equal(got["terminated"], np.abs(got["next_obs"][:, 0]) > 2)
    np.testing.assert_allclose([json.loads(s)["x"] for s in got["info"]], got["next_obs"][:, 0])
    # Continuing episodes chain: next_obs of one step is obs of the next.
    same = np.diff(got["episode_id"]) == 0
    np.testing.assert_allclose(got["next_obs"][:-1][same], got["obs"][1:][same])


def test_hopper_briefly_with_infos(tmp_path: Path) -> None:
    ingest("gym:Hopper-v5", tmp_path / "ds", IngestOptions(steps=100, seed=0, keep_info=True))
    got = read(tmp_path / "ds")
    assert got["obs"].shape == (100, 11) and got["action"].shape == (100, 3)
    assert "x_position" in json.loads(got["info"][0])
    assert got["truncated"][-1]


def test_crash_keeps_finished_episodes(tmp_path: Path) -> None:
    if "test/CrashingLine-v0" not in gym.registry:
        gym.register(
            "test/CrashingLine-v0",
            entry_point=LineEnv,
            max_episode_steps=5,
            kwargs={"crash_at": 13, "limit": np.inf},
        )
    message = (
        r"gym:test/CrashingLine-v0: the env or policy failed \(RuntimeError: the robot fell over\); "
        r"the 12 transitions recorded before it are committed as version 1"
    )
    with pytest.raises(RehearsalError, match=message):
        ingest("gym:test/CrashingLine-v0", tmp_path / "ds", IngestOptions(steps=100, seed=0))
    # Two whole 5-step episodes were finished before the crash at step 13; the writer's
    # close also keeps the two steps of the third, cut there and marked truncated.
    got = read(tmp_path / "ds")
    np.testing.assert_array_equal(got["episode_id"], [0] * 5 + [1] * 5 + [2] * 2)
    np.testing.assert_array_equal(np.flatnonzero(got["truncated"]), [4, 9, 11])


class NanLine(LineEnv):
    """LineEnv whose observation turns NaN at global step ``nan_at``."""

    nan_at = 13

    def step(self, action: Any):
        obs, reward, terminated, truncated, info = super().step(action)
        if LineEnv.total_steps == NanLine.nan_at:
            obs = np.full(2, np.nan)
        return obs, reward, terminated, truncated, info


def test_env_returning_nan_is_refused_and_earlier_episodes_kept(tmp_path: Path) -> None:
    if "test/NanLine-v0" not in gym.registry:
        gym.register(
            "test/NanLine-v0", entry_point=NanLine, max_episode_steps=5, kwargs={"limit": np.inf}
        )
    with pytest.raises(
        InputError, match=r"gym:test/NanLine-v0: .*column 'obs' holds NaN or inf"
    ) as excinfo:
        ingest("gym:test/NanLine-v0", tmp_path / "ds", IngestOptions(steps=30, seed=0))
    del excinfo  # let the failed writer go, as a process exit would
    gc.collect()
    # The next ingest commits whatever the failed one left behind: the two whole episodes
    # before the NaN are kept; the episode the NaN spoiled is refused.
    NanLine.nan_at = -1
    try:
        ingest("gym:test/NanLine-v0", tmp_path / "ds", IngestOptions(steps=5, seed=1))
    finally:
        NanLine.nan_at = 13
    got = read(tmp_path / "ds")
    assert len(got["reward"]) == 15 and np.isfinite(got["obs"]).all()
    np.testing.assert_array_equal(np.unique(got["episode_id"]), [0, 1, 2])


def _save(algo: str, env_id: str, path: Path) -> Path:
    import stable_baselines3 as sb3

    extra = {"buffer_size": 1000} if algo in ("sac", "td3", "dqn") else {}
    model = getattr(sb3, algo.upper())("MlpPolicy", env_id, seed=0, device="cpu", **extra)
    model.save(path)
    return path


@pytest.mark.parametrize(
    ("algo", "env_id"),
    [
        ("ppo", "Pendulum-v1"),
        ("a2c", "Pendulum-v1"),
        ("sac", "Pendulum-v1"),
        ("td3", "Pendulum-v1"),
        ("dqn", "CartPole-v1"),
    ],
)
def test_model_policy_algo_is_detected(tmp_path: Path, algo: str, env_id: str) -> None:
    model = _save(algo, env_id, tmp_path / "model.zip")
    assert detect_algo(model) == algo
    ingest(f"gym:{env_id}", tmp_path / "ds", IngestOptions(steps=20, seed=0, policy=str(model)))
    source = TransitionStore.open(tmp_path / "ds").history()[-1].source
    assert (source["policy"], source["algo"], source["deterministic"]) == (str(model), algo, False)
    assert source["normalizer"] is None  # no normalizer.json beside it, no --vecnormalize


def test_deterministic_model_actions_are_the_models(tmp_path: Path) -> None:
    from stable_baselines3 import PPO

    model_path = _save("ppo", "Pendulum-v1", tmp_path / "model.zip")
    options = IngestOptions(steps=30, seed=0, policy=str(model_path), deterministic=True)
    ingest("gym:Pendulum-v1", tmp_path / "ds", options)
    got = read(tmp_path / "ds")
    expected, _ = PPO.load(model_path, device="cpu").predict(
        got["obs"].astype(np.float32), deterministic=True
    )
    np.testing.assert_allclose(got["action"], np.clip(expected, -2, 2), atol=1e-5)


def test_model_for_other_spaces_is_refused(tmp_path: Path) -> None:
    model = _save("dqn", "CartPole-v1", tmp_path / "model.zip")
    with pytest.raises(
        InputError,
        match=r"the model's observation space Box\(4,\).*does not match the env's Box\(3,\)",
    ):
        ingest("gym:Pendulum-v1", tmp_path / "ds", IngestOptions(policy=str(model)))
    assert not (tmp_path / "ds").exists()


@pytest.mark.parametrize(
    ("source", "options", "message"),
    [
        ("gym:NoSuchEnv-v0", IngestOptions(), "gym:NoSuchEnv-v0: unknown or unavailable env id"),
        ("gym:", IngestOptions(), "gym:'': no env given"),
        ("gym:Pendulum-v1", IngestOptions(steps=5, episodes=5), "give one of them, not both"),
        ("gym:Pendulum-v1", IngestOptions(steps=0), "--steps must be at least 1, got 0"),
        (
            "gym:Pendulum-v1",
            IngestOptions(policy="nope.zip"),
            "--policy 'nope.zip': no such model file",
        ),
        ("gym:Pendulum-v1", IngestOptions(env_id="Pendulum-v1"), "--env applies only to"),
        (
            "gym:Pendulum-v1",
            IngestOptions(algo="ppo"),
            "--algo applies only with --policy MODEL.zip",
        ),
        ("gym:Pendulum-v1", IngestOptions(deterministic=True), "--deterministic applies only with"),
    ],
)
def test_refused_before_any_step(
    tmp_path: Path, source: str, options: IngestOptions, message: str
) -> None:
    with pytest.raises(InputError, match=re.escape(message)):
        ingest(source, tmp_path / "ds", options)
    assert not (tmp_path / "ds").exists()


def test_append_with_other_spaces_is_refused(tmp_path: Path) -> None:
    ingest("gym:Pendulum-v1", tmp_path / "ds", IngestOptions(steps=10, seed=0))
    with pytest.raises(InputError, match=r"env CartPole-v1 has observation space Box\(4,\)"):
        ingest("gym:CartPole-v1", tmp_path / "ds", IngestOptions(steps=10, seed=0))
    assert TransitionStore.open(tmp_path / "ds").version == 1


def test_progress_adds_up_to_the_budget(tmp_path: Path) -> None:
    calls: list[int] = []
    ingest("gym:Pendulum-v1", tmp_path / "a", IngestOptions(steps=700, seed=0), calls.append)
    assert sum(calls) == 700 and max(calls) <= 256
    calls.clear()
    ingest("gym:CartPole-v1", tmp_path / "b", IngestOptions(episodes=3, seed=0), calls.append)
    assert calls == [1, 1, 1]


class BrokenEnv(LineEnv):
    def __init__(self) -> None:
        raise OSError("the serial port is busy")


class DictEnv(LineEnv):
    observation_space = spaces.Dict({"x": spaces.Box(-1, 1, (1,))})


@pytest.mark.parametrize(
    ("env_id", "entry_point", "error", "message"),
    [
        (
            "test/Broken-v0",
            BrokenEnv,
            RehearsalError,
            "making the env failed (OSError: the serial port is busy)",
        ),
        ("test/Dict-v0", DictEnv, InputError, "rehearsal needs a Box observation space, got Dict"),
    ],
)
def test_envs_that_cannot_be_used(
    tmp_path: Path, env_id: str, entry_point, error, message: str
) -> None:
    if env_id not in gym.registry:
        gym.register(env_id, entry_point=entry_point, disable_env_checker=True)
    with pytest.raises(error, match=re.escape(message)):
        ingest(f"gym:{env_id}", tmp_path / "ds")
    assert not (tmp_path / "ds").exists()
