from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from rehearsal_data.errors import InputError
from rehearsal_data.train.bench import load_grid, plan_jobs
from rehearsal_data.train.report import budget_table, load_results
from rehearsal_data.train.results import shareable
from rehearsal_data.train.sweep import check_continues
from tests.train.bench_helpers import GRID, MORE, grid_file
from tests.train.report.helpers import fake_results


def test_a_config_may_set_its_own_compile_flags(tmp_path: Path) -> None:
    text = (
        GRID
        + '[configs.coarse]\nschedule = "real:100,sim:400"\n[configs.coarse.compile]\ncells = 2\ndiscretizer = "grid"\n'
    )
    jobs = {j.config: j for j in plan_jobs(load_grid(grid_file(tmp_path, text)))}
    assert jobs["rehearse"].compile == {"cells": 8}
    assert jobs["coarse"].compile == {"cells": 2, "discretizer": "grid"}
    assert "compile" not in jobs["coarse"].flags  # not a `rehearsal train` flag
    bad = GRID + '[configs.coarse]\ncompile = "grid"\n'
    with pytest.raises(InputError, match="'compile' must be a table"):
        load_grid(grid_file(tmp_path, bad))


def test_a_side_config_may_run_at_fewer_of_the_grid_seeds(tmp_path: Path) -> None:
    grid = load_grid(
        grid_file(
            tmp_path, GRID.replace("sim_horizon = 20\n", "sim_horizon = 20\nseeds = [0, 2]\n")
        )
    )
    assert grid.seeds_of("rehearse") == (0, 2) and grid.seeds_of("real") == (0, 1, 2)
    planned = [(j.config, j.seed) for j in plan_jobs(grid)]
    assert planned == [("real", 0), ("rehearse", 0), ("real", 1), ("real", 2), ("rehearse", 2)]
    assert all("seeds" not in j.flags for j in plan_jobs(grid))  # not a `rehearsal train` flag
    # The report leaves out the seed the config does not run, even if results exist for it.
    fake_results(tmp_path)
    by = {(r["config"], r["budget"]): r for r in budget_table(grid, load_results(tmp_path))}
    assert by[("rehearse", 100)]["values"] == [-700.0, -698.0]
    for bad in ("[3]", "[]", '"all"', "[true]"):
        text = GRID.replace("sim_horizon = 20\n", f"sim_horizon = 20\nseeds = {bad}\n")
        with pytest.raises(InputError, match=r"\[configs.rehearse\]: 'seeds' must be"):
            load_grid(grid_file(tmp_path, text))


def test_load_and_plan(tmp_path: Path) -> None:
    grid = load_grid(grid_file(tmp_path))
    assert grid.name == "tiny" and grid.seeds == (0, 1, 2)
    assert grid.envs[0].real_budget == 300 and grid.envs[0].plateau == -500
    jobs = plan_jobs(grid)
    assert len(jobs) == 6
    # Seed-major: both configs at seed 0 come first.
    assert [(j.config, j.seed) for j in jobs[:2]] == [("real", 0), ("rehearse", 0)]
    assert jobs[0].real_only and not jobs[1].real_only
    assert jobs[1].folder(tmp_path) == tmp_path / "runs" / "Pendulum-v1" / "rehearse" / "seed0"
    # real-only:N is a real-only baseline too: no simulator is compiled for it.
    phased = load_grid(grid_file(tmp_path, GRID.replace('"real-only"', '"real-only:150"')))
    assert plan_jobs(phased)[0].real_only


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("seeds = [0]\n[configs.a]\n", "missing 'envs'"),
        (
            'seeds = []\n[envs."X-v0"]\nreal_budget = 5\n[configs.a]\n',
            "'seeds' must be a non-empty list",
        ),
        (
            'seeds = [0]\n[envs."X-v0"]\nreal_budget = "many"\n[configs.a]\n',
            "'real_budget' must be int",
        ),
        (
            'seeds = [0]\n[envs."X-v0"]\nreal_budget = 5\n[configs.a]\nseed = 3\n',
            "'seed' is set by the bench",
        ),
        ("seeds = [0\n", "not valid TOML"),
    ],
)
def test_bad_grids(tmp_path: Path, text: str, message: str) -> None:
    with pytest.raises(InputError, match=re.escape(message)):
        load_grid(grid_file(tmp_path, text))


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ("sim_horzion = 50", "[configs.more]: sim_horzion: unknown key; did you mean sim_horizon?"),
        ("sim_eval_episode = 0", "sim_eval_episode: unknown key; did you mean sim_eval_episodes?"),
        ("sim_horizon = -3", "[configs.more]: sim_horizon: expected an integer >= 1, got -3"),
        (
            'sim_eval_lookup = "delta"',
            "[configs.more]: `sim_eval_lookup`: expected one of ['same', 'paper', 'default', "
            "'offpolicy'], got 'delta'",
        ),
        (
            'sim_lookup = "nearest"',
            "sim_lookup: expected one of ['action', 'joint'], got 'nearest'",
        ),
        ('sim_time_limit = "soon"', "sim_time_limit: expected 'artifact', 'none' or a number"),
        (
            "rollout_ratoi = 0.5",
            "[configs.more]: rollout_ratoi: unknown key; did you mean rollout_ratio?",
        ),
        (
            "rollout_ratio = 1.5",
            "[configs.more]: rollout_ratio: expected a share in [0, 1), got 1.5",
        ),
        ('rollout_horizon = "0"', "rollout_horizon: expected H (an integer >= 1)"),
        ("guard_margn = 1", "[configs.more]: guard_margn: unknown key; did you mean guard_margin?"),
        (
            'guard_mode = "on"',
            "guard_mode: expected one of ['off', 'rollback', 'counterfactual', 'twin'], got 'on'",
        ),
    ],
)
def test_sim_keys_are_checked_against_the_options_at_load(tmp_path: Path, line, message) -> None:
    with pytest.raises(InputError, match=re.escape(message)):
        load_grid(grid_file(tmp_path, GRID + MORE + line + "\n"))


