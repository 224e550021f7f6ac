"""``TrainConfig``: the trainer's preset under what was given, evaluation defaults and budget, old run folders."""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import numpy as np
import pytest

from rehearsal_data.errors import InputError
from rehearsal_data.options import option_values
from rehearsal_data.sim.options import SIM_PRESETS, SimEnvConfig
from rehearsal_data.train.config import TrainConfig
from tests.train.trainer_helpers import make_sim


def test_the_options_given_lie_over_the_trainers_preset() -> None:
    assert TrainConfig(env_id="Pendulum-v1", out="r").sim_options == SIM_PRESETS["default"]
    given = TrainConfig(env_id="Pendulum-v1", out="r", sim_options={"horizon": 0, "k": 2})
    assert given.sim_options == dataclasses.replace(SIM_PRESETS["default"], horizon=None, k=2)
    whole = SimEnvConfig(lookup="action")  # a whole config is taken as it is
    assert TrainConfig(env_id="Pendulum-v1", out="r", sim_options=whole).sim_options is whole
    # SAC and TD3 lay theirs over the off-policy preset, a whole config still as it is.
    sac = TrainConfig(env_id="Pendulum-v1", out="r", algo="td3", sim_options={"k": 8})
    assert SIM_PRESETS["offpolicy"] == dataclasses.replace(
        SIM_PRESETS["default"], combine="linear", k=32, terminate="tree"
    )
    assert sac.sim_options == dataclasses.replace(SIM_PRESETS["offpolicy"], k=8)
    assert (
        TrainConfig(env_id="Pendulum-v1", out="r", algo="sac").sim_options
        == (SIM_PRESETS["offpolicy"])
    )
    assert (
        TrainConfig(env_id="Pendulum-v1", out="r", algo="sac", sim_options=whole).sim_options
        is whole
    )
    # The trainer gathers the start states at run time: none are needed here.
    states = TrainConfig(env_id="Pendulum-v1", out="r", sim="sim0", sim_options={"start": "states"})
    assert states.validate().sim_options.start == "states"


def test_bad_sim_options_name_the_field_not_a_flag() -> None:
    with pytest.raises(
        InputError, match=re.escape("sim_options.horzion: unknown option; did you mean horizon?")
    ):
        TrainConfig(env_id="Pendulum-v1", out="r", sim_options={"horzion": 5})
    with pytest.raises(
        InputError, match=re.escape("sim_options.horizon: expected an integer >= 1, got -1")
    ):
        TrainConfig(env_id="Pendulum-v1", out="r", sim_options={"horizon": -1})
    with pytest.raises(
        InputError, match=re.escape("sim_options.start_states: filled in by the trainer")
    ):
        TrainConfig(
            env_id="Pendulum-v1",
            out="r",
            sim_options=SimEnvConfig(start="states", start_states=np.zeros((1, 3))),
        )


def test_config_json_records_every_option_and_reads_back_the_same(tmp_path: Path) -> None:
    config = TrainConfig(
        env_id="Pendulum-v1", out="r", sim_options={"uncertainty_weights": "1,1,1,0"}
    )
    config.save(tmp_path / "config.json")
    written = json.loads((tmp_path / "config.json").read_text())["sim_options"]
    assert written == {**option_values(SIM_PRESETS["default"]), "uncertainty_weights": [1, 1, 1, 0]}
    assert "start_states" not in written
    assert TrainConfig.load(tmp_path / "config.json") == config


def _write_old_config(folder: Path, sim_options: object) -> Path:
    # A config.json as earlier versions wrote it: fields of their day, options as given.
    old = {
        "env_id": "Hopper-v5", "out": str(folder), "sim": "sim0", "algo": "ppo",
        "real_budget": 100000, "schedule": "real:2048,sim:8192", "dataset": None, "seed": 0,
        "n_envs": 1, "hyperparams": {}, "policy_kwargs": {}, "normalize": True,
        "normalize_reward": True, "normalizer_update": "real", "normalizer_init": True,
        "sim_options": sim_options, "recompile": True, "refit_growth": 0.0,
        "eval_episodes": 10, "eval_every": 0, "sim_eval_episodes": 5, "well_covered": 4,
        "bc_init": False, "bc_top": 1.0, "bc_epochs": 10, "preset": None, "device": "cpu",
    }  # fmt: skip
    path = folder / "config.json"
    path.write_text(json.dumps(old, indent=2))
    return path


