"""``rehearsal ingest`` through the CLI: every source, the JSON contract, every bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from cli.main import app
from rehearsal_data.data.store import TransitionStore

runner = CliRunner()
JSON_FIELDS = {
    "dataset",
    "version",
    "added_transitions",
    "added_episodes",
    "transitions",
    "episodes",
    "notes",
}


def run(*args: str):
    return runner.invoke(app, [str(a) for a in args])


def pendulum_log(n: int = 12, seed: int = 0) -> dict:
    """A Pendulum-shaped log (obs in the env's bounds, actions in [-2, 2]), two episodes."""
    rng = np.random.default_rng(seed)
    theta = rng.uniform(-np.pi, np.pi, n + 1)
    obs = np.stack([np.cos(theta), np.sin(theta), rng.uniform(-8, 8, n + 1)], axis=1)
    half = n // 2
    return {
        "episode_id": np.repeat([0, 1], [half, n - half]),
        "step": np.r_[np.arange(half), np.arange(n - half)],
        "obs": obs[:-1],
        "action": rng.uniform(-2, 2, (n, 1)),
        "reward": rng.normal(size=n),
        "next_obs": obs[1:],
        "terminated": np.zeros(n, bool),
        "truncated": np.r_[np.zeros(half - 1, bool), True, np.zeros(n - half - 1, bool), True],
    }


def write(log: dict, path: Path) -> Path:
    pq.write_table(pa.table({k: list(v) if np.ndim(v) == 2 else v for k, v in log.items()}), path)
    return path


@pytest.fixture
def dataset(tmp_path: Path) -> Path:
    """A Pendulum-v1 dataset at version 1."""
    path = tmp_path / "ds"
    result = run("ingest", "gym:Pendulum-v1", "--dataset", path, "--steps", "20", "--seed", "0")
    assert result.exit_code == 0, result.stderr
    return path


def test_gym_json_fields(tmp_path: Path) -> None:
    result = run(
        "ingest",
        "gym:CartPole-v1",
        "--dataset",
        tmp_path / "ds",
        "--episodes",
        "2",
        "--seed",
        "0",
        "--json",
    )
    assert result.exit_code == 0, result.stderr
    out = json.loads(result.stdout)  # exactly one JSON object on stdout
    assert set(out) == JSON_FIELDS
    assert (out["version"], out["added_episodes"], out["episodes"]) == (1, 2, 2)
    assert (
        out["transitions"]
        == out["added_transitions"]
        == TransitionStore.open(tmp_path / "ds").count()[0]
    )


def test_gym_default_budget_is_1000_steps(tmp_path: Path) -> None:
    result = run("ingest", "gym:Pendulum-v1", "--dataset", tmp_path / "ds", "--json")
    assert json.loads(result.stdout)["added_transitions"] == 1000


def test_gym_appends_a_version(dataset: Path) -> None:
    result = run("ingest", "gym:Pendulum-v1", "--dataset", dataset, "--steps", "7", "--json")
    out = json.loads(result.stdout)
    assert (out["version"], out["added_transitions"], out["transitions"]) == (2, 7, 27)


def test_gym_human_output(tmp_path: Path) -> None:
    result = run("ingest", "gym:Pendulum-v1", "--dataset", tmp_path / "ds", "--steps", "5")
    assert result.exit_code == 0
    assert "version 1 (+5 transitions, +1 episodes)" in result.stdout


def test_model_policy(tmp_path: Path) -> None:
    from stable_baselines3 import PPO

    PPO("MlpPolicy", "Pendulum-v1", seed=0, device="cpu").save(tmp_path / "model.zip")
    result = run(
        "ingest", "gym:Pendulum-v1", "--dataset", tmp_path / "ds", "--steps", "10",
        "--policy", tmp_path / "model.zip", "--algo", "ppo", "--deterministic", "--json",
    )  # fmt: skip
    assert result.exit_code == 0, result.stderr
    source = TransitionStore.open(tmp_path / "ds").history()[-1].source
    assert (source["algo"], source["deterministic"]) == ("ppo", True)


def test_model_policy_with_its_normalizer(tmp_path: Path) -> None:
    import gymnasium as gym
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from rehearsal_data.train.normalize import SharedNormalizer
    from rehearsal_data.train.run import RunFolder, RunState

    model = PPO("MlpPolicy", "Pendulum-v1", seed=0, device="cpu")
    model.save(tmp_path / "model.zip")
    VecNormalize(DummyVecEnv([lambda: gym.make("Pendulum-v1")])).save(tmp_path / "vn.pkl")
    folder = RunFolder(tmp_path / "run")
    folder.create()
    folder.write_checkpoint(
        RunState("r", phases_done=3), model.save, SharedNormalizer((3,), 0.99).save
    )
    for args, kind, path in (
        (["--policy", "model.zip", "--vecnormalize", "vn.pkl"], "vecnormalize", "vn.pkl"),
        (["--policy", "run"], "rehearsal", "run/checkpoints/phase-0003/normalizer.json"),
    ):
        result = run("ingest", "gym:Pendulum-v1", "--dataset", "ds", "--steps", "5", *args)
        assert result.exit_code == 0, result.stderr
        source = TransitionStore.open(tmp_path / "ds").history()[-1].source
        assert source["normalizer"] == {"kind": kind, "path": path, "norm_obs": True}


def normalizer_inputs(tmp_path: Path) -> None:
    """The files the bad-normalizer cases name, in the test's working folder."""
    import pickle

    import gymnasium as gym
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from rehearsal_data.train.normalize import SharedNormalizer

    model = PPO("MlpPolicy", "Pendulum-v1", seed=0, device="cpu")
    for name in ("plain", "ckpt", "bad_norm"):
        (tmp_path / name).mkdir()
        model.save(tmp_path / name / "model.zip")
    SharedNormalizer((3,), 0.99).save(tmp_path / "ckpt" / "normalizer.json")
    SharedNormalizer((4,), 0.99).save(tmp_path / "bad_norm" / "normalizer.json")
    VecNormalize(DummyVecEnv([lambda: gym.make("Pendulum-v1")])).save(tmp_path / "vn.pkl")
    VecNormalize(DummyVecEnv([lambda: gym.make("CartPole-v1")])).save(tmp_path / "cartpole.pkl")
    (tmp_path / "other.pkl").write_bytes(pickle.dumps({"obs_rms": None}))
    (tmp_path / "run" / "checkpoints").mkdir(parents=True)
    (tmp_path / "neither").mkdir()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (
            ["--policy", "plain/model.zip", "--vecnormalize", "missing.pkl"],
            "--vecnormalize 'missing.pkl': no such file (expected a stable-baselines3 "
            "VecNormalize pickle",
        ),
        (
            ["--policy", "plain/model.zip", "--vecnormalize", "notes.txt"],
            "--vecnormalize 'notes.txt': not a stable-baselines3 VecNormalize pickle",
        ),
        (
            ["--policy", "plain/model.zip", "--vecnormalize", "other.pkl"],
            "--vecnormalize 'other.pkl': not a stable-baselines3 VecNormalize pickle",
        ),
        (
            ["--policy", "plain/model.zip", "--vecnormalize", "cartpole.pkl"],
            "--vecnormalize 'cartpole.pkl': its observation space does not match the env's Box(3,)",
        ),
        (
            ["--vecnormalize", "vn.pkl"],
            "--vecnormalize applies only with --policy MODEL.zip, not the random policy",
        ),
        (
            ["--policy", "ckpt/model.zip", "--vecnormalize", "vn.pkl"],
            "the model 'ckpt/model.zip' has its own normalizer 'ckpt/normalizer.json'; "
            "give one normalizer, not both",
        ),
        (
            ["--policy", "bad_norm/model.zip"],
            "normalizer beside the model, 'bad_norm/normalizer.json': its observation shape "
            "(4,) does not match the env's (3,)",
        ),
        (["--policy", "run"], "--policy 'run': the run has no complete checkpoint yet"),
        (
            ["--policy", "neither"],
            "--policy 'neither': a folder that is neither a rehearsal train run folder",
        ),
    ],
)
def test_bad_normalizer(tmp_path: Path, args: list[str], message: str) -> None:
    normalizer_inputs(tmp_path)
    (tmp_path / "notes.txt").write_text("x")
    result = run("ingest", "gym:Pendulum-v1", "--dataset", "ds", "--steps", "5", *args)
    assert_refused(result, message)
    assert not (tmp_path / "ds").exists()


