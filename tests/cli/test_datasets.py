"""``rehearsal datasets show|files|export|verify``: the JSON contract, versions, return
statistics, refusals."""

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
from tests.data.helpers import DAMAGES, damage, snapshot

runner = CliRunner()
FIELDS = {
    "dataset",
    "version",
    "transitions",
    "episodes",
    "env_id",
    "observation_space",
    "action_space",
    "versions",
}


def run(*args: object):
    return runner.invoke(app, [str(a) for a in args])


def write_log(path: Path) -> dict:
    """Three episodes with known returns 3, 30 and (unfinished, so not counted) 300."""
    n = 9
    log = {
        "episode_id": np.repeat([0, 1, 2], 3),
        "step": np.tile(np.arange(3), 3),
        "obs": [[float(i), 0.0] for i in range(n)],
        "action": [[0.5 * (i % 3)] for i in range(n)],
        "reward": np.repeat([1.0, 10.0, 100.0], 3),
        "next_obs": [[float(i + 1), 0.0] for i in range(n)],
        "terminated": np.array([0, 0, 1, 0, 0, 0, 0, 0, 0], bool),
        "truncated": np.array([0, 0, 0, 0, 0, 1, 0, 0, 0], bool),
    }
    pq.write_table(pa.table(log), path)
    return log


@pytest.fixture
def dataset(tmp_path: Path) -> Path:
    """Version 1 from a file (spaces inferred), version 2 the same file again."""
    file = tmp_path / "log.parquet"
    write_log(file)
    for _ in range(2):
        assert run("ingest", file, "--dataset", tmp_path / "ds").exit_code == 0
    return tmp_path / "ds"


def test_json_fields_and_values(dataset: Path) -> None:
    result = run("datasets", "show", dataset, "--json")
    assert result.exit_code == 0, result.stderr
    out = json.loads(result.stdout)
    assert set(out) >= FIELDS
    assert (out["dataset"], out["version"], out["transitions"], out["episodes"]) == (
        str(dataset),
        2,
        18,
        6,
    )
    assert out["env_id"] is None and out["spaces_inferred"] is True
    assert out["observation_space"]["type"] == "Box" and out["observation_space"]["shape"] == [2]
    assert out["action_space"] == {
        "type": "Box",
        "shape": [1],
        "dtype": "float64",
        "low": [0.0],
        "high": [1.0],
    }
    assert [v["version"] for v in out["versions"]] == [0, 1, 2]
    for entry in out["versions"]:
        assert {"version", "added_transitions", "source", "time"} <= set(entry)
    assert out["versions"][1]["added_transitions"] == 9
    assert out["versions"][1]["source"]["kind"] == "file"
    assert out["versions"][1]["source"]["spaces"] == "inferred"
    # Only the complete episodes count: returns 3 and 30, twice.
    assert out["returns"] == {
        "complete_episodes": 4,
        "mean": 16.5,
        "std": 13.5,
        "min": 3.0,
        "max": 30.0,
    }


def test_at_version(dataset: Path) -> None:
    out = json.loads(run("datasets", "show", f"{dataset}@1", "--json").stdout)
    assert (out["version"], out["latest_version"], out["transitions"], out["episodes"]) == (
        1,
        2,
        9,
        3,
    )
    assert [v["version"] for v in out["versions"]] == [0, 1]
    empty = json.loads(run("datasets", "show", f"{dataset}@0", "--json").stdout)
    assert (
        empty["transitions"],
        empty["returns"]["complete_episodes"],
        empty["returns"]["mean"],
    ) == (0, 0, None)


