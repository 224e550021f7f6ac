"""The report's tables and their Markdown, and the whole report."""

from __future__ import annotations

from pathlib import Path

from rehearsal_data.train.bench import load_grid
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
from tests.train.bench_helpers import grid_file
from tests.train.report.helpers import fake_results


def test_budget_table_takes_last_eval_before_each_budget(tmp_path: Path) -> None:
    grid = load_grid(grid_file(tmp_path))
    fake_results(tmp_path)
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
    grid = load_grid(grid_file(tmp_path))
    fake_results(tmp_path)
    report = write_report(grid, tmp_path)
    assert Path(report["plots"][0]).stat().st_size > 1000
    assert "# Sweep tiny" in (tmp_path / "report.md").read_text()
    assert len(report["table"]) == 2 * 3


def test_late_mean_and_per_run_tables_count_finished_runs_only(tmp_path: Path) -> None:
    grid = load_grid(grid_file(tmp_path))
    fake_results(tmp_path)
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
