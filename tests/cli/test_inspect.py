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
