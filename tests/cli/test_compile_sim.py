"""``rehearsal compile-sim`` through typer's CliRunner."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from gymnasium import spaces
from typer.testing import CliRunner

from cli.main import app
from rehearsal_data.data.store import TransitionStore

runner = CliRunner()


def make_dataset(path: Path, n: int = 600, discrete: bool = False) -> Path:
    rng = np.random.default_rng(0)
    act_space = spaces.Discrete(2) if discrete else spaces.Box(-1.0, 1.0, (1,), np.float32)
    store = TransitionStore.create(
        path, spaces.Box(-5.0, 5.0, (4,), np.float32), act_space, env_id="CartPole-v1"
    )
    obs = rng.uniform(-1, 1, (n, 4))
    action = rng.integers(0, 2, n) if discrete else rng.uniform(-1, 1, (n, 1))
    store.append(
        {
            "episode_id": np.repeat(np.arange(n // 100), 100),
            "step": np.tile(np.arange(100), n // 100),
            "obs": obs,
            "action": action,
            "reward": np.ones(n),
            "next_obs": obs * 0.9,
            "terminated": np.tile(np.arange(100) == 99, n // 100),
            "truncated": np.zeros(n, bool),
        },
        source={"kind": "test"},
    )
    return path


def run(*args: str) -> tuple[int, str, str]:
    result = runner.invoke(app, list(args))
    return result.exit_code, result.stdout, result.stderr


def test_json_fields(tmp_path: Path) -> None:
    data = make_dataset(tmp_path / "data")
    code, out, err = run(
        "compile-sim", f"{data}@1", "--out", str(tmp_path / "sim"), "--cells", "12", "--json"
    )
    assert code == 0, err
    result = json.loads(out)  # exactly one JSON object on stdout
    assert result["cells"] == 12 and result["transitions"] == 600
    assert result["dataset"] == {"path": str(data.resolve()), "version": 1}
    assert result["path"] == str(tmp_path / "sim") and len(result["artifact_id"]) == 64
    assert result["parent"] is None and result["max_episode_steps"] == 500


def test_options_map_onto_the_config(tmp_path: Path) -> None:
    data = make_dataset(tmp_path / "data")
    code, out, err = run(
        "compile-sim",
        str(data),
        "--out",
        str(tmp_path / "sim"),
        "--discretizer",
        "grid",
        "--cells",
        "auto",
        "--min-transitions",
        "20",
        "--scaling",
        "none",
        "--seed",
        "5",
        "--json",
    )
    assert code == 0, err
    config = json.loads(out)["config"]
    assert config == {
        "discretizer": "grid",
        "cells": "auto",
        "scaling": "none",
        "seed": 5,
        "min_transitions": 20.0,
        "max_cells": None,
        "fit_sample": 1_000_000,
    }
    assert json.loads(out)["cells"] == 30


def test_discrete_and_warm_start(tmp_path: Path) -> None:
    data = make_dataset(tmp_path / "data", discrete=True)
    code, out, err = run("compile-sim", str(data), "--out", str(tmp_path / "a"), "--json")
    assert code == 0, err
    parent = json.loads(out)
    code, out, err = run(
        "compile-sim",
        str(data),
        "--out",
        str(tmp_path / "b"),
        "--parent",
        str(tmp_path / "a"),
        "--json",
    )
    assert code == 0, err
    child = json.loads(out)
    assert child["parent"] == parent["artifact_id"] and child["cells"] == parent["cells"]


def test_same_artifact_again_is_a_no_op_and_a_different_one_is_refused(tmp_path: Path) -> None:
    data = make_dataset(tmp_path / "data")
    out_dir = str(tmp_path / "sim")
    first = json.loads(run("compile-sim", str(data), "--out", out_dir, "--cells", "5", "--json")[1])
    code, out, _ = run("compile-sim", str(data), "--out", out_dir, "--cells", "5", "--json")
    assert code == 0 and json.loads(out)["artifact_id"] == first["artifact_id"]
    code, out, err = run("compile-sim", str(data), "--out", out_dir, "--cells", "6")
    assert code == 2 and out == ""
    assert err.startswith("error: --out ") and "not empty and not this artifact" in err
    assert len(err.strip().splitlines()) == 1


def test_bad_input_exits_2_with_one_line(tmp_path: Path) -> None:
    data = make_dataset(tmp_path / "data")
    cases = [
        (("--cells", "601"), "--cells 601 exceeds the 600 transitions"),
        (("--cells", "many"), "expected a positive integer or 'auto'"),
        (("--discretizer", "auto", "--cells", "4"), "--discretizer auto picks the cells itself"),
    ]
    for extra, message in cases:
        code, _, err = run("compile-sim", str(data), "--out", str(tmp_path / "x"), *extra)
        assert code == 2 and message in err, err
    code, _, err = run("compile-sim", str(tmp_path / "nothing"), "--out", str(tmp_path / "x"))
    assert code == 2 and "Traceback" not in err
    empty = TransitionStore.create(
        tmp_path / "empty", spaces.Box(-1.0, 1.0, (2,)), spaces.Discrete(2)
    )
    code, _, err = run("compile-sim", str(empty.path), "--out", str(tmp_path / "y"))
    assert code == 2 and "holds no transitions" in err
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


def test_human_output_is_one_line(tmp_path: Path) -> None:
    data = make_dataset(tmp_path / "data")
    code, out, err = run("compile-sim", str(data), "--out", str(tmp_path / "sim"), "--cells", "3")
    assert code == 0, err
    assert out.count("\n") == 1 and "3 cells, 600 transitions" in out


def test_streamed_and_in_memory_compiles_give_the_same_artifact(tmp_path: Path) -> None:
    data = make_dataset(tmp_path / "data")
    results = {}
    for flag in ("--streamed", "--in-memory"):
        out = tmp_path / flag.strip("-")
        code, stdout, err = run("compile-sim", str(data), "--out", str(out), flag, "--json")
        assert code == 0, err
        results[flag] = json.loads(stdout)
        del results[flag]["path"]
    assert results["--streamed"] == results["--in-memory"]
    manifests = [(tmp_path / d / "manifest.json").read_text() for d in ("streamed", "in-memory")]
    assert manifests[0] == manifests[1]
