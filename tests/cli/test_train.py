"""``rehearsal train`` through the CLI: the JSON contract, presets, resume, bad input → exit 2."""

from __future__ import annotations

import csv
import dataclasses
import json
import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cli.main import app
from rehearsal_data.options import option_values, options_of
from rehearsal_data.sim.options import SIM_PRESETS, SimEnvConfig
from tests.train.trainer_helpers import make_sim

runner = CliRunner()
JSON_FIELDS = {"run_dir", "real_steps", "sim_steps", "eval_steps", "initial_artifact_id", "artifact_id",
               "dataset_version", "eval", "best"}  # fmt: skip
# PPO's hyperparameters, so PPO (on a Box artifact --algo would default to SAC).
HP = ["--algo", "ppo", "--hp", "n_steps=64", "--hp", "batch_size=32", "--hp", "n_epochs=1"]
TINY = [*HP, "--eval-episodes", "1", "--eval-budget", "5000", "--sim-eval-episodes", "1"]


def run(*args: object):
    return runner.invoke(app, ["train", *[str(a) for a in args]])


def test_json_summary_with_a_simulator(tmp_path: Path) -> None:
    data, sim = make_sim(tmp_path)
    result = run(
        "--sim",
        sim,
        "--env",
        "Pendulum-v1",
        "--real-budget",
        300,
        "--schedule",
        "real:200,sim:128",
        "--sim-horizon",
        20,
        "--sim-start",
        "recent",
        "--out",
        tmp_path / "run",
        "--json",
        *TINY,
    )
    assert result.exit_code == 0, result.stderr
    out = json.loads(result.stdout)  # exactly one JSON object on stdout
    assert set(out) >= JSON_FIELDS
    assert out["real_steps"] == 300 and out["sim_steps"] == 256
    assert out["initial_artifact_id"] != out["artifact_id"]
    # It evaluates for real (TINY): those paid-for evaluations pick the kept policy.
    assert out["best"]["by"] == "real" and out["best"]["path"] == str(tmp_path / "run" / "best")
    assert (
        set(out["eval"]) >= {"mean_return", "std_return", "episodes"}
        and out["eval"]["episodes"] == 1
    )
    config = json.loads((tmp_path / "run" / "config.json").read_text())
    # The flags given, over the trainer's defaults, recorded resolved: every option.
    assert config["sim_options"] == {**option_values(SIM_PRESETS["default"]), "horizon": 20}
    assert config["dataset"] is None and out["dataset"] == str(data.resolve())


def test_env_defaults_to_the_one_the_artifact_was_made_from(tmp_path: Path) -> None:
    _, sim = make_sim(tmp_path)
    result = run("--sim", sim, "--real-budget", 100, "--schedule", "real:100,sim:64",
                 "--out", tmp_path / "run", "--json", *TINY)  # fmt: skip
    assert result.exit_code == 0, result.stderr
    assert f"note: --env Pendulum-v1, the env --sim {sim} was made from" in result.stderr
    config = json.loads((tmp_path / "run" / "config.json").read_text())
    assert config["env_id"] == "Pendulum-v1"


def test_sim_option_defaults_and_horizon_zero_means_none(tmp_path: Path) -> None:
    _, sim = make_sim(tmp_path)
    result = run(
        "--sim",
        sim,
        "--env",
        "Pendulum-v1",
        "--real-budget",
        200,
        "--schedule",
        "real:200,sim:64",
        "--sim-horizon",
        0,
        "--sim-start",
        "episode_starts",
        "--sim-uncertainty-weights",
        "1,1,1,0.5",
        "--sim-next-obs",
        "delta",
        "--out",
        tmp_path / "run",
        *TINY,
    )
    assert result.exit_code == 0, result.stderr
    config = json.loads((tmp_path / "run" / "config.json").read_text())
    assert config["sim_options"] == {
        **option_values(SIM_PRESETS["default"]),
        "horizon": None,
        "start": "episode_starts",
        "uncertainty_weights": [1.0, 1.0, 1.0, 0.5],
    }
    from rehearsal_data.train.config import TrainConfig

    # What was written is what is read back: the resolved options, not today's defaults.
    assert option_values(TrainConfig.from_dict(config).sim_options) == config["sim_options"]


