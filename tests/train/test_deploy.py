"""``run_policy``: a trained policy on the system, with its normalizer; recorded durably."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from rehearsal_data.data.store import TransitionStore
from rehearsal_data.errors import InputError, RehearsalError
from rehearsal_data.train.deploy import run_policy
from tests import own_envs
from tests.train.trainer_helpers import train_own_env

ENV = "tests.own_envs:Drift"


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    run, _ = train_own_env(tmp_path_factory.mktemp("deploy"))
    return run


def sb3_alone(folder: Path, episodes: int, seed: int, normalize: bool = True) -> list[float]:
    """The returns of the policy in ``folder`` loaded with SB3 alone, as docs/training.md shows."""
    from stable_baselines3 import PPO

    model = PPO.load(folder / "model.zip", device="cpu")
    stats = json.loads((folder / "normalizer.json").read_text())
    mean, var = np.array(stats["obs_mean"]), np.array(stats["obs_var"])

    def act(obs: np.ndarray) -> np.ndarray:
        seen = obs
        if normalize and stats and stats["norm_obs"]:
            seen = np.clip(
                (obs - mean) / np.sqrt(var + 1e-8), -stats["clip_obs"], stats["clip_obs"]
            )
        return model.predict(seen, deterministic=True)[0]

    env, returns = own_envs.Drift(), []
    for k in range(episodes):
        obs, _ = env.reset(seed=seed + k)
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(act(obs))
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    return returns


def test_the_policy_acts_on_normalized_observations_as_sb3_alone_would(run_dir: Path) -> None:
    result = run_policy(str(run_dir / "best"), ENV, episodes=3, seed=5)
    assert result.episodes == 3 and result.lengths == (own_envs.EPISODE,) * 3
    assert result.steps == 3 * own_envs.EPISODE
    assert result.returns == pytest.approx(sb3_alone(run_dir / "best", 3, 5))
    # Without its normalizer the same model acts otherwise: the check above can fail.
    assert result.returns != pytest.approx(sb3_alone(run_dir / "best", 3, 5, normalize=False))
    assert result.policy["normalizer"]["norm_obs"] is True
    assert result.mean_return == pytest.approx(np.mean(result.returns))
    assert result.std_return == pytest.approx(np.std(result.returns))


def test_a_run_folder_means_its_last_checkpoint(run_dir: Path) -> None:
    result = run_policy(str(run_dir), ENV, episodes=2, seed=0)
    assert result.policy["run"] == str(run_dir)
    last = run_dir / "checkpoints" / result.policy["checkpoint"]
    assert result.returns == pytest.approx(sb3_alone(last, 2, 0))


def test_the_env_is_opened_once_and_closed(run_dir: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    closed: list[int] = []
    monkeypatch.setattr(own_envs.Drift, "close", lambda self: closed.append(1), raising=False)
    before = own_envs.Drift.made
    run_policy(str(run_dir), "tests.own_envs:make_drift", episodes=2)
    assert own_envs.Drift.made == before + 1 and closed == [1]


def test_record_adds_one_version_of_every_step(run_dir: Path, tmp_path: Path) -> None:
    result = run_policy(str(run_dir / "best"), ENV, episodes=3, seed=1, record=tmp_path / "ds")
    store = TransitionStore.open(tmp_path / "ds")
    assert result.version == store.version == 1
    assert store.count() == (result.steps, 3)
    cols = store.read_numpy()
    for k, ret in enumerate(result.returns):
        assert cols["reward"][cols["episode_id"] == cols["episode_id"][k * 25]].sum() == (
            pytest.approx(ret)
        )
    source = store.history()[-1].source
    assert source["kind"] == "run" and source["env_id"] == ENV
    assert source["policy"] == str(run_dir / "best" / "model.zip") and source["seed"] == 1
    assert store.env_id == ENV
    again = run_policy("random", ENV, episodes=1, record=tmp_path / "ds")
    assert again.version == 2 and again.transitions == result.steps + own_envs.EPISODE


def test_a_failing_env_keeps_the_episodes_recorded_before(run_dir: Path, tmp_path: Path) -> None:
    with pytest.raises(
        RehearsalError,
        match=re.escape(
            "--env tests.own_envs:Flaky: the env or policy failed (OSError: the link dropped); "
            "the 29 transitions recorded before it are committed as version 1"
        ),
    ):
        run_policy(str(run_dir), "tests.own_envs:Flaky", episodes=3, record=tmp_path / "ds")
    # The whole first episode, and the 4 steps of the second before the link dropped, cut there.
    cols = TransitionStore.open(tmp_path / "ds").read_numpy()
    assert len(cols["reward"]) == 29 and cols["truncated"].sum() == 2


def test_random_is_a_seeded_baseline() -> None:
    a = run_policy("random", ENV, episodes=2, seed=3)
    assert a.returns == run_policy("random", ENV, episodes=2, seed=3).returns
    assert a.returns != run_policy("random", ENV, episodes=2, seed=4).returns


@pytest.mark.parametrize(
    ("env", "kwargs", "message"),
    [
        (
            "Pendulum-v1",
            {},
            "the model's observation space Box(1,) float32 [-10, 10] does not "
            "match the env's Box(3,)",
        ),
        (ENV, {"episodes": 0}, "--episodes: expected an integer >= 1, got 0"),
        (ENV, {"record": "ds@2"}, "--record 'ds@2': a run appends a new version"),
        ("no_such_module_here:Env", {}, "--env no_such_module_here:Env: cannot import module"),
    ],
)
def test_bad_input_before_the_first_step(
    run_dir: Path, tmp_path: Path, env: str, kwargs: dict, message: str
) -> None:
    args = {"episodes": 1, "record": tmp_path / "ds", **kwargs}
    with pytest.raises(InputError, match=re.escape(message)):
        run_policy(str(run_dir), env, **args)
    assert not (tmp_path / "ds").exists()