def test_a_version_another_delta_writer_made_is_listed_not_read(dataset: Path) -> None:
    from deltalake import write_deltalake

    rows = pq.read_table(TransitionStore.open(dataset).files(2)[0]).slice(0, 4)
    write_deltalake(dataset, rows, mode="append")  # version 3, e.g. polars' write_delta
    result = run("datasets", "show", dataset, "--json")
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    # The newest version rehearsal wrote is shown; the foreign one is listed after it.
    assert (out["version"], out["latest_version"], out["transitions"]) == (2, 3, 18)
    assert [(v["version"], v["foreign"]) for v in out["versions"]] == [
        (0, False),
        (1, False),
        (2, False),
        (3, True),
    ]
    assert out["versions"][3]["source"] == {"kind": "other writer", "operation": "WRITE"}
    table = " ".join(run("datasets", "show", dataset).stdout.split())  # rich wraps lines
    assert "2 (latest rehearsal wrote; later 3 by another Delta writer, not read)" in table
    refused = run("datasets", "show", f"{dataset}@3")
    assert refused.exit_code == 2
    assert "version 3 was not written by rehearsal" in refused.output


def test_returns_match_a_gym_collection(tmp_path: Path) -> None:
    run("ingest", "gym:CartPole-v1", "--dataset", tmp_path / "ds", "--episodes", "4", "--seed", "0")
    out = json.loads(run("datasets", "show", tmp_path / "ds", "--json").stdout)
    got = TransitionStore.open(tmp_path / "ds").read_numpy(columns=["episode_id", "reward"])
    returns = np.bincount(got["episode_id"], weights=got["reward"])
    assert out["env_id"] == "CartPole-v1" and out["action_space"] == {
        "type": "Discrete",
        "n": 2,
        "start": 0,
    }
    assert out["returns"]["mean"] == pytest.approx(returns.mean())
    assert out["returns"]["max"] == pytest.approx(returns.max())


def test_readable_table(dataset: Path) -> None:
    result = run("datasets", "show", dataset)
    assert result.exit_code == 0, result.stderr
    text = result.stdout
    assert "Box(2,) float64 [-inf, inf] (inferred from the data)" in text
    assert "16.50 ± 13.50 (min 3.00, max 30.00) over 4 complete episodes" in text
    assert "file:" in text and "spaces=inferred" in text
    assert "2 (latest)" in text


@pytest.mark.parametrize(
    ("ref", "message"),
    [
        ("{ds}@7", "unknown version 7; versions are 0..2"),
        ("{ds}@latest", "the version after '@' must be a whole number, got 'latest'"),
        ("{tmp}/nothing", "no dataset there"),
    ],
)
@pytest.mark.parametrize("command", ["show", "files"])
def test_refusals(dataset: Path, tmp_path: Path, ref: str, message: str, command: str) -> None:
    result = run("datasets", command, ref.format(ds=dataset, tmp=tmp_path), "--json")
    assert result.exit_code == 2
    assert result.stdout == "" and result.stderr.count("\n") == 1
    assert message in result.stderr


def test_a_recorder_piece_that_starts_mid_episode_is_not_a_complete_episode(tmp_path: Path) -> None:
    import gymnasium as gym

    from rehearsal_data.data.recorder import Recorder

    env = gym.make("Pendulum-v1", max_episode_steps=10)
    store = TransitionStore.create(
        tmp_path / "ds", env.observation_space, env.action_space, env_id="Pendulum-v1"
    )
    env.action_space.seed(0)
    with store.writer({"kind": "test"}) as writer:
        recorder = Recorder(env, writer)
        recorder.reset(seed=0)
        for _ in range(3):
            recorder.step(env.action_space.sample())
        recorder.flush_partial()  # a trainer switching away: piece 1 is steps 0-2, truncated
        while not any(recorder.step(env.action_space.sample())[2:4]):
            pass  # piece 2: steps 3-9, ends at the time limit
    got = store.read_numpy(columns=["episode_id", "step", "reward"])
    assert got["step"][got["episode_id"] == 1][0] == 3
    out = json.loads(run("datasets", "show", tmp_path / "ds", "--json").stdout)
    assert out["returns"]["complete_episodes"] == 1
    assert out["returns"]["mean"] == pytest.approx(got["reward"][got["episode_id"] == 0].sum())


# -- datasets export --------------------------------------------------------------------