def test_every_sim_option_is_a_flag_of_train() -> None:
    result = runner.invoke(app, ["train", "--help"], env={"COLUMNS": "200"})
    assert result.exit_code == 0, result.stderr
    flags = set(re.findall(r"--sim-[a-z-]+", result.stdout)) - {
        "--sim-eval-episodes",
        "--sim-eval-lookup",
    }
    assert flags == {o.flag("sim") for o in options_of(SimEnvConfig)}
    assert len(flags) == len(dataclasses.fields(SimEnvConfig)) - 1  # all but start_states
    assert "[default: joint]" in result.stdout  # the trainer's preset, not the paper's


def test_the_special_sim_flags_reach_the_config(tmp_path: Path, trained_configs) -> None:
    result = run("--env", "CartPole-v1", "--schedule", "real-only", "--out", tmp_path / "r",
                 "--sim-time-limit", "none", "--sim-halt-reward", "3",
                 "--sim-uncertainty-weights", "1,1,1,0", "--sim-horizon", "none")  # fmt: skip
    assert result.exit_code == 0, result.stderr
    options = trained_configs[0].sim_options
    assert (options.time_limit, options.halt_reward, options.horizon) == (None, 3.0, None)
    assert options.uncertainty_weights == (1.0, 1.0, 1.0, 0.0)
    assert options.lookup == "joint"  # not given: the trainer's preset


def test_human_summary_names_the_places_and_next_commands(tmp_path: Path) -> None:
    result = run(
        "--env",
        "CartPole-v1",
        "--schedule",
        "real-only:64",
        "--real-budget",
        128,
        "--out",
        tmp_path / "run",
        *TINY,
    )
    assert result.exit_code == 0, result.stderr
    assert "128 training (recorded; budget 128)" in result.stdout
    assert "evaluation (budget 5000)" in result.stdout
    assert "simulated steps 0: 0 training, 0 evaluation" in result.stdout
    assert f"rehearsal datasets show {tmp_path / 'run' / 'real-data'}" in result.stdout
    assert "eval at 128 real steps" in result.stderr
    best = tmp_path / "run" / "best"
    assert f"best       {best}: evaluated at " in result.stdout  # real-only: by the real eval
    assert "(picked by the real evaluation)" in result.stdout


def test_preset_with_explicit_flags_winning(tmp_path: Path) -> None:
    _, sim = make_sim(tmp_path)
    result = run(
        "--preset",
        "paper-a2c",
        "--sim",
        sim,
        "--env",
        "Pendulum-v1",
        "--real-budget",
        80,
        "--schedule",
        "real:40,sim:40",
        "--eval-episodes",
        0,
        "--out",
        tmp_path / "run",
        "--json",
    )
    assert result.exit_code == 0, result.stderr
    config = json.loads((tmp_path / "run" / "config.json").read_text())
    assert (config["algo"], config["n_envs"], config["preset"]) == ("a2c", 4, "paper-a2c")
    assert config["schedule"] == "real:40,sim:40" and config["normalize"] is True
    assert json.loads(result.stdout)["real_steps"] == 80


