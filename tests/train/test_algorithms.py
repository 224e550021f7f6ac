"""Models whose learning-rate and clip schedules follow the run's real budget."""

from __future__ import annotations

import gymnasium as gym
import pytest
import torch
from stable_baselines3.common.vec_env import DummyVecEnv

from rehearsal_data.errors import InputError
from rehearsal_data.train.algorithms import build_model, load_model
from rehearsal_data.train.callbacks import RealProgress
from rehearsal_data.train.presets import PRESETS


def _venv() -> DummyVecEnv:
    return DummyVecEnv([lambda: gym.make("Pendulum-v1")])


def test_linear_schedules_read_the_real_budget_not_sb3_progress() -> None:
    progress = RealProgress(1000)
    model = build_model(
        "ppo",
        _venv(),
        {"learning_rate": "lin_1e-3", "clip_range": 0.3, "n_steps": 64},
        {},
        progress,
        seed=0,
    )
    # SB3 passes its own per-learn progress; the schedules ignore it.
    assert model.lr_schedule(0.0) == pytest.approx(1e-3)
    progress.real_steps = 250
    assert model.lr_schedule(1.0) == pytest.approx(0.75e-3)
    assert model.clip_range(0.0) == pytest.approx(0.3)


def test_load_rebinds_schedules_to_the_new_counter(tmp_path) -> None:
    model = build_model(
        "a2c", _venv(), {"learning_rate": "lin_1e-3"}, {}, RealProgress(100), seed=0
    )
    model.save(tmp_path / "m.zip")
    fresh = RealProgress(100, real_steps=50)
    loaded = load_model("a2c", tmp_path / "m.zip", {"learning_rate": "lin_1e-3"}, fresh)
    assert loaded.lr_schedule(1.0) == pytest.approx(0.5e-3)
    fresh.real_steps = 100
    assert loaded.lr_schedule(1.0) == 0.0


def test_zoo_preset_builds_the_tuned_ppo() -> None:
    p = PRESETS["zoo-ppo-hopper"]
    model = build_model(p.algo, _venv(), p.hyperparams, p.policy_kwargs, RealProgress(10), seed=0)
    assert model.n_steps == 512 and model.batch_size == 32 and model.gamma == 0.999
    assert model.policy.activation_fn is torch.nn.ReLU
    assert model.policy.log_std.detach().mean().item() == pytest.approx(-2.0)


@pytest.mark.parametrize(
    ("hp", "match"),
    [
        ({"learning_rate": "fast"}, "--hp learning_rate: expected a number or 'lin_<number>'"),
        ({"n_stepz": 3}, "--hp: PPO refused the hyperparameters"),
    ],
)
def test_bad_hyperparameters_are_input_errors(hp: dict, match: str) -> None:
    with pytest.raises(InputError, match=match):
        build_model("ppo", _venv(), hp, {}, RealProgress(10), seed=0)


def test_unknown_activation_is_named() -> None:
    with pytest.raises(InputError, match="activation_fn: expected one of"):
        build_model("ppo", _venv(), {}, {"activation_fn": "swishy"}, RealProgress(10), seed=0)


@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_off_policy_learners_on_discrete_actions_are_refused_by_name(algo: str) -> None:
    venv = DummyVecEnv([lambda: gym.make("CartPole-v1")])
    message = f"--algo {algo}: SB3's {algo.upper()} takes Box actions only, and this env's are Discrete(2)"
    with pytest.raises(InputError, match=message.replace("(", r"\(").replace(")", r"\)")):
        build_model(algo, venv, {}, {}, RealProgress(10), seed=0)
    assert build_model("ppo", venv, {}, {}, RealProgress(10), seed=0) is not None
