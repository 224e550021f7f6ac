"""The report of a sweep: returns at fixed real budgets, with CIs, and learning curves.

The figure for a run at budget B is its last evaluation made at or before B real steps
(runs evaluate after each cycle, so this is what a user stopping at B would have). A run
that has not reached B yet contributes nothing to B's row, and the table says how many
seeds each cell holds.

One evaluation is a noisy figure of a run that may fall off a plateau and climb back, so
the report also gives each finished run's **late mean**, the average of its evaluations
over the last :data:`LATE_SHARE` of the budget, summarized over seeds the same way, and a
table of every run.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rehearsal_data.train.bench import BenchGrid
from rehearsal_data.train.report.markdown import late_markdown, runs_markdown, table_markdown
from rehearsal_data.train.report.plots import config_colours, plot_curves
from rehearsal_data.train.report.tables import (
    LATE_SHARE,
    budget_table,
    late_table,
    load_results,
    run_curves,
    run_table,
)
from rehearsal_data.train.results import finished_runs

__all__ = [
    "LATE_SHARE",
    "budget_table",
    "config_colours",
    "late_markdown",
    "late_table",
    "load_results",
    "plot_curves",
    "run_table",
    "runs_markdown",
    "table_markdown",
    "write_report",
]


def write_report(grid: BenchGrid, sweep: Path) -> dict[str, Any]:
    """Write ``report.md`` and ``plots/`` in the sweep folder; return the table as JSON-ready dicts."""
    rows = load_results(sweep)
    finished = {
        (r["env"], r["config"], r["seed"]): r
        for _, r in finished_runs(grid, sweep)
        if r["real_steps"] != ""
    }
    final_steps = {key: int(r["real_steps"]) for key, r in finished.items()}
    curves = run_curves(rows)
    for key, pts in curves.items():
        final_steps.setdefault(key, pts[-1][0])
    table = budget_table(grid, rows, final_steps)
    plots = plot_curves(grid, rows, sweep / "plots", set(finished)) if rows else []
    late = late_table(grid, rows, {k: final_steps[k] for k in finished})
    per_run = run_table(grid, rows, finished)
    md = [f"# Sweep {grid.name}", "", f"Runs folder: `{sweep}`.", "", table_markdown(table)]
    md += [f"![{p.stem}](plots/{p.name})" for p in plots]
    md += ["", late_markdown(late), runs_markdown(per_run)]
    (sweep / "report.md").write_text("\n".join(md) + "\n")
    return {
        "table": [
            {
                "env": r["env"],
                "config": r["config"],
                "budget": r["budget"],
                **r["summary"].to_dict(),
                "velocity": r["velocity"],
                "values": r["values"],
            }
            for r in table
        ],
        "late": [
            {
                "env": r["env"],
                "config": r["config"],
                **r["summary"].to_dict(),
                "values": r["values"],
            }
            for r in late
        ],
        "per_run": per_run,
        "plots": [str(p) for p in plots],
        "report": str(sweep / "report.md"),
    }
