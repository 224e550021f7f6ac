"""Collection by a model trained on normalized observations: run folders, normalizer.json, VecNormalize.

The model must see the observations normalized exactly as in training; the dataset must
keep the raw ones the env returned.
"""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from rehearsal_data.data.sources import IngestOptions, ingest
from rehearsal_data.data.store import TransitionStore
from rehearsal_data.train.normalize import SharedNormalizer
from rehearsal_data.train.run import RunFolder, RunState

# Statistics far from Pendulum's raw observations (cos, sin in [-1, 1], speed in [-8, 8]),
# so that normalized and raw inputs are far apart and clipping at 5 is reached.
MEAN = np.array([0.5, -0.3, 2.0])
VAR = np.array([0.04, 0.09, 4.0])


def sensitive_ppo(seed: int) -> PPO:
    """An untrained PPO whose action mean reacts strongly to its input.

    A fresh policy's action head is initialized with gain 0.01, so its actions barely
    depend on the observation; scaled up, acting on raw instead of normalized inputs
    shows plainly in the actions.
    """
    model = PPO("MlpPolicy", "Pendulum-v1", seed=seed, device="cpu")
    model.policy.action_net.weight.data *= 50.0
    return model


def shared_normalizer(shift: float = 0.0) -> SharedNormalizer:
    normalizer = SharedNormalizer((3,), gamma=0.99, clip_obs=5.0)
    normalizer.obs_rms.mean = MEAN + shift
    normalizer.obs_rms.var = VAR.copy()
    return normalizer


def collect(
    tmp_path: Path, policy: Path, steps: int = 40, deterministic: bool = True, **options
) -> tuple[dict[str, np.ndarray], dict]:
    """Ingest ``steps`` Pendulum-v1 steps by ``policy``; the recorded arrays and the source."""
    options = IngestOptions(
        steps=steps, seed=0, policy=str(policy), deterministic=deterministic, **options
    )
    ingest("gym:Pendulum-v1", tmp_path / "ds", options)
    store = TransitionStore.open(tmp_path / "ds")
    return store.read_numpy(), store.history()[-1].source


def predicted(model: PPO, obs: np.ndarray) -> np.ndarray:
    action, _ = model.predict(obs, deterministic=True)
    return np.clip(action, -2.0, 2.0)


def assert_acts_on(got: dict[str, np.ndarray], model: PPO, normalized: np.ndarray) -> None:
    """The recorded actions are the model's on ``normalized``, and not on the raw obs."""
    np.testing.assert_allclose(got["action"], predicted(model, normalized), atol=1e-5)
    on_raw = predicted(model, got["obs"].astype(np.float32))
    assert np.abs(got["action"] - on_raw).max() > 0.05


def test_run_folder_uses_its_last_complete_checkpoint_and_normalizer(tmp_path: Path) -> None:
    run = RunFolder(tmp_path / "run")
    run.create()
    first, last = sensitive_ppo(0), sensitive_ppo(1)
    run.write_checkpoint(RunState("r", phases_done=1), first.save, shared_normalizer(1.0).save)
    run.write_checkpoint(RunState("r", phases_done=2), last.save, shared_normalizer().save)
    # A checkpoint being written when the run was killed is not complete: never used.
    (run.checkpoints / "phase-0003.tmp").mkdir()
    first.save(run.checkpoints / "phase-0003.tmp" / "model.zip")

    got, source = collect(tmp_path, run.path)
    checkpoint = run.checkpoints / "phase-0002"
    assert source["policy"] == str(checkpoint / "model.zip")
    assert (source["run"], source["checkpoint"]) == (str(run.path), "phase-0002")
    assert source["normalizer"] == {
        "kind": "rehearsal",
        "path": str(checkpoint / "normalizer.json"),
        "norm_obs": True,
    }
    assert_acts_on(got, last, shared_normalizer().normalize_obs(got["obs"]))


