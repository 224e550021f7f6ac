"""Presets, and a TrainConfig from flat keys as a bench grid gives them."""

from __future__ import annotations

import re

import pytest

from rehearsal_data.errors import InputError
from rehearsal_data.train.presets import config_from_keys


def test_config_keys_map_one_to_one_onto_the_trainer_config() -> None:
    keys = {
        "sim_horizon": 20,
        "sim_eval_episodes": 3,  # the trainer's own field, not a simulator option
        "rollout_ratio": 0.25,
        "bc_init": True,
        "normalize": False,
        "refit_growth": 2,
        "hp": ["n_steps=64", "learning_rate=lin_3e-4"],
        "preset": "zoo-ppo-hopper",
    }
    cfg = config_from_keys(keys, env_id="Pendulum-v1", out="run", seed=3)
    assert cfg.sim_options.horizon == 20 and cfg.sim_eval_episodes == 3
    assert cfg.rollouts.ratio == 0.25
    assert cfg.bc_init is True and cfg.normalize is False
    assert cfg.refit_growth == 2.0 and isinstance(cfg.refit_growth, float)
    # hp lies over the preset's hyperparameters, as --hp does.
    assert cfg.hyperparams["n_steps"] == 64 and cfg.hyperparams["batch_size"] == 32
    assert cfg.hyperparams["learning_rate"] == "lin_3e-4"
    assert (cfg.preset, cfg.env_id, cfg.out, cfg.seed) == (
        "zoo-ppo-hopper",
        "Pendulum-v1",
        "run",
        3,
    )


def test_an_unknown_config_key_is_refused_by_name() -> None:
    with pytest.raises(InputError, match=re.escape("unknown training options ['evall_every']")):
        config_from_keys({"evall_every": 5}, env_id="Pendulum-v1", out="run")
    with pytest.raises(
        InputError, match=re.escape("sim_options.horzion: unknown option; did you mean horizon")
    ):
        config_from_keys({"sim_horzion": 5}, env_id="Pendulum-v1", out="run")
