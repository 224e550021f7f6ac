"""``rehearsal run`` through the CLI: a policy trained by ``rehearsal train`` on a user's own
env class, run for N episodes, its returns shown or as JSON, recorded with ``--record``."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from rehearsal_data.data.store import TransitionStore
from tests import own_envs
from tests.cli.sim_helpers import one_line_error, run

ENV = "tests.own_envs:Drift"
JSON_FIELDS = {"env", "policy", "seed", "episodes", "steps", "returns", "lengths", "mean_return",
               "std_return", "record"}  # fmt: skip


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("cli-run") / "run"
    result = run("train", "--env", ENV, "--schedule", "real-only", "--real-budget", 128,
                 "--hp", "n_steps=64", "--hp", "batch_size=32", "--hp", "n_epochs=1",
                 "--eval-episodes", 1, "--out", out)  # fmt: skip
    assert result.exit_code == 0, result.stderr
    return out


def test_json_is_one_object_with_each_return(trained: Path) -> None:
    result = run("run", trained / "best", "--env", ENV, "--episodes", 3, "--seed", 4, "--json")
    assert result.exit_code == 0, result.stderr
    out = json.loads(result.stdout)
    assert set(out) == JSON_FIELDS and out["record"] is None
    assert out["episodes"] == 3 and out["lengths"] == [own_envs.EPISODE] * 3
    assert out["steps"] == 3 * own_envs.EPISODE and out["seed"] == 4
    assert out["policy"]["normalizer"]["kind"] == "rehearsal"
    assert out["mean_return"] == pytest.approx(sum(out["returns"]) / 3)


def test_the_table_shows_each_episode_and_the_mean(trained: Path) -> None:
    result = run("run", trained, "--env", ENV, "--episodes", 2)
    assert result.exit_code == 0, result.stderr
    again = json.loads(run("run", trained, "--env", ENV, "--episodes", 2, "--json").stdout)
    for k, ret in enumerate(again["returns"]):  # deterministic: the same returns both times
        # episode, its seed, return, steps
        row = rf"│\s+{k}\s+│\s+{k}\s+│\s+{re.escape(f'{ret:.2f}')}\s+│\s+{own_envs.EPISODE}\s+│"
        assert re.search(row, result.stdout), result.stdout
    assert (
        f"mean return {again['mean_return']:.2f} ± {again['std_return']:.2f} over 2 "
        f"deterministic episodes, {2 * own_envs.EPISODE} env steps"
    ) in result.stdout


def test_record_adds_a_version_with_every_step(trained: Path, tmp_path: Path) -> None:
    result = run("run", trained, "--env", ENV, "--episodes", 4, "--record", tmp_path / "ds",
                 "--json")  # fmt: skip
    assert result.exit_code == 0, result.stderr
    out = json.loads(result.stdout)
    store = TransitionStore.open(tmp_path / "ds")
    assert out["record"] == {"dataset": str(tmp_path / "ds"), "version": store.version,
                             "added_transitions": out["steps"], "transitions": out["steps"]}  # fmt: skip
    assert store.history()[-1].added_transitions == out["steps"] == 4 * own_envs.EPISODE
    assert store.count() == (out["steps"], 4)
    shown = json.loads(run("datasets", "show", tmp_path / "ds", "--json").stdout)
    assert shown["versions"][-1]["source"]["kind"] == "run"


@pytest.mark.parametrize(
    ("args", "code", "message"),
    [
        (
            ["--env", "Pendulum-v1"],
            2,
            "the model's observation space Box(1,) float32 [-10, 10] "
            "does not match the env's Box(3,)",
        ),
        (["--env", ENV, "--episodes", "0"], 2, "--episodes: expected an integer >= 1, got 0"),
        (["--env", "nomodule_here:Env"], 2, "--env nomodule_here:Env: cannot import module"),
        (["--env", "tests.own_envs:Busy"], 1, "--env tests.own_envs:Busy: making the env failed"),
    ],
)
def test_refusals_are_one_line(trained: Path, args: list[str], code: int, message: str) -> None:
    result = run("run", trained, *args, "--record", "ds")
    one_line_error(result, code, message)
    assert not Path("ds").exists()


def test_a_missing_policy_is_named_as_the_argument() -> None:
    one_line_error(
        run("run", "nowhere", "--env", ENV), 2, "error: POLICY 'nowhere': no such model file"
    )