def test_resume_reads_the_run_folder(tmp_path: Path) -> None:
    args = [
        "--env",
        "CartPole-v1",
        "--schedule",
        "real-only:64",
        "--real-budget",
        64,
        "--out",
        tmp_path / "r",
    ]
    assert run(*args, *TINY).exit_code == 0
    result = run("--out", tmp_path / "r", "--resume", "--json")
    assert result.exit_code == 0, result.stderr
    assert json.loads(result.stdout)["real_steps"] == 64


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (
            ["--env", "CartPole-v1", "--real-budget", "0"],
            "--real-budget: expected an integer >= 1, got 0",
        ),
        (
            ["--env", "CartPole-v1", "--real-budget", "-5"],
            "--real-budget: expected an integer >= 1, got -5",
        ),
        (
            ["--env", "CartPole-v1", "--algo", "dqn"],
            "--algo: expected one of ['auto', 'ppo', 'a2c', 'sac', 'td3'], got 'dqn'",
        ),
        (
            ["--env", "CartPole-v1", "--refit-growth", "0.5"],
            "--refit-growth: expected 0 (never) or a finite factor > 1, got 0.5",
        ),
        (
            ["--env", "CartPole-v1", "--schedule", "real:2048;sim:8192"],
            "--schedule 'real:2048;sim:8192':",
        ),
        (["--env", "CartPole-v1", "--preset", "fast"], "--preset: unknown preset 'fast'"),
        (
            ["--env", "NoSuchEnv-v0", "--schedule", "real-only"],
            "--env NoSuchEnv-v0: unknown or unavailable env id",
        ),
        (["--env", "CartPole-v1", "--hp", "n_steps"], "--hp 'n_steps': expected KEY=VALUE"),
        (
            ["--env", "CartPole-v1", "--sim-pessimism", "maybe", "--schedule", "real-only"],
            "--sim-pessimism: expected one of ['none', 'penalty', 'halt'], got 'maybe'",
        ),
        (
            ["--env", "CartPole-v1", "--schedule", "real-only", "--keep-best", "sim"],
            "--keep-best 'sim': needs --sim (an artifact) and --sim-eval-episodes > 0",
        ),
        (
            ["--env", "CartPole-v1", "--schedule", "real-only", "--sim-eval-lookup", "delta"],
            "--sim-eval-lookup: expected one of ['same', 'paper', 'default', 'offpolicy'], "
            "got 'delta'",
        ),
        (
            ["--env", "CartPole-v1", "--schedule", "real-only", "--sim-eval-lookup", "default"],
            "--sim-eval-lookup 'default': needs --sim (an artifact) to evaluate in",
        ),
        (
            ["--env", "CartPole-v1", "--schedule", "real-only", "--keep-best", "last"],
            "--keep-best: expected one of ['auto', 'sim', 'real', 'off'], got 'last'",
        ),
        (
            ["--env", "CartPole-v1", "--schedule", "real-only", "--guard-mode", "rollback"],
            "--guard-mode 'rollback': judges rehearsals, so it needs --sim (an artifact)",
        ),
        (
            ["--env", "CartPole-v1", "--guard-shrink", "2"],
            "--guard-shrink: expected a factor in (0, 1), got 2.0",
        ),
        (
            ["--env", "CartPole-v1", "--guard-mode", "always"],
            "--guard-mode: expected one of ['off', 'rollback', 'counterfactual', 'twin'], "
            "got 'always'",
        ),
        (["--resume"], "--resume: give the run folder with --out RUN_DIR"),
        (
            ["--env", "CartPole-v1", "--schedule", "real-only", "--eval-budget", "-5"],
            "--eval-budget: expected an integer >= 0, got -5",
        ),
        (
            ["--env", "CartPole-v1", "--schedule", "real-only", "--eval-budget", "0"],
            "--eval-budget: 0 leaves no real step for --eval-episodes 10",
        ),
        ([], "--env: required"),
        (["--dataset", "nowhere", "--schedule", "real-only"], "--env: required"),
        (
            ["--env", "CartPole-v1", "--sim-halt-reward", "low"],
            "--sim-halt-reward: expected 'worst', 'min' or a number, got 'low'",
        ),
        (
            ["--env", "CartPole-v1", "--sim-horizon", "-3", "--schedule", "real-only"],
            "--sim-horizon: expected an integer >= 1, got -3",
        ),
        (
            ["--env", "CartPole-v1", "--sim-time-limit", "soon"],
            "--sim-time-limit: expected 'artifact', 'none' or a number of steps, got 'soon'",
        ),
        (
            ["--env", "CartPole-v1", "--sim-uncertainty-weights", "1,x,1"],
            "--sim-uncertainty-weights: expected 3 or 4 comma-separated numbers",
        ),
        (
            ["--env", "CartPole-v1", "--sim-uncertainty-weights", "1,1", "--schedule", "real-only"],
            "--sim-uncertainty-weights: expected 3 or 4 finite weights",
        ),
        (
            ["--env", "Pendulum-v1", "--algo", "sac", "--rollout-conservative", "-1"],
            "--rollout-conservative: expected a number >= 0, got -1.0",
        ),
        (
            ["--env", "Pendulum-v1", "--algo", "sac", "--rollout-conservative", "1"],
            "the conservative critic term 1.0 (--rollout-conservative): acts on the simulated "
            "rows of the critic's batches, so it needs --algo sac or td3, --sim (an artifact)",
        ),
        (
            ["--env", "Pendulum-v1", "--algo", "sac", "--rollout-actor", "sim"],
            "--rollout-actor: expected one of ['all', 'real'], got 'sim'",
        ),
        (
            ["--env", "Pendulum-v1", "--algo", "sac", "--rollout-actor", "real"],
            "the actor at real states only (--rollout-actor real): takes the simulated rows "
            "out of the actor's batches, so it needs --algo sac or td3, --sim (an artifact)",
        ),
        (
            ["--env", "Pendulum-v1", "--algo", "sac", "--rollout-max-distance", "-1"],
            "--rollout-max-distance: expected a number >= 0 or none, got -1.0",
        ),
        (
            ["--env", "Pendulum-v1", "--algo", "sac", "--rollout-max-distance", "near"],
            "--rollout-max-distance: expected a number or 'none'",
        ),
        (
            ["--env", "Pendulum-v1", "--algo", "sac", "--rollout-max-distance", "0.25"],
            "the rollout cut 0.25 (--rollout-max-distance): ends branched rollouts, so it "
            "needs --algo sac or td3, --sim (an artifact)",
        ),
        (
            ["--env", "Pendulum-v1", "--algo", "sac", "--rollout-max-uncertainty", "0.4"],
            "the rollout cut 0.4 (--rollout-max-uncertainty): ends branched rollouts",
        ),
    ],
)
def test_bad_input_exits_2_with_one_line(tmp_path: Path, args: list[str], message: str) -> None:
    result = run(*args, "--out", tmp_path / "run") if args != ["--resume"] else run(*args)
    assert result.exit_code == 2, result.stdout + result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0]
    assert result.stdout == ""


