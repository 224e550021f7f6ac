from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import pytest

from rehearsal_data.errors import InputError
from rehearsal_data.train.bench import load_grid, plan_jobs
from rehearsal_data.train.presets import config_from_keys
from rehearsal_data.train.report import (
    budget_table,
    late_markdown,
    late_table,
    load_results,
    run_table,
    runs_markdown,
    table_markdown,
    write_report,
)

GRID = """
name = "tiny"
seeds = [0, 1, 2]
budgets = [100, 200]

[envs."Pendulum-v1"]
real_budget = 300
initial_steps = 200
plateau = -500

[compile]
cells = 8

[configs.real]
schedule = "real-only"

[configs.rehearse]
schedule = "real:100,sim:400"
sim_horizon = 20
bc_init = true
"""


MORE = '[configs.more]\nschedule = "real:100,sim:400"\n'


def _grid(tmp_path: Path, text: str = GRID) -> Path:
    path = tmp_path / "grid.toml"
    path.write_text(text)
    return path


def test_a_config_may_set_its_own_compile_flags(tmp_path: Path) -> None:
    text = (
        GRID
        + '[configs.coarse]\nschedule = "real:100,sim:400"\n[configs.coarse.compile]\ncells = 2\ndiscretizer = "grid"\n'
    )
    jobs = {j.config: j for j in plan_jobs(load_grid(_grid(tmp_path, text)))}
    assert jobs["rehearse"].compile == {"cells": 8}
    assert jobs["coarse"].compile == {"cells": 2, "discretizer": "grid"}
    assert "compile" not in jobs["coarse"].flags  # not a `rehearsal train` flag
    bad = GRID + '[configs.coarse]\ncompile = "grid"\n'
    with pytest.raises(InputError, match="'compile' must be a table"):
        load_grid(_grid(tmp_path, bad))


def test_a_side_config_may_run_at_fewer_of_the_grid_seeds(tmp_path: Path) -> None:
    grid = load_grid(
        _grid(tmp_path, GRID.replace("sim_horizon = 20\n", "sim_horizon = 20\nseeds = [0, 2]\n"))
    )
    assert grid.seeds_of("rehearse") == (0, 2) and grid.seeds_of("real") == (0, 1, 2)
    planned = [(j.config, j.seed) for j in plan_jobs(grid)]
    assert planned == [("real", 0), ("rehearse", 0), ("real", 1), ("real", 2), ("rehearse", 2)]
    assert all("seeds" not in j.flags for j in plan_jobs(grid))  # not a `rehearsal train` flag
    # The report leaves out the seed the config does not run, even if results exist for it.
    _fake_results(tmp_path)
    by = {(r["config"], r["budget"]): r for r in budget_table(grid, load_results(tmp_path))}
    assert by[("rehearse", 100)]["values"] == [-700.0, -698.0]
    for bad in ("[3]", "[]", '"all"', "[true]"):
        text = GRID.replace("sim_horizon = 20\n", f"sim_horizon = 20\nseeds = {bad}\n")
        with pytest.raises(InputError, match=r"\[configs.rehearse\]: 'seeds' must be"):
            load_grid(_grid(tmp_path, text))


def test_load_and_plan(tmp_path: Path) -> None:
    grid = load_grid(_grid(tmp_path))
    assert grid.name == "tiny" and grid.seeds == (0, 1, 2)
    assert grid.envs[0].real_budget == 300 and grid.envs[0].plateau == -500
    jobs = plan_jobs(grid)
    assert len(jobs) == 6
    # Seed-major: both configs at seed 0 come first.
    assert [(j.config, j.seed) for j in jobs[:2]] == [("real", 0), ("rehearse", 0)]
    assert jobs[0].real_only and not jobs[1].real_only
    assert jobs[1].folder(tmp_path) == tmp_path / "runs" / "Pendulum-v1" / "rehearse" / "seed0"


