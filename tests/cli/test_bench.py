from __future__ import annotations

import importlib.util
import json
import socket
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cli.main import app
from tests.train.bench_helpers import TINY


@pytest.mark.slow
def test_tiny_bench_runs_reports_and_resumes(tmp_path: Path) -> None:
    grid = tmp_path / "tiny.toml"
    grid.write_text(TINY)
    out = tmp_path / "sweep"
    # --config runs only that config; runs.csv and the report hold what is finished.
    first = CliRunner().invoke(
        app, ["bench", str(grid), "--out", str(out), "--config", "rehearse", "--json"]
    )
    assert first.exit_code == 0, first.output
    assert json.loads(first.stdout)["runs"] == 1
    assert not (out / "runs" / "Pendulum-v1" / "real").exists()
    assert len((out / "runs.csv").read_text().splitlines()) == 2
    result = CliRunner().invoke(
        app, ["bench", str(grid), "--out", str(out), "--jobs", "2", "--json"]
    )
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["runs"] == 2 and summary["failed"] == 0
    rows = {(r["config"], r["budget"]): r for r in summary["table"]}
    assert rows[("real", 200)]["n"] == 1 and rows[("rehearse", 200)]["n"] == 1
    assert (out / "report.md").is_file() and (out / "plots" / "Pendulum-v1.png").is_file()
    runs = (out / "runs.csv").read_text().splitlines()
    assert len(runs) == 3 and all(",done," in line for line in runs[1:])
    # Every run recorded exactly its budget into its own copy of the prior data.
    for config in ("real", "rehearse"):
        run = json.loads(
            (out / "runs" / "Pendulum-v1" / config / "seed0" / "summary.json").read_text()
        )
        assert run["real_steps"] == 200
    # The config's own compile flags won over the grid's.
    sim0 = out / "runs" / "Pendulum-v1" / "rehearse" / "seed0" / "sim0" / "manifest.json"
    assert json.loads(sim0.read_text())["cells"] == 4
    # A second call finds every run done and only rebuilds the report.
    again = CliRunner().invoke(app, ["bench", str(grid), "--out", str(out), "--json"])
    assert again.exit_code == 0
    assert json.loads(again.stdout)["table"] == summary["table"]
    # --export keeps the results without the data; a copy of the export resumes as done.
    export = tmp_path / "export"
    exported = CliRunner().invoke(
        app,
        ["bench", str(grid), "--out", str(out), "--report-only", "--export", str(export), "--json"],
    )
    assert exported.exit_code == 0, exported.output
    assert json.loads(exported.stdout)["runs"] == 2
    texts = [f.read_text() for f in export.rglob("*") if f.suffix in (".json", ".log", ".md")]
    assert len(texts) >= 5 and not any(str(tmp_path) in text for text in texts)  # shareable
    assert not any(p.name == "_delta_log" for p in export.rglob("*"))
    assert (
        export / "runs" / "Pendulum-v1" / "rehearse" / "seed0" / "run" / "metrics.csv"
    ).is_file()
    resumed = CliRunner().invoke(app, ["bench", str(grid), "--out", str(export), "--json"])
    assert resumed.exit_code == 0, resumed.output
    assert json.loads(resumed.stdout)["table"] == summary["table"]
    assert not (export / "runs" / "Pendulum-v1" / "real" / "seed0" / "data").exists()  # skipped


def test_bench_refuses_a_bad_grid(tmp_path: Path) -> None:
    grid = tmp_path / "bad.toml"
    grid.write_text("seeds = [0]\n")
    result = CliRunner().invoke(app, ["bench", str(grid), "--out", str(tmp_path / "s")])
    assert result.exit_code == 2
    assert "missing 'envs'" in result.stderr
    assert "Traceback" not in result.output