def test_a_twin_where_nothing_rehearses_off_policy_is_refused_in_one_line(tmp_path: Path) -> None:
    _, sim = make_sim(tmp_path)
    result = run(
        "--sim", sim, "--env", "Pendulum-v1", "--guard-mode", "twin", "--out", tmp_path / "run"
    )
    assert result.exit_code == 2 and result.stderr.count("\n") == 1, result.stderr
    assert "--guard-mode 'twin': a real-only twin beside off-policy rehearsal needs --algo sac or td3, --sim (an artifact) and a rollout ratio > 0 (--rollout-ratio)" in result.stderr  # fmt: skip
    assert not (tmp_path / "run").exists()


def test_artifact_whose_spaces_do_not_match_the_env(tmp_path: Path) -> None:
    _, sim = make_sim(tmp_path)
    result = run("--sim", sim, "--env", "CartPole-v1", "--out", tmp_path / "run")
    assert result.exit_code == 2
    assert result.stderr.count("\n") == 1
    assert "does not match --env CartPole-v1's" in result.stderr
    assert not (tmp_path / "run").exists()


def test_data_without_an_env_gets_a_hint_when_its_spaces_do_not_match(tmp_path: Path) -> None:
    import pyarrow.parquet as pq

    from rehearsal_data.data.export import export_parquet
    from rehearsal_data.data.sources import IngestOptions, ingest
    from rehearsal_data.data.store import TransitionStore
    from rehearsal_data.sim.compiler import CompileConfig, compile_sim

    data, _ = make_sim(tmp_path)
    export_parquet(data, tmp_path / "log.parquet")
    bare = pq.read_table(tmp_path / "log.parquet").replace_schema_metadata(None)
    pq.write_table(bare, tmp_path / "bare.parquet")  # a log from elsewhere: no env, no record
    ingest(str(tmp_path / "bare.parquet"), tmp_path / "logs", IngestOptions())
    compile_sim(
        TransitionStore.open(tmp_path / "logs"), None, tmp_path / "sim", CompileConfig(cells=5)
    )
    result = run("--sim", tmp_path / "sim", "--env", "Pendulum-v1", "--out", tmp_path / "run")
    assert result.exit_code == 2 and result.stderr.count("\n") == 1
    assert "its data names no env, so its spaces are the data's own; files ingested into a " \
        "new dataset with --env Pendulum-v1 take the env's" in result.stderr  # fmt: skip