def test_config_keys_map_one_to_one_onto_the_trainer_config() -> None:
    keys = {
        "sim_horizon": 20,
        "sim_eval_episodes": 3,  # the trainer's own field, not a simulator option
        "rollout_ratio": 0.25,
        "bc_init": True,
        "normalize": False,
        "refit_growth": 2,
        "hp": ["n_steps=64", "learning_rate=lin_3e-4"],
        "preset": "zoo-ppo-hopper",
    }
    cfg = config_from_keys(keys, env_id="Pendulum-v1", out="run", seed=3)
    assert cfg.sim_options.horizon == 20 and cfg.sim_eval_episodes == 3
    assert cfg.rollouts.ratio == 0.25
    assert cfg.bc_init is True and cfg.normalize is False
    assert cfg.refit_growth == 2.0 and isinstance(cfg.refit_growth, float)
    # hp lies over the preset's hyperparameters, as --hp does.
    assert cfg.hyperparams["n_steps"] == 64 and cfg.hyperparams["batch_size"] == 32
    assert cfg.hyperparams["learning_rate"] == "lin_3e-4"
    assert (cfg.preset, cfg.env_id, cfg.out, cfg.seed) == (
        "zoo-ppo-hopper",
        "Pendulum-v1",
        "run",
        3,
    )


def test_an_unknown_config_key_is_refused_by_name() -> None:
    with pytest.raises(InputError, match=re.escape("unknown training options ['evall_every']")):
        config_from_keys({"evall_every": 5}, env_id="Pendulum-v1", out="run")
    with pytest.raises(
        InputError, match=re.escape("sim_options.horzion: unknown option; did you mean horizon")
    ):
        config_from_keys({"sim_horzion": 5}, env_id="Pendulum-v1", out="run")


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
        load_grid(_grid(tmp_path, text))


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ("sim_horzion = 50", "[configs.more]: sim_horzion: unknown key; did you mean sim_horizon?"),
        ("sim_eval_episode = 0", "sim_eval_episode: unknown key; did you mean sim_eval_episodes?"),
        ("sim_horizon = -3", "[configs.more]: sim_horizon: expected an integer >= 1, got -3"),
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
    ],
)
def test_sim_keys_are_checked_against_the_options_at_load(tmp_path: Path, line, message) -> None:
    with pytest.raises(InputError, match=re.escape(message)):
        load_grid(_grid(tmp_path, GRID + MORE + line + "\n"))


def test_every_sim_option_is_a_grid_key(tmp_path: Path) -> None:
    from rehearsal_data.options import options_of
    from rehearsal_data.sim.options import SIM_PRESETS, SimEnvConfig

    default = SIM_PRESETS["default"]
    keys = "".join(
        f"{o.key('sim')} = {_toml(getattr(default, o.name))}\n" for o in options_of(SimEnvConfig)
    )
    flags = load_grid(_grid(tmp_path, GRID + MORE + keys)).configs["more"]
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


