"""``rehearsal eval-sim`` through the CLI: JSON contract, options, tables, refusals."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from cli.main import app
from rehearsal_data.data.sources.base import IngestOptions
from rehearsal_data.data.sources.gym import collect
from tests.cli.sim_helpers import one_line_error, run, runner
from tests.sim.simenv_helpers import compiled


def test_eval_sim_json_has_each_figure_beside_its_baseline(setup) -> None:
    result = run(
        "eval-sim", setup["artifact"], "--holdout", setup["holdout"], "--json", "--horizon", "20"
    )
    assert result.exit_code == 0, result.stderr
    report = json.loads(result.stdout)
    one = report["one_step"]
    for key in ("next_obs_error", "reward_mae", "termination_agreement", "action_distance"):
        assert {"sim", "baseline", "baseline_name"} <= set(one[key])
    assert [h["h"] for h in report["open_loop"]["horizons"]] == [1, 5, 10, 20]
    assert report["holdout"]["transitions"] == 400


def test_eval_sim_next_obs_delta_is_measured_and_reported(setup) -> None:
    reports = {}
    for mode in ("stored", "delta"):
        result = run("eval-sim", setup["artifact"], "--holdout", setup["holdout"], "--json",
                     "--horizon", "5", "--next-obs", mode)  # fmt: skip
        assert result.exit_code == 0, result.stderr
        reports[mode] = json.loads(result.stdout)
        assert reports[mode]["options"]["next_obs"] == mode
    stored, delta = (reports[m]["one_step"]["next_obs_error"] for m in ("stored", "delta"))
    assert delta["baseline"] == stored["baseline"] and delta["sim"] != stored["sim"]
    bad = run("eval-sim", setup["artifact"], "--holdout", setup["holdout"], "--next-obs", "x")
    assert bad.exit_code == 2


def test_eval_sim_reports_how_u_ranks_the_errors(setup) -> None:
    result = run("eval-sim", setup["artifact"], "--holdout", setup["holdout"], "--json",
                 "--horizon", "5", "--uncertainty-weights", "1,0,1,1")  # fmt: skip
    assert result.exit_code == 0, result.stderr
    unc = json.loads(result.stdout)["one_step"]["uncertainty"]
    assert unc["weights"] == [1.0, 0.0, 1.0, 1.0]
    rho = unc["rank_correlation"]["u"]["next_obs_error"]
    assert rho is not None and -1.0 <= rho <= 1.0
    table = run("eval-sim", setup["artifact"], "--holdout", setup["holdout"], "--horizon", "5")
    assert "does u rank the errors?" in table.stdout and "stitch distance" in table.stdout
    for bad, says in (
        ("1,x,1", "--uncertainty-weights: expected 3 or 4 comma-separated numbers"),
        ("1,1", "--uncertainty-weights: expected 3 or 4 finite weights"),  # the flag typed
    ):
        refused = run("eval-sim", setup["artifact"], "--holdout", setup["holdout"],
                      "--uncertainty-weights", bad)  # fmt: skip
        assert refused.exit_code == 2 and says in refused.stderr
        assert len(refused.stderr.strip().splitlines()) == 1


def test_eval_sim_takes_the_sim_options_and_its_old_names(setup) -> None:
    reports = {}
    for flags in (("--sim-lookup", "action", "--sim-k", "2"), ("--lookup", "action", "--k", "2")):
        result = run("eval-sim", setup["artifact"], "--holdout", setup["holdout"], "--json",
                     "--horizon", "5", *flags)  # fmt: skip
        assert result.exit_code == 0, result.stderr
        reports[flags[0]] = json.loads(result.stdout)
    assert reports["--sim-lookup"]["options"] == reports["--lookup"]["options"]
    assert reports["--lookup"]["options"]["lookup"] == "action"
    assert reports["--lookup"]["options"]["k"] == 2
    one_line_error(
        run("eval-sim", setup["artifact"], "--holdout", setup["holdout"], "--k", "2",
            "--sim-k", "3"),
        2,
        "--k: the old name of --sim-k; give one of them, not both",
    )  # fmt: skip
    for flag, value in (("--sim-start", "any"), ("--sim-horizon", "10"), ("--start", "any")):
        one_line_error(
            run("eval-sim", setup["artifact"], "--holdout", setup["holdout"], flag, value),
            2,
            f"{flag} applies only with --policy",
        )


def test_eval_sim_help_lists_the_sim_options_it_uses() -> None:
    from rehearsal_data.options import options_of
    from rehearsal_data.sim.options import SimEnvConfig

    result = runner.invoke(app, ["eval-sim", "--help"], env={"COLUMNS": "200"})
    assert result.exit_code == 0
    listed = set(re.findall(r"--sim-[a-z-]+", result.stdout))
    acted_on = {
        "--sim-pessimism",
        "--sim-penalty-coef",
        "--sim-halt-threshold",
        "--sim-halt-reward",
    }
    assert listed == {o.flag("sim") for o in options_of(SimEnvConfig)} - acted_on
    assert "--lookup" not in result.stdout and "--horizon-steps" not in result.stdout  # hidden


def test_eval_sim_table_for_people(setup) -> None:
    result = run("eval-sim", setup["artifact"], "--holdout", setup["holdout"], "--horizon", "5")
    assert result.exit_code == 0, result.stderr
    assert "next-obs error" in result.stdout and "open loop" in result.stdout


def test_eval_sim_refuses_a_holdout_with_other_spaces(setup) -> None:
    result = run("eval-sim", setup["artifact"], "--holdout", setup["cartpole"], "--json")
    one_line_error(result, 2, "has observation space")
    one_line_error(
        run("eval-sim", setup["artifact"], "--holdout", setup["holdout"], "--horizon", "0"),
        2,
        "--horizon",
    )
    one_line_error(
        run("eval-sim", setup["artifact"], "--holdout", f"{setup['holdout']}@9"),
        2,
        "unknown version 9",
    )


def test_eval_sim_on_the_artifacts_own_dataset_holds_out_only_newer_data(tmp_path) -> None:
    artifact = compiled(tmp_path, "Pendulum-v1", steps=400, cells=10)
    dataset = tmp_path / "sim-data"
    result = run("eval-sim", artifact.path, "--holdout", dataset, "--json")
    one_line_error(result, 2, "this is the artifact's own dataset, compiled at version 1")
    collect("Pendulum-v1", dataset, IngestOptions(steps=250, seed=4))
    result = run("eval-sim", artifact.path, "--holdout", dataset, "--json", "--horizon", "5")
    assert result.exit_code == 0, result.stderr
    holdout = json.loads(result.stdout)["holdout"]
    assert (
        holdout["after_version"] == 1 and holdout["version"] == 2 and holdout["transitions"] == 250
    )


# ------------------------------------------------------------------ eval-sim --policy
@pytest.fixture(scope="module")
def model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    import gymnasium as gym
    from stable_baselines3 import PPO

    path = tmp_path_factory.mktemp("cli-policy") / "ppo.zip"
    PPO("MlpPolicy", gym.make("Pendulum-v1"), n_steps=64, batch_size=64, seed=2, device="cpu").save(
        path
    )
    return path


@pytest.mark.parametrize(
    "sim_flags",
    [("--sim-horizon", "40", "--sim-start", "any"), ("--horizon-steps", "40", "--start", "any")],
)
def test_eval_sim_policy_json_is_the_policy_check(setup, model, sim_flags) -> None:
    from rehearsal_data.sim.options import SimEnvConfig
    from rehearsal_data.sim.policy_check import policy_check

    args = ("--episodes", "2", *sim_flags, "--seed", "3")
    result = run(
        "eval-sim", setup["artifact"], "--policy", model, "--env", "Pendulum-v1", *args, "--json"
    )
    assert result.exit_code == 0, result.stderr
    report = json.loads(result.stdout)
    assert "one_step" not in report  # no --holdout, no fidelity part
    p = report["policy"]
    expected = policy_check(
        setup["artifact"],
        str(model),
        env_id="Pendulum-v1",
        episodes=2,
        config=SimEnvConfig(start="any", horizon=40, lookup="joint", next_obs="delta"),
        seed=3,
    ).to_dict()
    assert p == json.loads(json.dumps(expected))
    assert p["lookup"] == "joint" and p["next_obs"] == "delta"  # the trainer's defaults
    for part in ("sim", "real"):
        assert p[part]["length"]["per_episode"] == [40.0, 40.0]
        assert set(p[part]["above"]) == {"0.5", "0.7", "1"}
        assert p[part]["uncertainty"]["median"] <= p[part]["uncertainty"]["p90"]
    assert p["source"]["deterministic"] is True and p["start"] == "any"
    assert p["verdict"].startswith("simulated return ")


def test_eval_sim_measures_a_run_with_the_options_it_trained_with(
    setup, model, tmp_path: Path
) -> None:
    import shutil

    from rehearsal_data.train.config import TrainConfig

    run_dir = tmp_path / "run"
    (run_dir / "checkpoints" / "phase-0001").mkdir(parents=True)
    shutil.copy(model, run_dir / "checkpoints" / "phase-0001" / "model.zip")
    (run_dir / "state.json").write_text(json.dumps({"checkpoint": "phase-0001"}))
    options = {"lookup": "action", "start": "any", "horizon": 30}
    TrainConfig(env_id="Pendulum-v1", out=str(run_dir), sim_options=options).save(
        run_dir / "config.json"
    )
    result = run("eval-sim", setup["artifact"], "--policy", run_dir, "--episodes", "1", "--json")
    assert result.exit_code == 0, result.stderr
    p = json.loads(result.stdout)["policy"]
    assert (p["lookup"], p["start"]) == ("action", "any")
    assert p["sim"]["length"]["per_episode"] == [30.0]
    # An explicit flag still wins over the run's options.
    flagged = run(
        "eval-sim", setup["artifact"], "--policy", run_dir, "--episodes", "1",
        "--lookup", "joint", "--json",
    )  # fmt: skip
    assert json.loads(flagged.stdout)["policy"]["lookup"] == "joint"


def test_eval_sim_holdout_and_policy_in_one_report(setup, model) -> None:
    result = run(
        "eval-sim", setup["artifact"], "--holdout", setup["holdout"], "--horizon", "5",
        "--policy", model, "--episodes", "1", "--json",
    )  # fmt: skip
    assert result.exit_code == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["holdout"]["transitions"] == 400 and "one_step" in report
    assert report["policy"]["real"] is None and report["policy"]["sim"]["episodes"] == 1
    # Without --env: no real part; Pendulum's 200-step limit comes with the artifact.
    assert report["policy"]["max_steps"] == 200
    assert report["policy"]["sim"]["length"]["per_episode"] == [200.0]


def test_eval_sim_policy_table_for_people(setup, model) -> None:
    result = run(
        "eval-sim", setup["artifact"], "--policy", model, "--env", "Pendulum-v1",
        "--episodes", "1", "--horizon-steps", "20",
    )  # fmt: skip
    assert result.exit_code == 0, result.stderr
    out = " ".join(result.stdout.split())
    assert "u 90th percentile" in out and "u > 0.7" in out
    # The verdict is one line of its own (not wrapped to the terminal).
    assert any(
        re.fullmatch(
            r"simulated return -?[\d.]+ vs real -?[\d.]+ \(episodes of 20 vs 20 steps\): .+", line
        )
        for line in result.stdout.splitlines()
    ), result.stdout


def test_eval_sim_policy_refusals(setup, model) -> None:
    art = setup["artifact"]
    one_line_error(run("eval-sim", art), 2, "expected --holdout PATH[@VERSION] and/or --policy")
    one_line_error(run("eval-sim", art, "--policy", "nope.zip"), 2, "no such model file")
    one_line_error(
        run("eval-sim", art, "--policy", model, "--env", "CartPole-v1"),
        2,
        "--env CartPole-v1: the env's observation space Box(4,)",
    )
    one_line_error(
        run("eval-sim", art, "--policy", model, "--episodes", "0"),
        2,
        "--episodes: expected an integer >= 1, got 0",
    )
    one_line_error(
        run("eval-sim", art, "--policy", model, "--env", "NoSuchEnv-v0"), 2, "--env NoSuchEnv-v0"
    )
    one_line_error(
        run("eval-sim", art, "--holdout", setup["holdout"], "--env", "Pendulum-v1"),
        2,
        "--env applies only with --policy",
    )
    one_line_error(
        run("eval-sim", art, "--policy", model, "--horizon-steps", "0"), 2, "--horizon-steps"
    )


def test_eval_sim_scores_a_combining_lookup(setup) -> None:
    flags = ("--sim-combine", "linear", "--sim-k", "8", "--sim-next-obs", "delta")
    result = run("eval-sim", setup["artifact"], "--holdout", setup["holdout"], "--json",
                 "--horizon", "5", *flags)  # fmt: skip
    assert result.exit_code == 0, result.stderr
    options = json.loads(result.stdout)["options"]
    assert (options["combine"], options["k"], options["linear_ridge"]) == ("linear", 8, 0.01)
    table = run("eval-sim", setup["artifact"], "--holdout", setup["holdout"], "--horizon", "5",
                *flags)  # fmt: skip
    assert "(joint lookup, linear fit of 8, delta next obs)" in " ".join(table.stdout.split())
    one_line_error(
        run("eval-sim", setup["artifact"], "--holdout", setup["holdout"], "--sim-combine",
            "weighted", "--sim-next-obs", "stored", "--sim-k", "4"),
        2,
        "'weighted' predicts a change of the observation, so it needs next_obs=\"delta\"",
    )  # fmt: skip
