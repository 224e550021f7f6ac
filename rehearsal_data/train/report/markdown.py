"""The report's tables as Markdown, one table per env (see :mod:`rehearsal_data.train.report`)."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable
from typing import Any

import numpy as np

from rehearsal_data.train.report.tables import LATE_SHARE
from rehearsal_data.train.stats import Summary

__all__ = ["late_markdown", "runs_markdown", "table_markdown"]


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