def test_with_a_simulator_real_evaluation_is_opt_in(tmp_path: Path) -> None:
    _data, sim = make_sim(tmp_path)
    common = ["--sim", sim, "--env", "Pendulum-v1", "--real-budget", 200,
              "--schedule", "real:200,sim:128", *HP, "--sim-eval-episodes", 1]  # fmt: skip
    result = run(*common, "--out", tmp_path / "a", "--json")
    assert result.exit_code == 0, result.stderr
    out = json.loads(result.stdout)
    assert out["eval_steps"] == 0 and out["eval"]["episodes"] == 0
    assert out["real_cost"] == {
        "train_steps": 200, "eval_steps": 0, "total_steps": 200,
        "train_budget": 200, "eval_budget": 0,
    }  # fmt: skip
    assert out["sim_cost"] == {"train_steps": 128, "eval_steps": out["sim_eval_steps"]}
    assert out["best"]["by"] == "sim" and out["sim_eval"]["episodes"] == 1
    # Opted in: the real evaluation runs within its own budget (one 200-step episode at 0
    # real steps, the final one at 200).
    result = run(*common, "--eval-episodes", 1, "--eval-budget", 400, "--out", tmp_path / "b")
    assert result.exit_code == 0, result.stderr
    assert "real steps 600: 200 training (recorded; budget 200), 400 evaluation (budget 400)" in (
        result.stdout
    )
    assert "(400 real evaluation steps of 400)" in result.stderr


def test_with_a_box_artifact_and_no_algo_it_trains_sac(tmp_path: Path) -> None:
    _data, sim = make_sim(tmp_path)
    sac = ["--sim", sim, "--real-budget", 150, "--schedule", "real:150", "--hp",
           "learning_starts=50", "--hp", "batch_size=32", "--json"]  # fmt: skip
    result = run(*sac, "--out", tmp_path / "run")
    assert result.exit_code == 0, result.stderr
    out = json.loads(result.stdout)
    config = json.loads((tmp_path / "run" / "config.json").read_text())
    assert config["algo"] == "sac"
    assert "note: --algo sac, the default on Box actions" in result.stderr
    # By default it learns from real data only; the simulator evaluates the policy.
    assert config["rollouts"]["ratio"] == 0.0
    assert out["real_steps"] == 150 and out["sim_steps"] == 0 and out["sim_eval_steps"] > 0
    # --rollout-ratio rehearses through branched rollouts.
    rehearsed = run(*sac, "--rollout-ratio", 0.5, "--rollout-every", 50, "--rollout-count", 16,
                    "--rollout-horizon", 2, "--rollout-max-distance", 3, "--algo", "auto",
                    "--out", tmp_path / "r")  # fmt: skip
    assert rehearsed.exit_code == 0, rehearsed.stderr
    assert "note: --algo sac, the default here" in rehearsed.stderr  # auto said, or left out
    assert json.loads(rehearsed.stdout)["sim_steps"] > 0
    config = json.loads((tmp_path / "r" / "config.json").read_text())
    assert config["rollouts"]["max_distance"] == 3
    with (tmp_path / "r" / "metrics.csv").open(newline="") as fh:
        kept = [float(r["rollout_distance"]) for r in csv.DictReader(fh) if r["rollout_distance"]]
    assert kept and max(kept) <= 3
    # PPO's hyperparameters without --algo mean PPO.
    ppo = run("--sim", sim, "--real-budget", 64, *HP[2:], "--out", tmp_path / "b", "--json")
    assert ppo.exit_code == 0, ppo.stderr
    assert json.loads((tmp_path / "b" / "config.json").read_text())["algo"] == "ppo"
