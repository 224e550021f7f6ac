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

import csv
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from rehearsal_data.train.bench import BenchGrid, _safe, finished_runs
from rehearsal_data.train.stats import Summary, bootstrap_ci, summarize

__all__ = [
    "LATE_SHARE",
    "budget_table",
    "config_colours",
    "late_table",
    "load_results",
    "plot_curves",
    "run_table",
    "write_report",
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


def _curves(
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
    curves = _curves(rows)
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
    curves = _curves(rows)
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
    curves = _curves(rows)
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


def _markdown(
    table: list[dict[str, Any]],
    title: Callable[[str], str],
    head: list[str],
    cells: Callable[[dict[str, Any]], list[str]],
) -> str:
    """One Markdown table per env: ``title(env)``, then ``head`` and ``cells(row)`` per row.

    Columns whose every row says "–" for a missing plateau or velocity are dropped.
    """
    out: list[str] = []
    by_env: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for row in table:
        by_env[row["env"]].append(row)
    for env, rows in by_env.items():
        body = [cells(r) for r in rows]
        keep = [
            i
            for i, h in enumerate(head)
            if h not in _OPTIONAL or any(line[i] is not None for line in body)
        ]
        out += [f"### {title(env)}", "", "| " + " | ".join(head[i] for i in keep) + " |"]
        out.append("|" + " --- |" * len(keep))
        for line in body:
            out.append("| " + " | ".join(line[i] or "–" for i in keep) + " |")
        out.append("")
    return "\n".join(out)


#: Columns left out of a table when no row has them (no plateau set, no velocity in info).
_OPTIONAL = (
    "share above plateau",
    "mean fwd velocity",
    "fwd velocity at the end",
    "kept policy (by, at)",  # runs from before RUN_DIR/best
)


def _share(s: Summary) -> str | None:
    if s.share_above is None:
        return None
    return "–" if s.n == 0 else f"{s.share_above:.0%}"


def _num(x: float | None, spec: str = ".0f") -> str:
    return "–" if x is None or np.isnan(x) else format(x, spec)


def _cell(s: Summary) -> tuple[str, str]:
    if s.n == 0:
        return "–", "–"
    return (
        f"{_num(s.mean)} [{_num(s.mean_low)}, {_num(s.mean_high)}]",
        f"{_num(s.iqm)} [{_num(s.iqm_low)}, {_num(s.iqm_high)}]",
    )


def table_markdown(table: list[dict[str, Any]]) -> str:
    """The budget table as Markdown (one table per env)."""
    head = ["config", "real steps", "seeds", "mean [95% CI]", "IQM [95% CI]", "per seed"]

    def cells(r: dict[str, Any]) -> list[str]:
        s: Summary = r["summary"]
        vel = None if r["velocity"] is None else f"{r['velocity']:.2f}"
        per_seed = ", ".join(f"{v:.0f}" for v in r["values"])
        return [r["config"], f"{r['budget']:,}", str(s.n), *_cell(s), per_seed, _share(s), vel]

    return _markdown(table, str, [*head, "share above plateau", "mean fwd velocity"], cells)


def late_markdown(table: list[dict[str, Any]]) -> str:
    """The late-mean table as Markdown (one table per env)."""
    head = ["config", "finished seeds", "mean [95% CI]", "IQM [95% CI]", "per seed"]

    def cells(r: dict[str, Any]) -> list[str]:
        s: Summary = r["summary"]
        per_seed = ", ".join(f"{v:.0f}" for v in r["values"])
        return [r["config"], str(s.n), *_cell(s), per_seed, _share(s)]

    def title(env: str) -> str:
        return f"{env}: late mean (evaluations in the last {LATE_SHARE:.0%} of the budget)"

    return _markdown(table, title, [*head, "share above plateau"], cells)


def runs_markdown(table: list[dict[str, Any]]) -> str:
    """The per-run table as Markdown (one table per env)."""
    envs = list(dict.fromkeys(r["env"] for r in table))
    if len(envs) > 1:  # each env has its own budgets, so its own header
        return "\n".join(runs_markdown([r for r in table if r["env"] == e]) for e in envs)
    if not table:
        return ""
    budgets = " / ".join(f"{b:,}" for b in table[0]["budgets"])
    head = ["config", "seed", f"return at {budgets} real steps", "late mean", "best evaluation"]
    # The policy the run kept in best/: its real return when kept (picked by, at real steps).
    head.append("kept policy (by, at)")

    def cells(r: dict[str, Any]) -> list[str]:
        returns = " / ".join(_num(v) for v in r["returns"])
        vel = None if r["velocity"] is None else f"{r['velocity']:.2f}"
        wall = None if r["wall_seconds"] is None else f"{r['wall_seconds'] / 60:.0f} min"
        kept = r.get("kept")
        kept_cell = None if kept is None else f"{kept[0]:.0f} ({kept[1]}, {kept[2]:,})"
        return [
            r["config"],
            str(r["seed"]),
            returns,
            _num(r["late_mean"]),
            _num(r["best"]),
            kept_cell,
            vel,
            wall,
        ]

    def title(env: str) -> str:
        return f"{env}: every finished run"

    return _markdown(table, title, [*head, "fwd velocity at the end", "wall time"], cells)


def config_colours(n: int) -> list[tuple[float, float, float]]:
    """A colour per config: tab10's for up to 10, tab20's for up to 20, then they repeat."""
    from matplotlib import colormaps

    cmap = colormaps["tab10" if n <= 10 else "tab20"]  # lists of cmap.N colours
    rgb = [cmap(i) for i in range(cmap.N)]
    return [(float(r), float(g), float(b)) for r, g, b, _ in (rgb[i % len(rgb)] for i in range(n))]


def plot_curves(
    grid: BenchGrid,
    rows: list[dict[str, Any]],
    folder: Path,
    finished: set[tuple[str, str, int]] | None = None,
) -> list[Path]:
    """One PNG per env: return against real steps, mean over seeds with a 95% CI band.

    Args:
        grid: the sweep's grid.
        rows: :func:`load_results` rows.
        folder: where the PNGs go.
        finished: the (env, config, seed) runs that spent their whole budget; a legend
            entry counts the others apart ("3 seeds, 1 unfinished"). Default: all finished.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curves = _curves(rows)
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    many = len(grid.configs) > 10
    colours = config_colours(len(grid.configs))
    band_alpha = 0.2 if len(grid.configs) <= 4 else 0.08  # many bands: fade them
    for env in grid.envs:
        fig, ax = plt.subplots(figsize=(9 if many else 7, 4.2))
        xs = np.linspace(0, env.real_budget, 41)
        for n, config in enumerate(grid.configs):
            keys = [(env.env_id, config, s) for s in grid.seeds_of(config)]
            keys = [k for k in keys if k in curves]
            if not keys:
                continue
            seeds = [curves[k] for k in keys]
            unfinished = 0 if finished is None else sum(k not in finished for k in keys)
            # Each seed's curve as a step function: its last evaluation at or before x.
            grid_vals = np.full((len(seeds), xs.size), np.nan)
            for i, pts in enumerate(seeds):
                steps = np.array([p[0] for p in pts])
                vals = np.array([p[1] for p in pts])
                idx = np.searchsorted(steps, xs, side="right") - 1
                ok = (idx >= 0) & (xs <= steps[-1])
                grid_vals[i, ok] = vals[idx[ok]]
            means, lows, highs = [], [], []
            for col in grid_vals.T:  # no seed has reached the x past the last evaluation
                col = col[np.isfinite(col)]
                means.append(float(col.mean()) if col.size else np.nan)
                lo, hi = bootstrap_ci(col, resamples=2000)
                lows.append(lo)
                highs.append(hi)
            colour = colours[n]
            label = f"{config} ({len(seeds)} seeds" + (
                f", {unfinished} unfinished)" if unfinished else ")"
            )
            ax.plot(xs, means, color=colour, label=label)
            ax.fill_between(xs, lows, highs, color=colour, alpha=band_alpha, linewidth=0)
        if env.plateau is not None:
            ax.axhline(
                env.plateau,
                color="grey",
                linestyle="--",
                linewidth=1,
                label=f"plateau {env.plateau:g}",
            )
        ax.set_xlabel("real steps")
        ax.set_ylabel("evaluation return (deterministic)")
        ax.set_title(f"{grid.name}: {env.env_id}")
        if many:  # beside the axes, not over the curves
            ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
        else:
            ax.legend(fontsize=8)
        fig.tight_layout()
        path = folder / f"{_safe(env.env_id)}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written


def write_report(grid: BenchGrid, sweep: Path) -> dict[str, Any]:
    """Write ``report.md`` and ``plots/`` in the sweep folder; return the table as JSON-ready dicts."""
    rows = load_results(sweep)
    finished = {
        (r["env"], r["config"], r["seed"]): r
        for _, r in finished_runs(grid, sweep)
        if r["real_steps"] != ""
    }
    final_steps = {key: int(r["real_steps"]) for key, r in finished.items()}
    curves = _curves(rows)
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