@pytest.mark.parametrize(
    ("written", "meant"),
    [
        # Before the trainer had defaults of its own: the options given, the rest the sim env's.
        (
            {"start": "episode_starts"},
            SimEnvConfig(start="episode_starts", halt_reward="min", linear_bound="none"),
        ),
        (None, SimEnvConfig(halt_reward="min", linear_bound="none")),
        ({}, SimEnvConfig(halt_reward="min", linear_bound="none")),
        # With the trainer's defaults written out, but before HALT's "worst" reward.
        (
            {
                "start": "recent",
                "recent_n": 20000,
                "horizon": 50,
                "lookup": "joint",
                "next_obs": "delta",
                "pessimism": "halt",
                "halt_threshold": 0.7,
            },
            SimEnvConfig(
                start="recent",
                horizon=50,
                lookup="joint",
                next_obs="delta",
                pessimism="halt",
                halt_threshold=0.7,
                halt_reward="min",
                linear_bound="none",
            ),
        ),
        # A full-length run: horizon written as null.
        (
            {"horizon": None, "halt_reward": "worst"},
            SimEnvConfig(halt_reward="worst", linear_bound="none"),
        ),
        # Before the local linear fit was bounded by its neighbours' answers.
        (
            {"next_obs": "delta", "combine": "linear", "k": 32, "halt_reward": "worst"},
            SimEnvConfig(next_obs="delta", combine="linear", k=32, linear_bound="none"),
        ),
        # Since: as written.
        (
            {"next_obs": "delta", "combine": "linear", "k": 32, "linear_bound": "neighbours"},
            SimEnvConfig(next_obs="delta", combine="linear", k=32, halt_reward="min"),
        ),
    ],
)
def test_an_old_config_json_loads_with_the_meaning_it_had(tmp_path: Path, written, meant) -> None:
    config = TrainConfig.load(_write_old_config(tmp_path, written))
    assert config.sim_options == meant


def test_real_evaluation_is_opt_in_with_a_simulator_and_has_its_own_budget() -> None:
    with_sim = TrainConfig(env_id="Pendulum-v1", out="r", sim="sim", real_budget=4096)
    assert (with_sim.eval_episodes, with_sim.eval_budget, with_sim.best_by()) == (0, 0, "sim")
    assert with_sim.evaluates  # in the simulator
    real_only = TrainConfig(env_id="Pendulum-v1", out="r", schedule="real-only", real_budget=4096)
    assert (real_only.eval_episodes, real_only.eval_budget, real_only.best_by()) == (
        10, 4096, "real",
    )  # fmt: skip
    opted_in = TrainConfig(env_id="Pendulum-v1", out="r", sim="sim", eval_episodes=5)
    assert opted_in.eval_budget == opted_in.real_budget
    # Its real evaluations are paid for: they pick the kept policy, not the simulator.
    assert opted_in.best_by() == "real"
    assert dataclasses.replace(opted_in, keep_best="sim").best_by() == "sim"
    nothing = TrainConfig(
        env_id="Pendulum-v1", out="r", sim="sim", sim_eval_episodes=0, keep_best="off"
    )
    assert not nothing.evaluates


def test_sim_eval_lookup_is_same_or_a_preset_and_needs_a_simulator() -> None:
    assert TrainConfig(env_id="Pendulum-v1", out="r", sim="sim").sim_eval_lookup == "same"
    for name in ("paper", "default", "offpolicy"):
        TrainConfig(env_id="Pendulum-v1", out="r", sim="sim", sim_eval_lookup=name).validate()
    with pytest.raises(InputError, match=r"`sim_eval_lookup`: expected one of \['same', 'paper'"):
        TrainConfig(env_id="Pendulum-v1", out="r", sim="sim", sim_eval_lookup="delta").validate()
    with pytest.raises(InputError, match="`sim_eval_lookup` 'default': needs `sim`"):
        TrainConfig(
            env_id="Pendulum-v1", out="r", schedule="real-only", sim_eval_lookup="default"
        ).validate()


