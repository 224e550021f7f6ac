"""How far the simulated evaluation can be trusted, measured on exported runs (no training).

Every exported run evaluated each policy it checkpointed twice: on the real env
(``eval_return``) and in its simulator (``sim_eval_return``), both in ``metrics.csv``.
So, per run, one can see whether the simulated return ranks the run's policies as the
real return does, and what choosing by it (``--keep-best sim``; what ``auto`` picks in a
run that does not evaluate for real, a rehearsing run's default) would have cost:

- ``spearman``: Spearman's rank correlation between the simulated and the real returns
  of the run's evaluated policies (runs with fewer than 3 evaluations, or a constant
  return, have none);
- ``kept``: the real return of the policy the simulator picks (the first evaluation
  with the highest simulated return, as ``--keep-best sim`` keeps it);
- ``best``: the best real return of any evaluation of the run (an oracle's pick, which
  spends real trials on every candidate);
- ``share``: ``(kept - worst) / (best - worst)`` over the run's real returns: 1 when the
  simulator picks the best policy, 0 when it picks the worst.

Per env, the table gives the number of runs and evaluations, the median and the
interquartile range of the runs' correlations, the mean ``kept`` and ``best`` returns,
the median share, and in how many runs the kept policy's real return is within
``--tolerance`` (as a fraction of the run's real range) of the best.

Usage::

    python benchmarks/sim_eval_trust.py                       # every folder in benchmarks/results
    python benchmarks/sim_eval_trust.py --by config             # per env, grid and config
    python benchmarks/sim_eval_trust.py benchmarks/results/cheap-envs --json
"""

from __future__ import annotations

import argparse
import json
import math
from collections import defaultdict
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

from rehearsal_data.train.run import RunFolder

__all__ = ["RunTrust", "env_table", "run_trust", "runs_of"]

RESULTS = Path(__file__).parent / "results"


@dataclass(frozen=True)
class RunTrust:
    """What one run's evaluations say of the simulated evaluation."""

    grid: str
    env: str
    config: str
    seed: str
    evaluations: int
    spearman: float | None
    kept: float
    best: float
    worst: float

    @property
    def share(self) -> float | None:
        span = self.best - self.worst
        return (self.kept - self.worst) / span if span > 0 else None


def runs_of(folders: list[Path]) -> list[tuple[str, str, str, str, Path]]:
    """``(grid, env, config, seed, run folder)`` of every exported run under ``folders``
    (laid out as ``GRID/runs/ENV/CONFIG/seedN/run``). A run exported by two grids (a
    grid may start from copies of another's finished runs: the same ``metrics.csv``) is
    counted once, under the first."""
    found = []
    seen: set[str] = set()
    for folder in folders:
        for metrics in sorted(folder.glob("runs/*/*/seed*/run/metrics.csv")):
            text = metrics.read_text()
            if text in seen:
                continue
            seen.add(text)
            run = metrics.parent
            seed_dir = run.parent
            found.append(
                (folder.name, seed_dir.parent.parent.name, seed_dir.parent.name, seed_dir.name, run)
            )
    return found


def run_trust(grid: str, env: str, config: str, seed: str, run: Path) -> RunTrust | None:
    """The run's figures; None when it has no evaluation with both returns."""
    rows = [
        r
        for r in RunFolder(run).read_metrics()
        if r["kind"] == "eval" and r.get("eval_return") and r.get("sim_eval_return")
    ]
    if not rows:
        return None
    real = np.array([float(r["eval_return"]) for r in rows])
    sim = np.array([float(r["sim_eval_return"]) for r in rows])
    rho = None
    if len(rows) >= 3 and real.std() > 0 and sim.std() > 0:
        rho = float(spearmanr(sim, real).statistic)
    kept = float(real[int(np.argmax(sim))])  # argmax: the first of equal maxima
    return RunTrust(
        grid, env, config, seed, len(rows), rho, kept, float(real.max()), float(real.min())
    )


def env_table(trusts: list[RunTrust], tolerance: float, by: str = "env") -> list[dict[str, object]]:
    """One row per env (over all grids and configs that evaluated in a simulator), or,
    ``by="config"``, per env, grid and config."""
    by_env: dict[str, list[RunTrust]] = defaultdict(list)
    for t in trusts:
        by_env[t.env if by == "env" else f"{t.env} {t.grid}/{t.config}"].append(t)
    table = []
    for env, runs in sorted(by_env.items()):
        rhos = [t.spearman for t in runs if t.spearman is not None]
        shares = [s for t in runs if (s := t.share) is not None]
        table.append(
            {
                "env": env,
                "runs": len(runs),
                "evaluations": sum(t.evaluations for t in runs),
                "spearman_median": float(np.median(rhos)) if rhos else None,
                "spearman_q25": float(np.percentile(rhos, 25)) if rhos else None,
                "spearman_q75": float(np.percentile(rhos, 75)) if rhos else None,
                "kept_mean": float(np.mean([t.kept for t in runs])),
                "best_mean": float(np.mean([t.best for t in runs])),
                "share_median": float(np.median(shares)) if shares else None,
                "within_tolerance": sum(1 for s in shares if s >= 1 - tolerance),
                "with_range": len(shares),
            }
        )
    return table


def _fmt(x: object, digits: int = 2) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    return f"{x:.{digits}f}" if isinstance(x, float) else str(x)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "folders", nargs="*", type=Path, help="exported results folders [every one]"
    )
    parser.add_argument(
        "--tolerance",
        type=float,
        default=0.1,
        help="kept counts as near the best within this fraction of the run's real range",
    )
    parser.add_argument(
        "--by", choices=["env", "config"], default="env", help="one row per env, or per config"
    )
    parser.add_argument("--json", action="store_true", help="per-run and per-env figures")
    args = parser.parse_args()
    folders = args.folders or sorted(p for p in RESULTS.iterdir() if (p / "runs").is_dir())
    trusts = [t for spec in runs_of(folders) if (t := run_trust(*spec)) is not None]
    table = env_table(trusts, args.tolerance, args.by)
    if args.json:
        runs = [{**asdict(t), "share": t.share} for t in trusts]
        print(json.dumps({"envs": table, "runs": runs}, indent=2))
        return
    print(
        f"| {args.by} | runs | evaluations | Spearman median (IQR) | real return of the sim-kept "
        f"policy | best real evaluation | share of the range (median) | within {args.tolerance:g} "
        "of the best |"
    )
    print("|---|---:|---:|---|---:|---:|---:|---:|")
    for row in table:
        print(
            f"| {row['env']} | {row['runs']} | {row['evaluations']} | "
            f"{_fmt(row['spearman_median'])} ({_fmt(row['spearman_q25'])} to "
            f"{_fmt(row['spearman_q75'])}) | {_fmt(row['kept_mean'], 1)} | "
            f"{_fmt(row['best_mean'], 1)} | {_fmt(row['share_median'])} | "
            f"{row['within_tolerance']} of {row['with_range']} |"
        )


if __name__ == "__main__":
    main()