def test_bench_refuses_a_misspelt_sim_key_at_load(tmp_path: Path) -> None:
    grid = tmp_path / "g.toml"
    grid.write_text(TINY.replace("sim_horizon = 10", "sim_horzion = 10"))
    result = CliRunner().invoke(app, ["bench", str(grid), "--out", str(tmp_path / "s")])
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].endswith(
        "[configs.rehearse]: sim_horzion: unknown key; did you mean sim_horizon?"
    )
    assert not (tmp_path / "s").exists()  # refused before anything ran


def test_bench_refuses_another_grids_sweep(tmp_path: Path) -> None:
    grid = tmp_path / "g.toml"
    grid.write_text(TINY)
    out = tmp_path / "s"
    out.mkdir()
    (out / "grid.toml").write_text("name = 'other'\n")
    # Running it, and reporting it (a report of its runs under this grid's config names).
    for extra in ([], ["--report-only"]):
        result = CliRunner().invoke(app, ["bench", str(grid), "--out", str(out), *extra])
        assert result.exit_code == 2
        assert "holds a sweep of another grid" in result.stderr
    assert not (out / "report.md").exists()


def test_bench_refuses_an_unknown_config_or_seed(tmp_path: Path) -> None:
    grid = tmp_path / "g.toml"
    grid.write_text(TINY)
    out = tmp_path / "s"
    for args, message in (
        (["--config", "sac"], "--config sac: the grid has no such config (it has real, rehearse)"),
        (["--seed", "3"], "--seed 3: the grid has no such seed (it has 0)"),
        (["--config", "real", "--report-only"], "--report-only runs none"),
    ):
        result = CliRunner().invoke(app, ["bench", str(grid), "--out", str(out), *args])
        assert result.exit_code == 2, result.output
        assert message in result.stderr and len(result.stderr.strip().splitlines()) == 1
        assert "Traceback" not in result.output
    assert not (out / "grid.toml").exists()  # nothing was started


def _refused(result, message: str) -> None:
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], result.stderr


def test_bench_ray_without_the_extra_says_which_to_install(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    grid = tmp_path / "g.toml"
    grid.write_text(TINY)
    monkeypatch.setitem(sys.modules, "ray", None)  # what `import ray` meets when not installed
    result = CliRunner().invoke(app, ["bench", str(grid), "--out", str(tmp_path / "s"), "--ray"])
    _refused(result, 'Ray is not installed; install the extra: pip install "rehearsal[ray]"')
    assert not (tmp_path / "s").exists()  # refused before anything ran


needs_ray = pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="needs ray")


@needs_ray
def test_bench_ray_refuses_a_bad_address_at_once(tmp_path: Path) -> None:
    grid = tmp_path / "g.toml"
    grid.write_text(TINY)
    out = tmp_path / "s"
    with socket.socket() as free:  # a loopback port nothing listens at
        free.bind(("127.0.0.1", 0))
        port = free.getsockname()[1]
    for address, message in (
        (f"127.0.0.1:{port}", f"--ray 127.0.0.1:{port}: no Ray cluster answers there"),
        ("nohost", "--ray nohost: expected HOST:PORT"),
    ):
        result = CliRunner().invoke(app, ["bench", str(grid), "--out", str(out), "--ray", address])
        _refused(result, message)
    assert not out.exists()


def test_bench_ray_on_a_cluster_takes_neither_jobs_nor_a_relative_out(tmp_path: Path) -> None:
    grid = tmp_path / "g.toml"
    grid.write_text(TINY)
    out = tmp_path / "s"
    args = ["bench", str(grid), "--ray", "127.0.0.1:1"]
    result = CliRunner().invoke(app, [*args, "--out", str(out), "--jobs", "2"])
    _refused(result, "--jobs: the cluster at --ray 127.0.0.1:1 has the CPUs it has")
    result = CliRunner().invoke(app, [*args, "--out", "s"])
    _refused(result, "--out s: with --ray ADDRESS, --out must be an absolute path on a shared")
    assert not out.exists()