def test_eval_budget_is_checked() -> None:
    with pytest.raises(
        InputError, match=re.escape("`eval_budget`: expected an integer >= 0, got -1")
    ):
        TrainConfig(env_id="Pendulum-v1", out="r", eval_budget=-1).validate()
    with pytest.raises(
        InputError, match=re.escape("`eval_budget`: 0 leaves no real step for `eval_episodes` 10")
    ):
        TrainConfig(env_id="Pendulum-v1", out="r", schedule="real-only", eval_budget=0).validate()
    with pytest.raises(
        InputError, match=re.escape("`keep_best` 'real': needs `eval_episodes` > 0")
    ):
        TrainConfig(env_id="Pendulum-v1", out="r", sim="s", keep_best="real").validate()
    with pytest.raises(
        InputError, match=re.escape("`env_id`: expected an env id or an env factory")
    ):
        TrainConfig(env_id=3, out="r").validate()  # type: ignore[arg-type]


def test_a_config_json_from_before_the_eval_budget_reads_without_a_limit(tmp_path: Path) -> None:
    config = TrainConfig.load(_write_old_config(tmp_path, {}))
    assert config.eval_episodes == 10 and config.eval_budget >= 2**62


def test_an_env_factory_is_recorded_by_its_module_and_name(tmp_path: Path) -> None:
    import gymnasium as gym

    def pendulum() -> gym.Env:
        return gym.make("Pendulum-v1")

    config = TrainConfig(env_id=pendulum, out=str(tmp_path / "r"))
    assert (
        config.env_name
        == f"{__name__}:test_an_env_factory_is_recorded_by_its_module_and_name.<locals>.pendulum"
    )
    config.save(tmp_path / "config.json")
    assert TrainConfig.load(tmp_path / "config.json").env_id == config.env_name


def test_algo_auto_picks_sac_on_a_box_artifact_and_ppo_otherwise(tmp_path: Path) -> None:
    _, box = make_sim(tmp_path / "box", steps=300, cells=5)
    _, discrete = make_sim(tmp_path / "discrete", "CartPole-v1", steps=300, cells=5)

    def algo(**fields) -> str:
        return TrainConfig(env_id="Pendulum-v1", out=str(tmp_path / "r"), **fields).algo

    assert algo(sim=str(box)) == "sac"
    # SAC's schedule and simulator follow from the resolved algorithm.
    sac = TrainConfig(env_id="Pendulum-v1", out="r", sim=str(box))
    assert sac.schedule == "real:2048" and sac.sim_options == SIM_PRESETS["offpolicy"]
    assert algo(sim=str(discrete)) == "ppo"  # SB3's SAC takes no Discrete actions
    assert algo() == "ppo"  # no simulator
    # A schedule with simulated phases is one only PPO and A2C run.
    assert algo(sim=str(box), schedule="real:2048,sim:8192") == "ppo"
    assert algo(sim=str(box), schedule="real:1000") == "sac"
    assert algo(sim=str(box), hyperparams={"n_epochs": 2}) == "ppo"  # PPO's own
    assert algo(sim=str(box), hyperparams={"learning_starts": 10}) == "sac"
    assert algo(sim=str(box), algo="td3") == "td3"  # a given one wins
    # An artifact that cannot be read: the run refuses it by name when it loads it.
    assert algo(sim=str(tmp_path / "missing")) == "ppo"
    # config.json records the resolved algorithm, so a resumed run trains the same one.
    assert json.loads(json.dumps(sac.to_dict()))["algo"] == "sac"


def test_the_on_policy_hyperparameters_are_ppos_or_a2cs_and_not_sacs_or_td3s() -> None:
    import inspect

    from stable_baselines3 import A2C, PPO, SAC, TD3

    from rehearsal_data.train.config import ON_POLICY_HYPERPARAMS

    def takes(cls) -> set[str]:
        return set(inspect.signature(cls.__init__).parameters)

    for name in ON_POLICY_HYPERPARAMS:
        assert name in takes(PPO) | takes(A2C), name
        # SAC's n_steps is an n-step return (SB3 >= 2.7), rarely what a user means.
        assert name == "n_steps" or name not in takes(SAC) | takes(TD3), name