def test_files_lists_a_version_for_other_readers(dataset: Path) -> None:
    out = json.loads(run("datasets", "files", f"{dataset}@1", "--json").stdout)
    assert set(out) == {"dataset", "version", "transitions", "files"}
    assert (out["dataset"], out["version"], out["transitions"]) == (str(dataset), 1, 9)
    latest = json.loads(run("datasets", "files", dataset, "--json").stdout)
    assert (latest["version"], latest["transitions"], len(latest["files"])) == (2, 18, 2)
    assert latest["files"][:1] == out["files"] and Path(out["files"][0]).is_absolute()
    assert sum(pq.read_metadata(f).num_rows for f in latest["files"]) == 18
    text = run("datasets", "files", dataset)
    assert text.exit_code == 0 and text.stdout.splitlines() == latest["files"]
    empty = run("datasets", "files", f"{dataset}@0")
    assert (empty.exit_code, empty.stdout) == (0, "")


EXPORT_FIELDS = {"dataset", "version", "transitions", "episodes"}


@pytest.fixture
def pendulum(tmp_path: Path) -> Path:
    path = tmp_path / "pendulum"
    result = run("ingest", "gym:Pendulum-v1", "--dataset", path, "--steps", "300", "--seed", "0")
    assert result.exit_code == 0, result.stderr
    return path


def test_export_parquet_json_and_round_trip(pendulum: Path, tmp_path: Path) -> None:
    out = tmp_path / "p.parquet"
    result = run("datasets", "export", f"{pendulum}@1", "--out", out, "--json")
    assert result.exit_code == 0, result.stderr
    assert result.stdout.count("\n") == 1
    assert json.loads(result.stdout) == {
        "dataset": str(pendulum),
        "version": 1,
        "transitions": 300,
        "episodes": 2,
        "out": str(out),
    }
    back = run("ingest", out, "--dataset", tmp_path / "back", "--env", "Pendulum-v1", "--json")
    assert back.exit_code == 0, back.stderr
    a = TransitionStore.open(pendulum).read_numpy()
    b = TransitionStore.open(tmp_path / "back").read_numpy()
    for name in ("episode_id", "step", "obs", "action", "reward", "next_obs", "terminated"):
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    np.testing.assert_array_equal(a["truncated"], b["truncated"])


def test_export_minari_json_and_round_trip(
    pendulum: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "hub"))
    result = run("datasets", "export", pendulum, "--minari", "rehearsal/pend-v1", "--json")
    assert result.exit_code == 0, result.stderr
    out = json.loads(result.stdout)
    assert set(out) >= EXPORT_FIELDS | {"minari_id"} and "out" not in out
    assert (out["minari_id"], out["transitions"], out["episodes"]) == ("rehearsal/pend-v1", 300, 2)
    assert (tmp_path / "hub" / "rehearsal" / "pend-v1" / "data").is_dir()
    back = run("ingest", "minari:rehearsal/pend-v1", "--dataset", tmp_path / "back", "--json")
    assert back.exit_code == 0, back.stderr
    assert json.loads(back.stdout)["transitions"] == 300
    a = TransitionStore.open(pendulum).read_numpy()
    b = TransitionStore.open(tmp_path / "back").read_numpy()
    for name in ("obs", "action", "reward", "next_obs", "terminated", "truncated"):
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