def test_vecnormalize_for_another_source(tmp_path: Path) -> None:
    write(pendulum_log(), tmp_path / "log.parquet")
    (tmp_path / "vn.pkl").write_bytes(b"")
    result = run("ingest", "log.parquet", "--dataset", "ds", "--vecnormalize", "vn.pkl")
    assert_refused(
        result, "--vecnormalize applies only to gym:ENV_ID sources, not to 'log.parquet'"
    )
    assert not (tmp_path / "ds").exists()


def test_file_source(tmp_path: Path) -> None:
    file = write(pendulum_log(), tmp_path / "log.parquet")
    result = run("ingest", file, "--dataset", tmp_path / "ds", "--env", "Pendulum-v1", "--json")
    assert result.exit_code == 0, result.stderr
    out = json.loads(result.stdout)
    assert (out["added_transitions"], out["added_episodes"]) == (12, 2)
    assert TransitionStore.open(tmp_path / "ds").env_id == "Pendulum-v1"


def test_file_source_with_mapping_notes_ignored_columns(tmp_path: Path) -> None:
    log = pendulum_log()
    log["r"] = log.pop("reward")
    log["operator"] = np.zeros(12)
    file = write(log, tmp_path / "log.parquet")
    result = run("ingest", file, "--dataset", tmp_path / "ds", "--map", "r=reward", "--json")
    assert result.exit_code == 0, result.stderr
    assert "note: log.parquet: ignored columns operator" in result.stderr
    assert json.loads(result.stdout)["added_transitions"] == 12


