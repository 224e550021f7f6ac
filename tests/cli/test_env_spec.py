"""Every command that takes an env takes the same specs, and refuses the same mistakes alike.

``ingest gym:SPEC``, ``ingest FILE --env SPEC``, ``train --env``, ``eval-sim --env`` and
``run --env`` resolve their env through ``rehearsal_data.data.env_spec``; ``compile-sim``
records the episode limit of the env its dataset names.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from rehearsal_data.data.export import export_parquet
from rehearsal_data.data.store import TransitionStore
from rehearsal_data.sim.artifact import SimArtifact
from tests import own_envs
from tests.cli.sim_helpers import one_line_error, run

FORMS = ["tests.own_envs:Drift-v0", "tests.own_envs:Drift", "tests.own_envs:make_drift"]


@pytest.fixture(scope="module")
def drift(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """300 random steps of the own env (through ``ingest gym:module:Class``), a Parquet
    export of them and an artifact compiled from them."""
    root = tmp_path_factory.mktemp("own-env")
    result = run("ingest", "gym:tests.own_envs:Drift", "--dataset", root / "ds", "--steps", 300,
                 "--seed", 0)  # fmt: skip
    assert result.exit_code == 0, result.stderr
    export_parquet(root / "ds", root / "log.parquet")
    result = run("compile-sim", root / "ds", "--out", root / "sim", "--cells", 8)
    assert result.exit_code == 0, result.stderr
    return {"dataset": root / "ds", "log": root / "log.parquet", "sim": root / "sim"}


@pytest.mark.parametrize("spec", FORMS)
def test_ingest_gym_takes_every_form_and_records_it(spec: str, tmp_path: Path) -> None:
    result = run("ingest", f"gym:{spec}", "--dataset", tmp_path / "ds", "--steps", 30, "--json")
    assert result.exit_code == 0, result.stderr
    assert json.loads(result.stdout)["added_transitions"] == 30
    store = TransitionStore.open(tmp_path / "ds")
    assert store.env_id == spec and store.history()[-1].source["env_id"] == spec


@pytest.mark.parametrize("spec", FORMS)
def test_files_take_the_spaces_of_every_form(spec: str, drift, tmp_path: Path) -> None:
    result = run("ingest", drift["log"], "--dataset", tmp_path / "ds", "--env", spec, "--json")
    assert result.exit_code == 0, result.stderr
    store = TransitionStore.open(tmp_path / "ds")
    assert store.env_id == spec and not store.spaces_inferred


@pytest.mark.parametrize("spec", FORMS)
def test_eval_sim_runs_the_policy_in_every_form(spec: str, drift) -> None:
    result = run("eval-sim", drift["sim"], "--policy", "random", "--env", spec, "--episodes", 2,
                 "--json")  # fmt: skip
    assert result.exit_code == 0, result.stderr
    real = json.loads(result.stdout)["policy"]["real"]
    assert real["length"]["mean"] == own_envs.EPISODE


@pytest.mark.parametrize("spec", FORMS)
def test_run_takes_every_form(spec: str) -> None:
    result = run("run", "random", "--env", spec, "--episodes", 2, "--json")
    assert result.exit_code == 0, result.stderr
    out = json.loads(result.stdout)
    assert out["env"] == spec and out["steps"] == 2 * own_envs.EPISODE


def test_train_takes_a_class_and_records_its_data_under_it(tmp_path: Path) -> None:
    result = run("train", "--env", "tests.own_envs:Drift", "--schedule", "real-only",
                 "--real-budget", 64, "--hp", "n_steps=64", "--hp", "batch_size=32",
                 "--hp", "n_epochs=1", "--eval-episodes", 1, "--out", tmp_path / "run",
                 "--json")  # fmt: skip
    assert result.exit_code == 0, result.stderr
    out = json.loads(result.stdout)
    assert out["real_steps"] == 64
    assert TransitionStore.open(out["dataset"]).env_id == "tests.own_envs:Drift"


@pytest.mark.parametrize(
    ("spec", "limit"),
    [
        ("tests.own_envs:Drift-v0", own_envs.EPISODE),  # the id's
        ("tests.own_envs:Drift", own_envs.EPISODE),  # the class is Drift-v0's entry point
        ("tests.own_envs:make_drift", None),  # registered nowhere: its env ends its episodes
    ],
)
def test_compile_sim_records_the_registered_episode_limit(spec, limit, tmp_path: Path) -> None:
    run("ingest", f"gym:{spec}", "--dataset", tmp_path / "ds", "--steps", 60)
    result = run("compile-sim", tmp_path / "ds", "--out", tmp_path / "sim", "--cells", 4)
    assert result.exit_code == 0, result.stderr
    assert SimArtifact.load(tmp_path / "sim").max_episode_steps == limit


BAD = [
    ("no_such_module_here:Env", "cannot import module 'no_such_module_here' (ModuleNotFoundError"),
    ("tests.own_envs:Nope", "module 'tests.own_envs' has no attribute 'Nope' and registers no"),
    ("tests.own_envs:NotAnEnv", "NotAnEnv is a class but not a gymnasium.Env subclass"),
    ("tests.own_envs:SETTINGS", "a dict, neither a gymnasium.Env class nor a factory"),
    ("tests.own_envs:NeedsPort", "its constructor needs port; rehearsal calls it with no arg"),
    ("tests.own_envs:make_nothing", "the factory returned a str, not a gymnasium.Env"),
    ("tests.own_envs:DictObs", "rehearsal needs a Box observation space, got Dict"),
    ("NoSuchEnv-v0", "unknown or unavailable env id"),
]


def commands(spec: str, drift: dict[str, Path], tmp_path: Path) -> list[tuple[str, list[object]]]:
    """Each command given ``spec`` as its env, with how its message names the spec."""
    env = f"--env {spec}"
    return [
        (f"gym:{spec}", ["ingest", f"gym:{spec}", "--dataset", tmp_path / "a", "--steps", 5]),
        (env, ["ingest", drift["log"], "--dataset", tmp_path / "b", "--env", spec]),
        (env, ["train", "--env", spec, "--schedule", "real-only", "--out", tmp_path / "run"]),
        (env, ["eval-sim", drift["sim"], "--policy", "random", "--env", spec]),
        (env, ["run", "random", "--env", spec, "--episodes", 1, "--record", tmp_path / "c"]),
    ]


def nothing_created(tmp_path: Path) -> bool:
    return not any((tmp_path / name).exists() for name in ("a", "b", "c", "run"))


@pytest.mark.parametrize(("spec", "why"), BAD)
def test_every_command_refuses_a_bad_spec_in_one_line(spec, why, drift, tmp_path: Path) -> None:
    for named, args in commands(spec, drift, tmp_path):
        one_line_error(run(*args), 2, f"error: {named}: {why}")
    assert nothing_created(tmp_path)


def test_every_command_reports_a_failing_constructor_as_a_run_time_failure(drift, tmp_path) -> None:
    spec = "tests.own_envs:Busy"
    for named, args in commands(spec, drift, tmp_path):
        why = "making the env failed (OSError: the serial port is busy)"
        one_line_error(run(*args), 1, f"error: {named}: {why}")
    assert nothing_created(tmp_path)