def test_every_sim_option_is_a_grid_key(tmp_path: Path) -> None:
    from rehearsal_data.options import options_of
    from rehearsal_data.sim.options import SIM_PRESETS, SimEnvConfig

    default = SIM_PRESETS["default"]
    keys = "".join(
        f"{o.key('sim')} = {_toml(getattr(default, o.name))}\n" for o in options_of(SimEnvConfig)
    )
    flags = load_grid(grid_file(tmp_path, GRID + MORE + keys)).configs["more"]
    assert {k for k in flags if k.startswith("sim_")} == {
        o.key("sim") for o in options_of(SimEnvConfig)
    }
    assert flags["sim_uncertainty_weights"] == "1,1,1"  # a TOML list as the flag takes it


def _toml(value: object) -> str:
    """A TOML value as a grid writes it (None as the flag's ``none``)."""
    return (
        '"none"'
        if value is None
        else json.dumps(list(value) if isinstance(value, tuple) else value)
    )


def test_missing_grid(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no such grid file"):
        load_grid(tmp_path / "nope.toml")


def test_plan_may_take_only_some_configs_and_seeds(tmp_path: Path) -> None:
    grid = load_grid(grid_file(tmp_path))
    planned = [(j.config, j.seed) for j in plan_jobs(grid, configs=["rehearse"], seeds=[2, 0])]
    assert planned == [("rehearse", 0), ("rehearse", 2)]  # still seed-major, grid order
    assert len(plan_jobs(grid, seeds=[1])) == 2 and len(plan_jobs(grid, configs=[])) == 0
    with pytest.raises(
        InputError, match=r"--config sac: the grid has no such config \(it has real, rehearse\)"
    ):
        plan_jobs(grid, configs=["sac"])
    with pytest.raises(InputError, match="--seed 7: the grid has no such seed"):
        plan_jobs(grid, seeds=[7])


def test_plan_may_take_only_some_envs(tmp_path: Path) -> None:
    two = grid_file(tmp_path).read_text() + '[envs."CartPole-v1"]\nreal_budget = 64\n'
    (tmp_path / "two").mkdir()
    grid = load_grid(grid_file(tmp_path / "two", two))
    assert {j.env.env_id for j in plan_jobs(grid)} == {"Pendulum-v1", "CartPole-v1"}
    only = plan_jobs(grid, envs=["CartPole-v1"], seeds=[0])
    assert [(j.env.env_id, j.config) for j in only] == [
        ("CartPole-v1", "real"),
        ("CartPole-v1", "rehearse"),
    ]
    with pytest.raises(InputError, match="--env Hopper-v5: the grid has no such env"):
        plan_jobs(grid, envs=["Hopper-v5"])


@pytest.mark.parametrize(
    "grid", sorted((Path(__file__).resolve().parents[2] / "benchmarks" / "grids").glob("*.toml"))
)
def test_the_shipped_grids_load(grid: Path) -> None:
    loaded = load_grid(grid)
    assert loaded.configs and loaded.seeds


def test_every_run_of_a_sweep_evaluates_for_real_unless_its_config_says_otherwise(
    tmp_path: Path,
) -> None:
    from rehearsal_data.train.presets import config_from_keys
    from rehearsal_data.train.sweep import run_keys

    text = GRID + '[configs.cheap]\nschedule = "real:100,sim:400"\neval_episodes = 1\n'
    jobs = {j.config: j for j in plan_jobs(load_grid(grid_file(tmp_path, text)))}
    for name, episodes in (("rehearse", 10), ("cheap", 1)):
        job = jobs[name]
        config = config_from_keys(
            run_keys(job), env_id=job.env.env_id, sim="sim0", out=str(tmp_path / name),
            real_budget=job.env.real_budget, seed=job.seed,
        )  # fmt: skip
        # With a simulator the trainer would not evaluate for real; the bench asks it to,
        # and those paid-for evaluations pick the kept policy.
        assert config.eval_episodes == episodes
        assert config.eval_budget == 10 * job.env.real_budget
        assert config.best_by() == "real"


def test_a_config_without_algo_is_checked_as_the_algorithm_its_runs_will_train(
    tmp_path,
) -> None:
    # On Pendulum's Box actions a rehearsing config without algo trains SAC (algo
    # "auto"), so SAC's own keys load; PPO would refuse `utd`.
    sac_only = GRID + '[configs.sac]\nschedule = "real:100"\nutd = 2\n'
    assert "sac" in load_grid(grid_file(tmp_path, sac_only)).configs
    # On CartPole's Discrete actions the same config is PPO's, and refused by name.
    discrete = sac_only.replace('[envs."Pendulum-v1"]', '[envs."CartPole-v1"]').replace(
        "plateau = -500", "plateau = 100"
    )
    with pytest.raises(InputError, match=r"\[configs\.sac\]: `utd`: only for off-policy"):
        load_grid(grid_file(tmp_path, discrete))


def test_a_sweep_continues_under_a_grid_that_keeps_its_runs_as_they_ran(tmp_path: Path) -> None:
    sweep = tmp_path / "sweep"
    (sweep / "data" / "Pendulum-v1").mkdir(parents=True)
    (sweep / "runs" / "Pendulum-v1" / "real" / "seed0").mkdir(parents=True)  # a run on disk
    (sweep / "grid.toml").write_text(GRID)

    def check(text: str) -> None:
        check_continues(load_grid(grid_file(tmp_path, text)), sweep)

    check(GRID)
    # More configs and seeds, another report, and a change to a config with no run yet.
    check(
        GRID.replace("seeds = [0, 1, 2]", "seeds = [0, 1, 2, 3]")
        .replace("budgets = [100, 200]", "budgets = [300]")
        .replace("plateau = -500", "plateau = -300")
        .replace("sim_horizon = 20", "sim_horizon = 30")
        + MORE
    )
    run = "Pendulum-v1 real seed 0 has a run here and this grid"
    for text, message in (
        (GRID.replace("seeds = [0, 1, 2]", "seeds = [1, 2]"), f"{run} has no such run"),
        (
            GRID.replace('schedule = "real-only"', 'schedule = "real-only"\nhp = ["gamma=0.9"]'),
            f"{run} would run it with other settings",
        ),
        (
            GRID.replace("real_budget = 300", "real_budget = 400"),
            f"{run} would run it with other settings",
        ),
        (
            GRID.replace("cells = 8", "cells = 9"),
            f"{run} would run it with other settings",
        ),
        (
            GRID.replace("initial_steps = 200", "initial_steps = 300"),
            "the prior data of Pendulum-v1 was collected with other settings",
        ),
    ):
        with pytest.raises(InputError, match=re.escape(message)) as refused:
            check(text)
        assert "holds a sweep of another grid" in str(refused.value)
        assert str(refused.value).endswith(
            "use a new --out, or a grid that keeps its runs as they ran"
        )
    (sweep / "grid.toml").write_text("name = 'other'\n")
    with pytest.raises(InputError, match="differs and does not load"):
        check(GRID)


def test_exported_text_holds_no_path_of_this_machine(tmp_path: Path) -> None:
    sweep = tmp_path / "bench" / "grid-a"
    earlier = "/elsewhere/sweeps/old-grid/runs/Hopper-v5/sac-real/seed0/run/artifacts/0003"
    log = (
        f"$ /opt/venv/bin/python3.11 -m rehearsal_data.train.worker train "
        f'\'{{"out": "{sweep}/runs/Hopper-v5/sac/seed2/run", "sim": "{earlier}"}}\'\n'
        "eval at 0 real steps: return 17.9 ± 0.3\n"
        f"Runs folder: `{sweep}`, prior data in {sweep}/data/Hopper-v5/seed2.\n"
    )
    assert shareable(log, sweep) == (
        "$ python3.11 -m rehearsal_data.train.worker train "
        '\'{"out": "runs/Hopper-v5/sac/seed2/run", '
        '"sim": "runs/Hopper-v5/sac-real/seed0/run/artifacts/0003"}\'\n'
        "eval at 0 real steps: return 17.9 ± 0.3\n"
        "Runs folder: `grid-a`, prior data in data/Hopper-v5/seed2.\n"
    )