def test_minari_source(tmp_path: Path) -> None:
    minari = pytest.importorskip("minari")
    import gymnasium as gym

    env = minari.DataCollector(gym.make("Pendulum-v1", max_episode_steps=6))
    env.reset(seed=0)
    for _ in range(2):
        env.reset()
        while not any(env.step(env.action_space.sample())[2:4]):
            pass
    with pytest.warns(UserWarning):
        env.create_dataset(dataset_id="test/pend-v0", algorithm_name="random")
    result = run("ingest", "minari:test/pend-v0", "--dataset", tmp_path / "ds", "--json")
    assert result.exit_code == 0, result.stderr
    assert json.loads(result.stdout)["added_transitions"] == 12


# -- bad input: exit 2, one line naming the flag/file/field, the dataset as before ----------


def assert_refused(result, message: str) -> None:
    assert result.exit_code == 2, (result.stdout, result.stderr)
    assert result.stdout == ""
    assert result.stderr.startswith("error: ") and result.stderr.count("\n") == 1, result.stderr
    assert "Traceback" not in result.stderr
    assert message in result.stderr, result.stderr


def bad_log(change) -> dict:
    log = pendulum_log()
    change(log)
    return log


BAD_FILES = {
    "nan": (bad_log(lambda g: g["obs"].__setitem__((3, 0), np.nan)), "field 'obs' must be finite"),
    "inf": (bad_log(lambda g: g["reward"].__setitem__(5, np.inf)), "field 'reward' must be finite, got inf at row 5"),
    "wrong shape": (bad_log(lambda g: g.update(obs=g["obs"][:, :2], next_obs=g["next_obs"][:, :2])),
                    "column 'obs' must have width 3, got 2"),
    "wrong dtype": (bad_log(lambda g: g.update(step=g["step"] + 0.5)), "column 'step' for 'step' must hold integers"),
    "action outside the Box": (bad_log(lambda g: g["action"].__setitem__((4, 0), 2.5)),
                               "column 'action' row 4 is [2.5], outside the space's bounds"),
    "gap in steps": (bad_log(lambda g: g["step"].__setitem__(2, 9)), "episode 0 must have consecutive steps without gaps or repeats, expected step 2, got 3"),
}  # fmt: skip


@pytest.mark.parametrize("case", list(BAD_FILES))
def test_bad_file_into_existing_dataset(dataset: Path, tmp_path: Path, case: str) -> None:
    log, message = BAD_FILES[case]
    file = write(log, tmp_path / "bad.parquet")
    assert_refused(run("ingest", file, "--dataset", dataset), message)
    assert TransitionStore.open(dataset).version == 1


@pytest.mark.parametrize("case", list(BAD_FILES))
def test_bad_file_leaves_no_new_dataset(tmp_path: Path, case: str) -> None:
    log, message = BAD_FILES[case]
    file = write(log, tmp_path / "bad.parquet")
    result = run("ingest", file, "--dataset", tmp_path / "new", "--env", "Pendulum-v1")
    assert_refused(result, message)
    assert not (tmp_path / "new").exists()