@pytest.mark.parametrize("form", ["model.zip", "checkpoint folder"])
def test_model_with_normalizer_json_beside_it(tmp_path: Path, form: str) -> None:
    folder = tmp_path / "phase-0007"
    folder.mkdir()
    model = sensitive_ppo(0)
    model.save(folder / "model.zip")
    shared_normalizer().save(folder / "normalizer.json")
    policy = folder / "model.zip" if form == "model.zip" else folder

    got, source = collect(tmp_path, policy)
    assert source["normalizer"]["path"] == str(folder / "normalizer.json")
    assert "run" not in source
    assert_acts_on(got, model, shared_normalizer().normalize_obs(got["obs"]))


def test_run_trained_without_normalizer_acts_on_raw_obs(tmp_path: Path) -> None:
    # The trainer writes "null" as the normalizer of a run without one.
    model = sensitive_ppo(0)
    model.save(tmp_path / "model.zip")
    (tmp_path / "normalizer.json").write_text("null\n")
    got, source = collect(tmp_path, tmp_path / "model.zip", steps=20)
    assert source["normalizer"] == {
        "kind": "rehearsal",
        "path": str(tmp_path / "normalizer.json"),
        "norm_obs": False,
    }
    np.testing.assert_allclose(
        got["action"], predicted(model, got["obs"].astype(np.float32)), atol=1e-5
    )


def save_vecnormalize(path: Path, env_id: str = "Pendulum-v1", **kwargs) -> VecNormalize:
    """A VecNormalize pickle as rl-zoo3 leaves it (``VecNormalize.save``), with set statistics."""
    normalizer = VecNormalize(DummyVecEnv([lambda: gym.make(env_id)]), **kwargs)
    if normalizer.norm_obs and env_id == "Pendulum-v1":
        normalizer.obs_rms.mean = MEAN.copy()
        normalizer.obs_rms.var = VAR.copy()
    normalizer.save(str(path))
    return normalizer


def test_vecnormalize_pickle_normalizes_as_sb3_does(tmp_path: Path) -> None:
    # A non-default epsilon and clip: both must come from the pickle.
    save_vecnormalize(tmp_path / "vecnormalize.pkl", clip_obs=3.0, epsilon=0.05)
    model = sensitive_ppo(0)
    model.save(tmp_path / "model.zip")
    got, source = collect(
        tmp_path, tmp_path / "model.zip", vecnormalize=str(tmp_path / "vecnormalize.pkl")
    )
    assert source["normalizer"] == {
        "kind": "vecnormalize",
        "path": str(tmp_path / "vecnormalize.pkl"),
        "norm_obs": True,
    }
    by_hand = np.clip((got["obs"] - MEAN) / np.sqrt(VAR + 0.05), -3.0, 3.0).astype(np.float32)
    assert_acts_on(got, model, by_hand)


def test_recorded_observations_are_the_envs_raw_ones(tmp_path: Path) -> None:
    save_vecnormalize(tmp_path / "vecnormalize.pkl", clip_obs=3.0)
    sensitive_ppo(0).save(tmp_path / "model.zip")
    got, _ = collect(
        tmp_path,
        tmp_path / "model.zip",
        steps=50,
        deterministic=False,  # sampled actions: any action, the recorded obs are the env's
        vecnormalize=str(tmp_path / "vecnormalize.pkl"),
    )
    # Replaying the recorded actions on a fresh env from the same seed gives exactly the
    # recorded observations: they are what the env returned, not what the model saw.
    env = gym.make("Pendulum-v1")
    obs, _ = env.reset(seed=0)
    for t in range(50):
        np.testing.assert_array_equal(got["obs"][t], obs)
        obs, *_ = env.step(got["action"][t].astype(np.float32))
        np.testing.assert_array_equal(got["next_obs"][t], obs)
    assert np.abs(got["obs"][:, 2]).max() > 3.0  # beyond the normalized range ±3


def test_vecnormalize_without_obs_normalization_leaves_obs_alone(tmp_path: Path) -> None:
    save_vecnormalize(tmp_path / "vecnormalize.pkl", norm_obs=False)
    model = sensitive_ppo(0)
    model.save(tmp_path / "model.zip")
    got, source = collect(
        tmp_path, tmp_path / "model.zip", steps=20, vecnormalize=str(tmp_path / "vecnormalize.pkl")
    )
    assert source["normalizer"]["norm_obs"] is False
    np.testing.assert_allclose(
        got["action"], predicted(model, got["obs"].astype(np.float32)), atol=1e-5
    )
