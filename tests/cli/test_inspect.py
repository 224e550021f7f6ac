"""``rehearsal inspect`` through the CLI: JSON contract, table, refusals."""

from __future__ import annotations

import csv
import json
from pathlib import Path

from tests.cli.sim_helpers import one_line_error, run


def test_inspect_json_csv_and_plot(setup, tmp_path) -> None:
    result = run(
        "inspect",
        setup["artifact"],
        "--json",
        "--per-cell",
        tmp_path / "cells.csv",
        "--plot",
        tmp_path / "c.png",
    )
    assert result.exit_code == 0, result.stderr
    report = json.loads(result.stdout)
    assert {"artifact_id", "cells", "transitions", "coverage"} <= set(report)
    assert report["cells"] == 20 and report["transitions"] == 1000
    shares = report["coverage"]["cells_with_at_least"]
    assert list(shares) == ["1", "2", "3", "4"] and all(0 <= v <= 1 for v in shares.values())
    assert shares["1"] >= shares["2"] >= shares["3"] >= shares["4"]
    assert {"dead_end_cells", "dead_end_transitions", "terminal_transitions"} <= set(
        report["coverage"]
    )
    with (tmp_path / "cells.csv").open() as fh:
        assert len(list(csv.DictReader(fh))) == 20
    assert (tmp_path / "c.png").read_bytes()[:4] == b"\x89PNG"


def test_inspect_table_for_people(setup) -> None:
    result = run("inspect", setup["artifact"])
    assert result.exit_code == 0, result.stderr
    assert "distinct actions" in result.stdout and "dead-end" in result.stdout


def test_inspect_refuses_missing_and_corrupt_artifacts(setup, tmp_path) -> None:
    one_line_error(run("inspect", tmp_path / "nope"), 2, "no such artifact directory")
    broken = tmp_path / "broken"
    broken.mkdir()
    for f in Path(setup["artifact"]).rglob("*"):
        if f.is_file():
            target = broken / f.relative_to(setup["artifact"])
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(f.read_bytes())
    reward = broken / "transitions" / "reward.npy"
    reward.write_bytes(reward.read_bytes()[:-8] + b"\x00" * 8)
    one_line_error(run("inspect", broken, "--json"), 2, "corrupt")
    one_line_error(run("inspect", setup["artifact"], "--plot", tmp_path / "c.jpg"), 2, "--plot")


def test_inspect_json_geometry_and_per_dimension_coverage(setup, tmp_path) -> None:
    result = run("inspect", setup["artifact"], "--json", "--per-cell", tmp_path / "cells.csv")
    assert result.exit_code == 0, result.stderr
    cov = json.loads(result.stdout)["coverage"]
    dims = cov["dimensions"]
    assert [d["dim"] for d in dims] == [0, 1, 2]
    assert [(d["low"], d["high"]) for d in dims] == [(-1.0, 1.0), (-1.0, 1.0), (-8.0, 8.0)]
    for d in dims:
        assert d["low"] <= d["min"] <= d["q05"] <= d["q50"] <= d["q95"] <= d["max"] <= d["high"]
        assert d["share_of_range"] == (d["max"] - d["min"]) / (d["high"] - d["low"])
    assert cov["radius_mean"]["median"] < cov["radius"]["median"]  # a mean below the largest
    assert cov["action_gap"]["max"] > cov["action_gap"]["min"] > 0
    with (tmp_path / "cells.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert {"radius_mean", "action_gap", "centre_0", "centre_1", "centre_2"} <= set(rows[0])
    # A cell's centre lies inside the observation space.
    assert all(-8 <= float(r["centre_2"]) <= 8 for r in rows if r["centre_2"])


def test_inspect_table_shows_dimensions(setup) -> None:
    result = run("inspect", setup["artifact"])
    assert result.exit_code == 0, result.stderr
    assert "coverage per observation dimension" in result.stdout and "action gap" in result.stdout


def test_inspect_map_with_a_runs_real_states(setup, tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)  # the run records its dataset relative to here
    trained = run(
        "train", "--env", "Pendulum-v1", "--real-budget", "128", "--schedule", "real-only",
        "--out", "run", "--hp", "n_steps=64", "--hp", "batch_size=32", "--hp", "n_epochs=1",
        "--eval-episodes", "0", "--json",
    )  # fmt: skip
    assert trained.exit_code == 0, trained.stderr
    run_id = json.loads(trained.stdout)["run_id"]
    result = run(
        "inspect", setup["artifact"], "--map", tmp_path / "map.png", "--run", "run", "--json"
    )
    assert result.exit_code == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["map"] == str(tmp_path / "map.png")
    assert report["visited"]["states"] == 128 and report["visited"]["run_id"] == run_id
    assert report["visited"]["dataset"] == "run/real-data"
    assert (tmp_path / "map.png").read_bytes()[:4] == b"\x89PNG"
    # A checkpoint folder of the run names the run too.
    checkpoint = next((tmp_path / "run" / "checkpoints").iterdir())
    again = run("inspect", setup["artifact"], "--map", tmp_path / "m2.png", "--run", checkpoint)
    assert again.exit_code == 0, again.stderr
    assert "real states of the run drawn on the map" in again.stdout


def test_inspect_map_refusals(setup, tmp_path) -> None:
    art = setup["artifact"]
    one_line_error(run("inspect", art, "--map", tmp_path / "m.svg"), 2, "--map")
    one_line_error(run("inspect", art, "--run", tmp_path), 2, "--run draws a run's states")
    one_line_error(
        run("inspect", art, "--map", tmp_path / "m.png", "--run", tmp_path),
        2,
        "not a rehearsal train run folder",
    )
    assert not (tmp_path / "m.png").exists()