def test_discrete_action_out_of_range(tmp_path: Path) -> None:
    log = pendulum_log()
    log.update(obs=np.zeros((12, 4)), next_obs=np.zeros((12, 4)), action=np.full(12, 3))
    file = write(log, tmp_path / "bad.parquet")
    result = run("ingest", file, "--dataset", tmp_path / "ds", "--env", "CartPole-v1")
    assert_refused(result, "column 'action' row 0 is 3, not a valid action of Discrete(2)")


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["gym:NoSuchEnv-v0"], "gym:NoSuchEnv-v0: unknown or unavailable env id"),
        (
            ["gym:Pendulum-v1", "--steps", "3", "--episodes", "3"],
            "--steps and --episodes: give one of them, not both",
        ),
        (["gym:Pendulum-v1", "--steps", "0"], "--steps must be at least 1, got 0"),
        (["gym:Pendulum-v1", "--episodes", "-1"], "--episodes must be at least 1, got -1"),
        (
            ["gym:Pendulum-v1", "--policy", "missing.zip"],
            "--policy 'missing.zip': no such model file",
        ),
        (
            ["gym:Pendulum-v1", "--map", "a=obs"],
            "--map applies only to a .parquet/.csv file or folder sources",
        ),
        (["missing.parquet"], "source file 'missing.parquet' does not exist"),
        (["notes.txt"], "expected a .parquet or .csv file, got suffix '.txt'"),
        (["empty_folder"], "source folder 'empty_folder' holds no .parquet or .csv files"),
        (["empty.parquet"], "holds no rows (an empty source)"),
        (
            ["log.parquet", "--env", "NoSuchEnv-v0"],
            "--env NoSuchEnv-v0: unknown or unavailable env id",
        ),
        (["log.parquet", "--seed", "3"], "--seed applies only to gym:ENV_ID sources"),
        (
            ["log.parquet", "--map", "obs"],
            "--map expects COLUMN=FIELD or FLAG=true|false, got 'obs'",
        ),
        (["log.parquet", "--map", "x=state"], "unknown field 'state'"),
        (["log.parquet", "--map", "x=obs"], "--map x=obs names missing column(s) ['x']"),
        (["log.parquet", "--keep-info"], "no column for field 'info'"),
        (["minari:test/absent-v0"], "minari dataset 'test/absent-v0' not found under"),
        (
            ["hub:some/thing"],
            "unknown scheme 'hub:'; expected gym:ENV_ID, minari:DATASET_ID, or a .parquet/.csv",
        ),
    ],
)
def test_bad_usage(tmp_path: Path, args: list[str], message: str) -> None:
    (tmp_path / "notes.txt").write_text("x")
    (tmp_path / "empty_folder").mkdir()
    write(pendulum_log(), tmp_path / "log.parquet")
    pq.write_table(pa.table({"episode_id": pa.array([], pa.int64())}), tmp_path / "empty.parquet")
    # The dataset comes first, so a case can override it (the last --dataset wins).
    assert_refused(run("ingest", "--dataset", tmp_path / "ds", *args), message)
    assert not (tmp_path / "ds").exists()


def test_spaces_that_do_not_match_on_append(dataset: Path, tmp_path: Path) -> None:
    result = run("ingest", "gym:CartPole-v1", "--dataset", dataset, "--steps", "5")
    assert_refused(result, "env CartPole-v1 has observation space Box(4,)")
    log = pendulum_log()
    log.update(obs=np.zeros((12, 4)), next_obs=np.zeros((12, 4)), action=np.zeros(12, int))
    file = write(log, tmp_path / "cartpole.parquet")
    assert_refused(
        run("ingest", file, "--dataset", dataset, "--env", "CartPole-v1"), "the dataset has Box(3,)"
    )
    assert TransitionStore.open(dataset).version == 1


def test_dataset_path_that_is_not_a_dataset(tmp_path: Path) -> None:
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "file.txt").write_text("x")
    result = run("ingest", "gym:Pendulum-v1", "--dataset", tmp_path / "busy", "--steps", "3")
    assert_refused(result, "exists and is not empty")