def _fake_results(sweep: Path) -> None:
    rows = []
    for config, base in (("real", -1200.0), ("rehearse", -800.0)):
        for seed in range(3):
            for step in (100, 200, 300):
                if config == "rehearse" and seed == 2 and step == 300:
                    continue  # a run that has not finished
                rows.append(
                    {
                        "env": "Pendulum-v1",
                        "config": config,
                        "seed": seed,
                        "phase": step // 100,
                        "real_steps": step,
                        "sim_steps": 4 * step,
                        "eval_return": base + step + seed,
                        "eval_std": 1.0,
                        "eval_velocity": "",
                        "wall_seconds": 1.0,
                    }
                )
    with open(sweep / "results.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def test_budget_table_takes_last_eval_before_each_budget(tmp_path: Path) -> None:
    grid = load_grid(_grid(tmp_path))
    _fake_results(tmp_path)
    table = budget_table(grid, load_results(tmp_path))
    by = {(r["config"], r["budget"]): r for r in table}
    assert by[("real", 100)]["values"] == [-1100.0, -1099.0, -1098.0]
    # The unfinished seed is left out of the 300 row, not counted as its 200 value.
    assert by[("rehearse", 300)]["values"] == [-500.0, -499.0]
    assert by[("rehearse", 300)]["summary"].n == 2
    assert by[("rehearse", 300)]["summary"].share_above == 0.5  # -499 > -500, -500 is not
    assert by[("real", 200)]["summary"].share_above == 0.0
    md = table_markdown(table)
    assert "| rehearse | 300 | 2 |" in md and "share above plateau" in md


def test_write_report_makes_markdown_and_plots(tmp_path: Path) -> None:
    grid = load_grid(_grid(tmp_path))
    _fake_results(tmp_path)
    report = write_report(grid, tmp_path)
    assert Path(report["plots"][0]).stat().st_size > 1000
    assert "# Sweep tiny" in (tmp_path / "report.md").read_text()
    assert len(report["table"]) == 2 * 3


def test_late_mean_and_per_run_tables_count_finished_runs_only(tmp_path: Path) -> None:
    grid = load_grid(_grid(tmp_path))
    _fake_results(tmp_path)
    rows = load_results(tmp_path)
    finished = {
        ("Pendulum-v1", c, s): {"wall_seconds": "120.0"}
        for c in ("real", "rehearse")
        for s in range(3)
        if (c, s) != ("rehearse", 2)
    }
    steps = {k: 300 for k in finished}
    late = {r["config"]: r for r in late_table(grid, rows, steps)}
    # The last 30% of a 300-step budget holds only the evaluation at 300.
    assert late["real"]["values"] == [-900.0, -899.0, -898.0]
    assert late["rehearse"]["values"] == [-500.0, -499.0]
    assert late["rehearse"]["summary"].share_above == 0.5
    assert late_table(grid, rows, {})[0]["values"] == []  # nothing finished, nothing counted
    per_run = run_table(grid, rows, finished)
    assert [(r["config"], r["seed"]) for r in per_run] == [(c, s) for (_, c, s) in finished]
    first = per_run[0]
    assert first["budgets"] == [100, 200, 300]
    assert first["returns"] == [-1100.0, -1000.0, -900.0]
    assert first["best"] == -900.0 and first["late_mean"] == -900.0
    md = runs_markdown(per_run)
    # No run reported a velocity (not a locomotion env), so that column is left out.
    assert "| real | 0 | -1100 / -1000 / -900 | -900 | -900 | 2 min |" in md
    assert "velocity" not in md and "kept policy" not in md  # nor a kept policy (older runs)
    finished[("Pendulum-v1", "real", 0)].update(
        best_return="-950.5", best_by="sim", best_real_steps="200"
    )
    kept = runs_markdown(run_table(grid, rows, finished))
    assert "| real | 0 | -1100 / -1000 / -900 | -900 | -900 | -950 (sim, 200) | 2 min |" in kept
    late_md = late_markdown(list(late.values()))
    assert "| rehearse | 2 | -500 [-500, -499] |" in late_md and "last 30% of the budget" in late_md


def test_plan_may_take_only_some_configs_and_seeds(tmp_path: Path) -> None:
    grid = load_grid(_grid(tmp_path))
    planned = [(j.config, j.seed) for j in plan_jobs(grid, configs=["rehearse"], seeds=[2, 0])]
    assert planned == [("rehearse", 0), ("rehearse", 2)]  # still seed-major, grid order
    assert len(plan_jobs(grid, seeds=[1])) == 2 and len(plan_jobs(grid, configs=[])) == 0
    with pytest.raises(
        InputError, match=r"--config sac: the grid has no such config \(it has real, rehearse\)"
    ):
        plan_jobs(grid, configs=["sac"])
    with pytest.raises(InputError, match="--seed 7: the grid has no such seed"):
        plan_jobs(grid, seeds=[7])


def test_a_grid_of_many_configs_gets_a_colour_each() -> None:
    from rehearsal_data.train.report import config_colours

    for n in (1, 10, 11, 20):
        assert len(set(config_colours(n))) == n  # the hopper-defences grid has 14
    assert len(config_colours(25)) == 25  # beyond 20 they repeat rather than fail


def test_plot_legend_counts_unfinished_seeds_apart(tmp_path: Path, monkeypatch) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rehearsal_data.train.report import plot_curves

    grid = load_grid(_grid(tmp_path))
    _fake_results(tmp_path)
    figures, close = [], plt.close
    monkeypatch.setattr(plt, "close", figures.append)  # keep the figure to read its legend
    finished = {("Pendulum-v1", c, s) for c in ("real", "rehearse") for s in range(3)}
    finished.discard(("Pendulum-v1", "rehearse", 2))
    plot_curves(grid, load_results(tmp_path), tmp_path / "plots", finished)
    labels = figures[-1].axes[0].get_legend_handles_labels()[1]
    assert "real (3 seeds)" in labels and "rehearse (3 seeds, 1 unfinished)" in labels
    plot_curves(grid, load_results(tmp_path), tmp_path / "plots")  # no set: all finished
    assert "rehearse (3 seeds)" in figures[-1].axes[0].get_legend_handles_labels()[1]
    for fig in figures:
        close(fig)


@pytest.mark.parametrize(
    "grid", sorted((Path(__file__).resolve().parents[2] / "benchmarks" / "grids").glob("*.toml"))
)
def test_the_shipped_grids_load(grid: Path) -> None:
    loaded = load_grid(grid)
    assert loaded.configs and loaded.seeds
