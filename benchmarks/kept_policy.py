"""What ``--keep-best`` would have kept, replayed on a sweep's finished runs.

At every evaluation the trainer runs the same policy in the real env and in the
simulator (``eval_return`` and ``sim_eval_return`` in ``metrics.csv``), so no new run is
needed to see what a rule picks, on runs from before the rule existed too:

- ``--by sim`` keeps the policy of the last evaluation with the highest simulated
  return; its real return is the ``eval_return`` recorded beside that score.
- ``--by real`` (what ``auto`` picks where the run evaluates for real) keeps the one with
  the highest real return. Its recorded return is a best-of-N figure, flattered by about
  one evaluation's standard error, shown beside it (``eval_std`` / sqrt(episodes)).

Per config, each run's last real return against the kept one's, and how many runs the
pick put more than ``--tolerance`` below or above the last policy.

Usage::

    python benchmarks/kept_policy.py benchmarks/results/hopper-100k
    python benchmarks/kept_policy.py benchmarks/results/cheap-envs --config ppo-rehearse-delta
    python benchmarks/kept_policy.py benchmarks/results/do-no-harm/sweep --by real
"""

from __future__ import annotations

import argparse
from pathlib import Path

from rehearsal_data.train.run import RunFolder
from rehearsal_data.train.sweep import BENCH_EVAL_EPISODES


def kept_and_last(
    run: Path, by: str = "sim", episodes: int = BENCH_EVAL_EPISODES
) -> tuple[float, float, int, float] | None:
    """(last real return, kept policy's real return, its real steps, the standard error of
    its evaluation); None without evaluations of both kinds."""
    rows = RunFolder(run).read_metrics()
    evals = [r for r in rows if r["eval_return"] and r.get("sim_eval_return")]
    if not evals:
        return None
    score = "sim_eval_return" if by == "sim" else "eval_return"
    kept = max(reversed(evals), key=lambda r: float(r[score]))  # the last of equal maxima
    stderr = float(kept["eval_std"] or 0.0) / episodes**0.5
    return (
        float(evals[-1]["eval_return"]),
        float(kept["eval_return"]),
        int(kept["real_steps"]),
        stderr,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("sweep", type=Path, help="a sweep or an exported results folder")
    parser.add_argument("--config", action="append", help="only these configs (repeatable)")
    parser.add_argument("--tolerance", type=float, default=20.0)
    parser.add_argument(
        "--by", choices=("sim", "real"), default="sim", help="the evaluation that picks"
    )
    parser.add_argument(
        "--episodes",
        type=int,
        default=BENCH_EVAL_EPISODES,
        help="episodes per real evaluation (default: the bench's)",
    )
    args = parser.parse_args()
    print(
        f"| env | config | runs | last policy's real return | kept by {args.by} (real steps "
        "when kept) | kept below / above the last | its evaluation's standard error |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- |")
    by_config: dict[tuple[str, str], list[tuple[float, float, int, float]]] = {}
    # Finished runs only: a summary.json marks one.
    for summary in sorted(args.sweep.glob("runs/*/*/seed*/summary.json")):
        env, config = summary.parts[-4], summary.parts[-3]
        if args.config and config not in args.config:
            continue
        figures = kept_and_last(summary.parent / "run", args.by, args.episodes)
        if figures is not None:
            by_config.setdefault((env, config), []).append(figures)
    for (env, config), runs in by_config.items():
        last = ", ".join(f"{r[0]:.0f}" for r in runs)
        kept = ", ".join(f"{r[1]:.0f} ({r[2] // 1000}k)" for r in runs)
        below = sum(r[1] < r[0] - args.tolerance for r in runs)
        above = sum(r[1] > r[0] + args.tolerance for r in runs)
        stderr = ", ".join(f"{r[3]:.0f}" for r in runs)
        print(
            f"| {env} | `{config}` | {len(runs)} | {last} | {kept} | {below} / {above} | {stderr} |"
        )


if __name__ == "__main__":
    main()