@pytest.mark.slow
def test_kill_9_loses_at_most_the_episode_in_progress(tmp_path: Path) -> None:
    import os
    import signal
    import subprocess
    import sys
    import time

    dataset = tmp_path / "ds"
    proc = subprocess.Popen(
        [sys.executable, "-m", "cli.main", "ingest", "gym:Pendulum-v1", "--dataset", str(dataset),
         "--steps", "100000000", "--seed", "0"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        journal = dataset / "_rehearsal" / "journal"
        # Wait until a few 200-step episodes are in the journal, then kill without warning.
        while time.monotonic() < deadline:
            files = list(journal.glob("*.arrows")) if journal.is_dir() else []
            if files and files[0].stat().st_size > 200_000:
                break
            time.sleep(0.05)
        else:
            pytest.fail("the collection did not journal any episode within 60 s")
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    assert TransitionStore.open(dataset).version == 0  # nothing was committed yet
    result = run("ingest", "gym:Pendulum-v1", "--dataset", dataset, "--steps", "1", "--json")
    assert result.exit_code == 0, result.stderr
    history = TransitionStore.open(dataset).history()
    recovered = [v for v in history if v.source.get("recovered")]
    assert len(recovered) == 1
    # Whole 200-step episodes only: the one in progress at the kill is all that was lost.
    assert recovered[0].added_transitions > 0 and recovered[0].added_transitions % 200 == 0
    assert recovered[0].source["env_id"] == "Pendulum-v1"
    assert json.loads(result.stdout)["added_transitions"] == 1


def test_observation_outside_a_bounded_box(tmp_path: Path) -> None:
    log = (
        pendulum_log()
    )  # MountainCarContinuous: obs (position, velocity) in [-1.2, 0.6] x [-0.07, 0.07]
    obs = np.tile([-0.5, 0.0], (12, 1))
    obs[7, 1] = 0.5
    log.update(obs=obs, next_obs=obs.copy(), action=np.zeros((12, 1)))
    file = write(log, tmp_path / "car.parquet")
    result = run("ingest", file, "--dataset", tmp_path / "ds", "--env", "MountainCarContinuous-v0")
    assert_refused(result, "column 'obs' row 7 is [-0.5, 0.5], outside the space's bounds")
    assert not (tmp_path / "ds").exists()


# -- rig logs: per-tick CSV with its own names, one done column, declared spaces ------------


def rig_csv(tmp_path: Path) -> Path:
    """A per-tick log of a rig: no next_obs, one done column, a 3-step limit."""
    import pandas as pd

    rng = np.random.default_rng(1)
    frame = pd.DataFrame(
        {
            "run": ["r1"] * 3 + ["r2"] * 3 + ["r3"] * 2,
            "tick": [0, 1, 2, 0, 1, 2, 0, 1],
            "angle": rng.uniform(-1, 1, 8),
            "rate": rng.uniform(-1, 1, 8),
            "torque": rng.uniform(-1, 1, 8),
            "cost": rng.normal(size=8),
            "finished": [0, 0, 1, 0, 0, 1, 0, 1],
        }
    )
    frame.to_csv(tmp_path / "rig.csv", index=False)
    (tmp_path / "spaces.toml").write_text(
        "[observation_space]\nlow = [-1.0, -1.0]\nhigh = [1.0, 1.0]\n"
        "[action_space]\nlow = [-1.0]\nhigh = [1.0]\n"
    )
    return tmp_path / "rig.csv"


RIG_ARGS = [
    "--map", "run=episode_id", "--map", "tick=step", "--map", "angle,rate=obs",
    "--map", "torque=action", "--map", "cost=reward", "--map", "finished=done",
]  # fmt: skip


def test_rig_log_with_done_final_rows_and_declared_spaces(tmp_path: Path) -> None:
    file = rig_csv(tmp_path)
    result = run(
        "ingest", file, "--dataset", tmp_path / "ds", *RIG_ARGS, "--done-means", "auto",
        "--max-episode-steps", "2", "--next-obs", "next-row-final",
        "--spaces", tmp_path / "spaces.toml", "--json",
    )  # fmt: skip
    assert result.exit_code == 0, result.stderr
    out = json.loads(result.stdout)
    assert (out["added_transitions"], out["added_episodes"]) == (5, 3)
    assert any("its final state (3 rows" in n for n in out["notes"])
    store = TransitionStore.open(tmp_path / "ds")
    got = store.read_numpy()
    # r1, r2 end after their 2nd step (the limit): truncated; r3 after its 1st: terminated.
    assert got["truncated"].tolist() == [False, True, False, True, False]
    assert got["terminated"].tolist() == [False, False, False, False, True]
    assert not store.spaces_inferred and store.observation_space.dtype == np.float32
    source = store.history()[-1].source
    assert source["done"] == {"means": "auto", "max_episode_steps": 2}
    assert source["fields"]["next_obs"] == {"derived": "next-row-final"}
    shown = run("datasets", "show", tmp_path / "ds", "--json")
    assert json.loads(shown.stdout)["versions"][-1]["source"]["mapping"][-1] == ["finished", "done"]


def test_rig_log_next_row_drops_and_says_so(tmp_path: Path) -> None:
    file = rig_csv(tmp_path)
    result = run(
        "ingest", file, "--dataset", tmp_path / "ds", *RIG_ARGS[:-2], "--map",
        "finished=terminated", "--map", "truncated=false", "--next-obs", "next-row",
    )  # fmt: skip
    assert result.exit_code == 0, result.stderr
    assert (
        "note: rig.csv: next_obs taken from the next row; the last row of each episode has "
        "none and was dropped (3 rows, 3 of them with an end flag, now lost)" in result.stderr
    )
    assert "(+5 transitions, +3 episodes)" in result.stdout


def test_rig_log_missing_fields_in_one_line(tmp_path: Path) -> None:
    file = rig_csv(tmp_path)
    result = run("ingest", file, "--dataset", tmp_path / "ds")
    assert_refused(
        result,
        "no column for fields 'episode_id', 'step', 'obs', 'action', 'reward', 'next_obs', "
        "'terminated', 'truncated'",
    )
    assert not (tmp_path / "ds").exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--map", "finished=terminated", "--map", "finished=truncated"],
         "--map: column 'finished' is mapped to both 'terminated' and 'truncated'"),
        (["--map", "finished=done", "--next-obs", "next-row"],
         "column 'finished' for 'done': say what a done is with --done-means"),
        (["--map", "finished=done", "--done-means", "auto", "--next-obs", "next-row"],
         "--done-means auto needs --max-episode-steps N"),
        (["--map", "finished=done", "--done-means", "terminated", "--max-episode-steps", "3",
          "--next-obs", "next-row"], "--max-episode-steps applies only with --done-means auto"),
        (["--map", "finished=done", "--done-means", "auto", "--max-episode-steps", "2",
          "--next-obs", "next-row"], "a step numbered 2 is past the limit"),
        (["--map", "finished=done", "--done-means", "terminated", "--map", "truncated=false"],
         "--map 'finished=done' fills both terminated and truncated"),
        (["--map", "cost=false"], "a constant is for a flag (terminated or truncated), not 'cost'"),
        (["--map", "finished=done", "--done-means", "terminated", "--next-obs", "next-row",
          "--spaces", "missing.toml"], "--spaces 'missing.toml': no such file"),
        (["--map", "finished=done", "--done-means", "terminated", "--next-obs", "next-row",
          "--spaces", "spaces.toml", "--env", "Pendulum-v1"], "--env and --spaces both give the spaces"),
        (["--map", "finished=done", "--done-means", "sometimes"],
         "--done-means 'sometimes': 'sometimes' is not one of 'terminated', 'truncated', 'auto'"),
    ],
)  # fmt: skip
def test_rig_log_bad_options(tmp_path: Path, monkeypatch, args: list[str], message: str) -> None:
    file = rig_csv(tmp_path)
    monkeypatch.chdir(tmp_path)
    base = [a for a in RIG_ARGS if a != "finished=done"]
    base = [a for i, a in enumerate(base) if not (a == "--map" and i == len(base) - 1)]
    result = run("ingest", file, "--dataset", tmp_path / "ds", *base, *args)
    # typer's own check of a choice is one line too (cli/main.py OneLineErrors).
    assert_refused(result, message)
    assert not (tmp_path / "ds").exists()


def test_spaces_for_another_source(tmp_path: Path) -> None:
    result = run("ingest", "gym:Pendulum-v1", "--dataset", tmp_path / "ds", "--spaces", "s.toml")
    assert_refused(result, "--spaces applies only to a .parquet/.csv file or folder sources")
