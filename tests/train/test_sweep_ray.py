"""The Ray backend of a sweep against the local pool, on a local Ray of 2 CPUs."""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from typer.testing import CliRunner

ray = pytest.importorskip("ray")

from cli.main import app  # noqa: E402
from rehearsal_data.errors import InputError  # noqa: E402
from rehearsal_data.train.bench import load_grid, plan_jobs  # noqa: E402
from rehearsal_data.train.sweep import run_grid  # noqa: E402
from rehearsal_data.train.sweep_ray import RayBackend  # noqa: E402
from tests.train.bench_helpers import TINY  # noqa: E402

#: Pendulum, the rehearsing config (so each run has all three steps: its data copy, its
#: first artifact, the training), 2 seeds, 200 real steps a run (two cycles).
GRID = TINY.replace("seeds = [0]", "seeds = [0, 1]")
CONFIG = "rehearse"


@pytest.fixture(scope="module")
def local_ray() -> Iterator[None]:
    """A local Ray of 2 CPUs for the module, started and stopped as ``--ray`` does; the
    sweeps below find it initialized and use it."""
    with RayBackend(num_cpus=2):
        assert ray.is_initialized() and ray.cluster_resources()["CPU"] == 2
        yield
    assert not ray.is_initialized()


def _results(sweep: Path) -> list[dict[str, str]]:
    """``results.csv`` less the wall time."""
    with open(sweep / "results.csv") as fh:
        return [{k: v for k, v in r.items() if k != "wall_seconds"} for r in csv.DictReader(fh)]


def _train_commands(folder: Path) -> list[str]:
    return [
        line
        for line in (folder / "train.log").read_text().splitlines()
        if line.startswith("$ ") and " train " in line
    ]


def test_a_ray_sweep_gives_the_local_pools_results_and_resumes(
    tmp_path: Path, local_ray: None
) -> None:
    (tmp_path / "g.toml").write_text(GRID)
    grid = load_grid(tmp_path / "g.toml")
    local = run_grid(grid, tmp_path / "local", jobs=2, configs=[CONFIG])
    assert [r["status"] for r in local] == ["done", "done"]

    # The same grid through the CLI's --ray (the Ray of the fixture, already initialized),
    # from the same prior data (collected on the driver whichever backend runs the runs).
    out = tmp_path / "ray"
    shutil.copytree(tmp_path / "local" / "data", out / "data")
    args = ["bench", str(tmp_path / "g.toml"), "--out", str(out), "--ray", "--config", CONFIG]
    result = CliRunner().invoke(app, [*args, "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["runs"] == 2 and summary["failed"] == 0
    # Same seeds, same results, evaluation for evaluation (only the wall time differs).
    assert _results(out) == _results(tmp_path / "local")
    assert len(_results(out)) >= 4  # two runs, several evaluations each
    finals = {r["seed"]: r["final_return"] for r in local}
    for seed in (0, 1):
        run = json.loads(
            (out / "runs/Pendulum-v1/rehearse" / f"seed{seed}/summary.json").read_text()
        )
        assert run["real_steps"] == 200 and run["eval"]["mean_return"] == finals[seed]

    # Again: every run is done, none is started (their logs are as they were).
    logs = {p: p.read_text() for p in out.glob("runs/*/*/*/train.log")}
    again = CliRunner().invoke(app, [*args, "--json"])
    assert again.exit_code == 0, again.output
    assert json.loads(again.stdout)["table"] == summary["table"]
    assert {p: p.read_text() for p in logs} == logs
    assert not (out / "runs/Pendulum-v1/real").exists()  # --config ran only its config


def _children(sweep: Path) -> dict[int, int]:
    """The training worker processes of runs under ``sweep``: pid → parent pid."""
    found = {}
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            cmdline = (proc / "cmdline").read_bytes().split(b"\0")
            stat = (proc / "stat").read_text()
        except OSError:
            continue
        if (
            b"rehearsal_data.train.worker" in cmdline
            and b"train" in cmdline
            and str(sweep).encode() in b" ".join(cmdline)
        ):
            found[int(proc.name)] = int(stat.rsplit(")", 1)[1].split()[1])
    return found


def _gone(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return True
    return state == "Z"


@pytest.mark.skipif(not Path("/proc/self/stat").is_file(), reason="finds processes in /proc")
def test_a_run_whose_ray_worker_dies_is_retried_from_its_checkpoint(
    tmp_path: Path, local_ray: None
) -> None:
    # One run of four cycles.
    one = GRID.replace("seeds = [0, 1]", "seeds = [0]").replace("budget = 200", "budget = 400")
    (tmp_path / "g.toml").write_text(one)
    grid = load_grid(tmp_path / "g.toml")
    sweep = (tmp_path / "sweep").resolve()
    rows: list = []
    driver = threading.Thread(
        target=lambda: rows.extend(run_grid(grid, sweep, backend=RayBackend(), configs=[CONFIG]))
    )
    driver.start()
    folder = sweep / "runs/Pendulum-v1/rehearse/seed0"
    metrics = folder / "run/metrics.csv"
    deadline = time.monotonic() + 180
    # Kill the Ray worker running the task once the run has a phase checkpointed.
    while not (metrics.is_file() and len(metrics.read_text().splitlines()) >= 2):
        assert driver.is_alive() and time.monotonic() < deadline, "the run ended before the kill"
        time.sleep(0.1)
    ((child, worker),) = _children(sweep).items()
    os.kill(worker, signal.SIGKILL)
    driver.join(timeout=240)
    assert not driver.is_alive()
    # Its training step died with it (no two trainers in one run folder), ...
    assert _gone(child)
    # ... Ray ran the task again, and the run resumed from its checkpoint to its budget.
    assert [r["status"] for r in rows] == ["done"]
    commands = _train_commands(folder)
    assert len(commands) == 2 and '"resume":true' in commands[1].replace(" ", "")
    assert json.loads((folder / "summary.json").read_text())["real_steps"] == 400


def test_a_task_on_a_node_without_the_sweep_folder_says_so(tmp_path: Path, local_ray: None) -> None:
    (tmp_path / "g.toml").write_text(GRID)
    grid = load_grid(tmp_path / "g.toml")
    # What a node that does not mount --out meets; the task's error reaches the driver
    # as the error itself (one line in the CLI), not as Ray's wrapper of it.
    with RayBackend() as backend, pytest.raises(InputError) as caught:
        list(backend.run(plan_jobs(grid)[:1], tmp_path / "not-mounted-here", grid))
    assert "no sweep folder there on Ray node" in str(caught.value)
    assert "shared filesystem that every node mounts" in str(caught.value)


def test_a_task_whose_worker_dies_past_its_retries_is_a_failed_run(
    tmp_path: Path, local_ray: None
) -> None:
    (tmp_path / "g.toml").write_text(GRID)
    grid = load_grid(tmp_path / "g.toml")
    job = plan_jobs(grid)[0]

    @ray.remote(max_retries=0)
    def dies() -> None:
        os.kill(os.getpid(), signal.SIGKILL)

    with RayBackend(max_retries=0) as backend:
        assert backend._result(dies.remote(), job, tmp_path) == ("failed", {})
    log = (job.folder(tmp_path) / "train.log").read_text()
    assert log.startswith("ray: the run's task failed after 0 retries: ")
