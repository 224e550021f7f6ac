"""What ``--keep-best sim`` would have kept, replayed on a sweep's finished runs.

At every evaluation the trainer runs the same policy in the real env and in the
simulator (``eval_return`` and ``sim_eval_return`` in ``metrics.csv``). ``--keep-best
sim`` keeps the policy of the first evaluation with the highest simulated return, so its
real return is the ``eval_return`` recorded beside that score: no new run is needed to
see what the rule picks, on runs from before the rule existed too. Per config, each
run's last real return against the kept one's, and how many runs the pick put more than
``--tolerance`` below or above the last policy.

Usage::

    python benchmarks/kept_policy.py benchmarks/results/hopper-100k
    python benchmarks/kept_policy.py benchmarks/results/cheap-envs --config ppo-rehearse-delta
"""

from __future__ import annotations

import argparse
from pathlib import Path

from rehearsal_data.train.run import RunFolder


def kept_and_last(run: Path) -> tuple[float, float, int] | None:
    """(last real return, kept policy's real return, its real steps); None without sim evals."""
    rows = RunFolder(run).read_metrics()
    evals = [r for r in rows if r["eval_return"] and r.get("sim_eval_return")]
    if not evals:
        return None
    kept = max(reversed(evals), key=lambda r: float(r["sim_eval_return"]))  # the last of equal maxima
    return float(evals[-1]["eval_return"]), float(kept["eval_return"]), int(kept["real_steps"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("sweep", type=Path, help="a sweep or an exported results folder")
    parser.add_argument("--config", action="append", help="only these configs (repeatable)")
    parser.add_argument("--tolerance", type=float, default=20.0)
    args = parser.parse_args()
    print(
        "| env | config | runs | last policy's real return | kept policy's | kept below / above the last |"
    )
    print("| --- | --- | --- | --- | --- | --- |")
    by_config: dict[tuple[str, str], list[tuple[float, float, int]]] = {}
    # Finished runs only: a summary.json marks one.
    for summary in sorted(args.sweep.glob("runs/*/*/seed*/summary.json")):
        env, config = summary.parts[-4], summary.parts[-3]
        if args.config and config not in args.config:
            continue
        figures = kept_and_last(summary.parent / "run")
        if figures is not None:
            by_config.setdefault((env, config), []).append(figures)
    for (env, config), runs in by_config.items():
        last = ", ".join(f"{r[0]:.0f}" for r in runs)
        kept = ", ".join(f"{r[1]:.0f} ({r[2] // 1000}k)" for r in runs)
        below = sum(r[1] < r[0] - args.tolerance for r in runs)
        above = sum(r[1] > r[0] + args.tolerance for r in runs)
        print(f"| {env} | `{config}` | {len(runs)} | {last} | {kept} | {below} / {above} |")


if __name__ == "__main__":
    main()