def test_export_prints_one_line(dataset: Path, tmp_path: Path) -> None:
    result = run("datasets", "export", dataset, "--minari", "rehearsal/log-v0")
    assert result.exit_code == 0, result.stderr
    assert result.stdout == (
        f"{dataset}@2: 18 transitions, 6 episodes -> Minari dataset 'rehearsal/log-v0' "
        "(6 episodes)\n"
    )
    result = run("datasets", "export", f"{dataset}@1", "--out", tmp_path / "v1.parquet")
    assert result.stdout == f"{dataset}@1: 9 transitions, 3 episodes -> {tmp_path / 'v1.parquet'}\n"


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("{ds}",), "give --out FILE.parquet or --minari DATASET_ID"),
        (("{ds}", "--out", "{tmp}/x.parquet", "--minari", "a/b-v0"), "give one of them, not both"),
        (("{tmp}/nothing", "--out", "{tmp}/x.parquet"), "no dataset there"),
        (("{ds}@5", "--out", "{tmp}/x.parquet"), "unknown version 5; versions are 0..2"),
        (("{ds}@v1", "--minari", "ab/x-v0"), "the version after '@' must be a whole number"),
        (("{ds}", "--out", "{tmp}/log.parquet"), "already exists; rehearsal never overwrites"),
        (("{ds}", "--minari", "ab/x"), "--minari 'ab/x': not a Minari dataset id"),
        (("{ds}", "--minari", "ab/taken-v0"), "a Minari dataset with this id already exists"),
    ],
)
def test_export_refusals(
    dataset: Path, tmp_path: Path, args: tuple[str, ...], message: str
) -> None:
    (tmp_path / "log.parquet").write_bytes(b"not mine to replace")
    (tmp_path / "minari" / "ab" / "taken-v0" / "data").mkdir(parents=True)
    before = sorted(tmp_path.rglob("*"))
    result = run(
        "datasets", "export", *(a.format(ds=dataset, tmp=tmp_path) for a in args), "--json"
    )
    assert result.exit_code == 2
    assert result.stdout == "" and result.stderr.count("\n") == 1
    assert message in result.stderr and "Traceback" not in result.stderr
    assert sorted(tmp_path.rglob("*")) == before
    assert (tmp_path / "log.parquet").read_bytes() == b"not mine to replace"


# -- integrity: verify, and damage refused by every command --------------------------------

INTEGRITY_FIELDS = {
    "dataset",
    "version",
    "latest_version",
    "status",
    "checked",
    "versions",
    "problems",
}


def test_verify_intact_dataset(dataset: Path) -> None:
    result = run("datasets", "verify", dataset, "--json")
    assert result.exit_code == 0, result.stderr
    out = json.loads(result.stdout)
    assert set(out) == INTEGRITY_FIELDS
    assert (out["status"], out["latest_version"], out["problems"]) == ("verified", 2, [])
    assert out["checked"]["files"] == out["checked"]["hashed_files"] == 2
    assert [v["status"] for v in out["versions"]] == ["verified"] * 3
    one = json.loads(run("datasets", "verify", f"{dataset}@1", "--json").stdout)
    assert (one["version"], one["checked"]["files"], len(one["versions"])) == (1, 1, 2)
    text = run("datasets", "verify", dataset)
    assert text.exit_code == 0 and text.stdout.startswith(f"{dataset}: verified: 3 log entries")
    shown = json.loads(run("datasets", "show", dataset, "--json").stdout)
    assert shown["integrity"]["status"] == "verified" and shown["integrity"]["files"] == 2


def test_a_dataset_written_before_checksums_is_shown_unverified(dataset: Path) -> None:
    import shutil

    shutil.rmtree(dataset / "_rehearsal" / "versions")
    shown = run("datasets", "show", dataset)
    assert shown.exit_code == 0, shown.stderr
    assert "unverified (2 of 2 files written before rehearsal kept checksums" in " ".join(
        shown.stdout.split()
    )
    result = run("datasets", "verify", dataset, "--json")
    assert result.exit_code == 0
    assert json.loads(result.stdout)["status"] == "unverified"


@pytest.mark.parametrize("how", DAMAGES)
@pytest.mark.parametrize("command", ["show", "export", "compile-sim", "verify", "files"])
def test_damage_is_refused_with_one_line_and_nothing_written(
    dataset: Path, tmp_path: Path, how: str, command: str
) -> None:
    hit = damage(dataset, how)
    before = snapshot(dataset)
    out = tmp_path / ("out.parquet" if command == "export" else "out")
    args = {
        "show": ("datasets", "show", dataset),
        "export": ("datasets", "export", dataset, "--out", out),
        "compile-sim": ("compile-sim", dataset, "--out", out, "--cells", "2"),
        "verify": ("datasets", "verify", dataset),
        "files": ("datasets", "files", dataset),
    }[command]
    result = run(*args)
    assert result.exit_code == 2, result.output
    assert result.stderr.count("\n") == 1 and "Traceback" not in result.stderr
    assert result.stderr.startswith(f"error: {dataset / hit}: ")
    if command != "verify":
        assert result.stdout == ""
    else:
        assert f"problem: {dataset / hit}: " in result.stdout
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds", "log.parquet"]
    assert snapshot(dataset) == before
