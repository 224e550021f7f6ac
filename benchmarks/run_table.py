"""Returns at fixed real budgets across seeds, for run folders from anywhere.

``rehearsal bench``'s report covers the runs of one sweep. This makes the same table
(the last real evaluation at or before each budget, the late mean over the last 30% of
the largest budget, mean and 95% bootstrap CI across seeds: the report's rules and
``rehearsal_data.train.stats.summarize``) for labelled groups of run folders, e.g. a
sweep's runs beside ``rollout_sources.py``'s.

Run::

    .venv/bin/python benchmarks/run_table.py --budgets 5000,10000,20000 \\
        --runs "real-only SAC=bench/box-utd/runs/Reacher-v5/sac-real/seed*/run" \\
        --runs "oracle=bench/oracle/Reacher-v5/sac-rehearse-oracle/seed*/run"
"""

from __future__ import annotations

import argparse
import glob
from pathlib import Path

from rehearsal_data.train.report.tables import LATE_SHARE
from rehearsal_data.train.run import RunFolder
from rehearsal_data.train.stats import summarize


def curve(run: Path) -> list[tuple[int, float]]:
    """A run's real evaluations: ``(real_steps, mean return)`` in order."""
    rows = RunFolder(run).read_metrics()
    return [
        (int(r["real_steps"]), float(r["eval_return"]))
        for r in rows
        if r["kind"] == "eval" and r["eval_return"]
    ]


def at(points: list[tuple[int, float]], budget: int) -> float | None:
    """The last evaluation at or before ``budget`` real steps."""
    before = [v for s, v in points if s <= budget]
    return before[-1] if before else None


def cell(values: list[float]) -> str:
    if not values:
        return "–"
    s = summarize(values)
    return f"{s.mean:.1f} [{s.mean_low:.1f}, {s.mean_high:.1f}]"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--budgets", required=True, help="comma-separated real steps")
    parser.add_argument(
        "--runs", action="append", required=True, help="LABEL=GLOB of run folders (repeat)"
    )
    args = parser.parse_args()
    budgets = [int(b) for b in args.budgets.split(",")]
    last = max(budgets)
    print("| runs | seeds | " + " | ".join(f"{b}" for b in budgets) + " | late mean | finals |")
    print("| --- " * (len(budgets) + 4) + "|")
    for spec in args.runs:
        label, _, pattern = spec.partition("=")
        runs = sorted(Path(p) for p in glob.glob(pattern))
        curves = [c for c in (curve(r) for r in runs) if c and c[-1][0] >= last]
        columns = [[v for c in curves if (v := at(c, b)) is not None] for b in budgets]
        late = [
            sum(v for s, v in c if s >= (1 - LATE_SHARE) * last and s > 0)
            / max(1, sum(1 for s, _ in c if s >= (1 - LATE_SHARE) * last and s > 0))
            for c in curves
        ]
        finals = ", ".join(f"{v:.1f}" for v in columns[-1])
        print(
            f"| {label} | {len(curves)} | "
            + " | ".join(cell(col) for col in columns)
            + f" | {cell(late)} | {finals} |"
        )


if __name__ == "__main__":
    main()
