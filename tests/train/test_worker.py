"""The bench's worker: each step of a run is a library call (no command line involved)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from rehearsal_data.train import worker


@pytest.fixture
def trained_configs(monkeypatch: pytest.MonkeyPatch) -> list[Any]:
    """Replace the trainer by one that records its config and returns a stand-in summary."""
    configs: list[Any] = []

    class NoRun:
        def __init__(self, config: Any, **_: object) -> None:
            configs.append(config)

        def run(self) -> dict[str, Any]:
            return {"real_steps": 0}

    monkeypatch.setattr("rehearsal_data.train.trainer.Trainer", NoRun)
    return configs


def _toml(value: object) -> str:
    """A TOML value as a grid writes it (None as the option's text ``none``)."""
    return (
        '"none"'
        if value is None
        else json.dumps(list(value) if isinstance(value, tuple) else value)
    )


def test_a_grid_key_of_every_sim_option_reaches_the_trainer(
    tmp_path: Path, trained_configs: list[Any]
) -> None:
    from rehearsal_data.options import options_of
    from rehearsal_data.sim.options import SimEnvConfig
    from rehearsal_data.train.bench import load_grid, plan_jobs

    # A value for every option (many unlike the trainer's preset), each a key of the grid.
    values = {o.name: o.choices[0] if o.choices else o.default for o in options_of(SimEnvConfig)}
    values.update(horizon=7, k=2, recent_n=300, time_limit=150, halt_reward=-2.5)
    keys = "".join(f"{o.key('sim')} = {_toml(values[o.name])}\n" for o in options_of(SimEnvConfig))
    grid = tmp_path / "g.toml"
    grid.write_text(
        'seeds = [0]\n[envs."Pendulum-v1"]\nreal_budget = 200\n'
        '[configs.every]\nschedule = "real:100,sim:200"\n' + keys
    )
    (job,) = plan_jobs(load_grid(grid))
    # What the bench asks a worker to train (bench.run_job), called in this process.
    summary = worker.train(
        out=str(tmp_path / "r"), env_id="Pendulum-v1", sim="sim0", seed=0, keys=job.flags
    )
    assert summary == {"real_steps": 0}
    assert trained_configs[0].sim_options == SimEnvConfig(**values)


def test_a_killed_run_resumes_from_its_own_config(
    tmp_path: Path, trained_configs: list[Any]
) -> None:
    from rehearsal_data.train.config import TrainConfig

    run = tmp_path / "r"
    run.mkdir()
    TrainConfig(env_id="Pendulum-v1", out=str(run), seed=4, schedule="real-only").save(
        run / "config.json"
    )
    worker.train(out=str(run), resume=True, keys={"seed": 9})
    assert trained_configs[0].seed == 4  # config.json's, not the request's


def test_main_prints_the_result_as_the_last_line(
    capsys: pytest.CaptureFixture[str], trained_configs: list[Any], tmp_path: Path
) -> None:
    request = {"out": str(tmp_path / "r"), "env_id": "Pendulum-v1", "keys": {}}
    assert worker.main(["train", json.dumps(request)]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1]) == {"real_steps": 0}


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["train", "{not json"], "error: the request is not valid JSON"),
        (["train", "[1]"], "error: the request must be a JSON object"),
        (["fly", "{}"], "usage: python -m rehearsal_data.train.worker {ingest,compile,train}"),
        (
            ["compile", json.dumps({"dataset": "d", "out": "o", "config": {"cels": 4}})],
            "error: compile config: unknown field(s) ['cels']",
        ),
    ],
)
def test_bad_input_is_one_line_on_stderr_and_exit_2(
    capsys: pytest.CaptureFixture[str], args: list[str], message: str
) -> None:
    assert worker.main(args) == 2
    captured = capsys.readouterr()
    assert captured.err.startswith(message) and len(captured.err.strip().splitlines()) == 1
    assert captured.out == ""


def test_command_runs_this_interpreter_on_the_worker_module() -> None:
    import sys

    cmd = worker.command("compile", {"dataset": "d", "out": "o", "config": {}})
    assert cmd[:3] == [sys.executable, "-m", "rehearsal_data.train.worker"]
    assert cmd[3] == "compile" and json.loads(cmd[4]) == {"dataset": "d", "out": "o", "config": {}}
    with pytest.raises(ValueError, match="unknown worker task 'fly'"):
        worker.command("fly", {})


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux's parent-death signal")
def test_a_worker_started_for_a_parent_that_is_gone_dies_at_once() -> None:
    # A usage error (exit 2) once the worker runs; killed before that if its parent is
    # not the one the sweep named (it died before the worker could follow it).
    cmd = [sys.executable, "-m", worker.MODULE, "nosuch", "{}"]
    mine = {**os.environ, worker.PARENT_ENV: str(os.getpid())}
    assert subprocess.run(cmd, env=mine, capture_output=True, check=False).returncode == 2
    gone = {**os.environ, worker.PARENT_ENV: "1"}
    assert subprocess.run(cmd, env=gone, capture_output=True, check=False).returncode == -9
