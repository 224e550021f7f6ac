"""The report's tables: returns at fixed real budgets, late means and every run, with CIs
(see :mod:`rehearsal_data.train.report`)."""

from __future__ import annotations

import csv
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from rehearsal_data.train.bench import BenchGrid
from rehearsal_data.train.stats import summarize

__all__ = [
    "LATE_SHARE",
    "Point",
    "budget_table",
    "late_table",
    "load_results",
    "run_curves",
    "run_table",
]

#: The late mean averages the evaluations made in the last 30% of a run's real budget.
LATE_SHARE = 0.3

#: One evaluation of a run: (real steps, eval return, eval velocity or None).
Point = tuple[int, float, float | None]


def load_results(sweep: Path) -> list[dict[str, Any]]:
    """The rows of ``results.csv`` with numbers parsed."""
    path = sweep / "results.csv"
    if not path.is_file():
        return []
    rows = []
    with open(path, newline="") as fh:
        for r in csv.DictReader(fh):
            rows.append(
                {
                    "env": r["env"],
                    "config": r["config"],
                    "seed": int(r["seed"]),
                    "real_steps": int(float(r["real_steps"])),
                    "sim_steps": int(float(r["sim_steps"] or 0)),
                    "eval_return": float(r["eval_return"]),
                    "eval_velocity": float(r["eval_velocity"]) if r.get("eval_velocity") else None,
                }
            )
    return rows


def run_curves(
    rows: list[dict[str, Any]],
) -> dict[tuple[str, str, int], list[Point]]:
    curves: dict[tuple[str, str, int], list[Point]] = defaultdict(list)
    for r in rows:
        curves[(r["env"], r["config"], r["seed"])].append(
            (r["real_steps"], r["eval_return"], r["eval_velocity"])
        )
    for points in curves.values():
        points.sort()
    return curves


def _budgets(grid: BenchGrid, env: Any) -> list[int]:
    """The grid's budgets within ``env``'s real budget, and the real budget itself."""
    return sorted({b for b in grid.budgets if b <= env.real_budget} | {env.real_budget})


def _last_at(points: list[Point], budget: int) -> Point | None:
    """A run's last evaluation at or before ``budget`` real steps (None before its first)."""
    return next((p for p in reversed(points) if p[0] <= budget), None)


def _reached(runs: dict[tuple[str, str, int], int], key: tuple[str, str, int], budget: int) -> bool:
    return runs.get(key, 0) >= budget


def budget_table(
    grid: BenchGrid,
    rows: list[dict[str, Any]],
    final_steps: dict[tuple[str, str, int], int] | None = None,
) -> list[dict[str, Any]]:
    """One row per (env, config, budget): the across-seed summary of the return there.

    Args:
        grid: the sweep's grid (envs, configs, budgets, plateaus).
        rows: :func:`load_results` rows.
        final_steps: real steps each run has spent (a run counts at B only once it has
            spent B); default: the largest evaluated real step of each run.
    """
    curves = run_curves(rows)
    reached = final_steps or {k: pts[-1][0] for k, pts in curves.items()}
    table = []
    for env in grid.envs:
        for config in grid.configs:
            for budget in _budgets(grid, env):
                values, velocities = [], []
                for seed in grid.seeds_of(config):
                    key = (env.env_id, config, seed)
                    if key not in curves or not _reached(reached, key, budget):
                        continue
                    point = _last_at(curves[key], budget)
                    if point is None:
                        continue
                    values.append(point[1])
                    if point[2] is not None:
                        velocities.append(point[2])
                s = summarize(values, threshold=env.plateau)
                table.append(
                    {
                        "env": env.env_id,
                        "config": config,
                        "budget": budget,
                        "summary": s,
                        "velocity": float(np.mean(velocities)) if velocities else None,
                        "values": values,
                    }
                )
    return table


def _late(points: list[Point], budget: int) -> list[float]:
    start = (1.0 - LATE_SHARE) * budget
    return [p[1] for p in points if p[0] >= start and p[0] > 0]


def late_table(
    grid: BenchGrid,
    rows: list[dict[str, Any]],
    final_steps: dict[tuple[str, str, int], int] | None = None,
) -> list[dict[str, Any]]:
    """One row per (env, config): the across-seed summary of finished runs' late means.

    Args:
        grid: the sweep's grid.
        rows: :func:`load_results` rows.
        final_steps: real steps each run has spent (only runs that spent the whole
            budget count); default: the largest evaluated real step of each run.
    """
    curves = run_curves(rows)
    reached = final_steps if final_steps is not None else {k: p[-1][0] for k, p in curves.items()}
    table = []
    for env in grid.envs:
        for config in grid.configs:
            values = []
            for seed in grid.seeds_of(config):
                key = (env.env_id, config, seed)
                if key in curves and _reached(reached, key, env.real_budget):
                    late = _late(curves[key], env.real_budget)
                    if late:
                        values.append(float(np.mean(late)))
            table.append(
                {
                    "env": env.env_id,
                    "config": config,
                    "summary": summarize(values, threshold=env.plateau),
                    "values": values,
                }
            )
    return table


def run_table(
    grid: BenchGrid,
    rows: list[dict[str, Any]],
    runs: dict[tuple[str, str, int], dict[str, Any]],
) -> list[dict[str, Any]]:
    """One row per finished run: its return at each budget, late mean, best, kept, wall time.

    Args:
        grid: the sweep's grid.
        rows: :func:`load_results` rows.
        runs: ``runs.csv`` rows of finished runs by (env, config, seed).
    """
    curves = run_curves(rows)
    table = []
    for env in grid.envs:
        budgets = _budgets(grid, env)
        for config in grid.configs:
            for seed in grid.seeds_of(config):
                key = (env.env_id, config, seed)
                if key not in runs or key not in curves:
                    continue
                points = curves[key]
                at = [None if (p := _last_at(points, b)) is None else p[1] for b in budgets]
                late = _late(points, env.real_budget)
                evaluated = [p[1] for p in points if p[0] > 0]
                wall = runs[key].get("wall_seconds")
                kept = runs[key].get("best_return")
                table.append(
                    {
                        "env": env.env_id,
                        "config": config,
                        "seed": seed,
                        "budgets": budgets,
                        "returns": at,
                        "late_mean": float(np.mean(late)) if late else None,
                        "best": max(evaluated) if evaluated else None,
                        "velocity": points[-1][2],
                        "wall_seconds": float(wall) if wall not in (None, "") else None,
                        "kept": None
                        if kept in (None, "")
                        else (
                            float(kept),
                            runs[key].get("best_by", ""),
                            int(float(runs[key].get("best_real_steps") or 0)),
                        ),
                    }
                )
    return table
