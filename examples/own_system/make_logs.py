"""Write logs of the rig as its own logger would: a CSV with the bench's column names.

This stands in for the logs you already have. An operator ran the rig under a hand-tuned
controller (a PD law with a different gain each run, plus exploration noise on the
command); every control tick is one row, and each run ends with one more row, the state
it ended in (no command, no reward), flagged ``done``:

=================  ===================================================
``run``            the run's number (an episode)
``tick``           the tick within the run, from 0
``pos``, ``vel``   position and velocity read at the tick (m, m/s)
``cmd``            the motor command sent then, in [-1, 1] (empty on the final row)
``reward``         the bench's score of the tick (empty on the final row)
``done``           1 on the final row: the run hit an end stop, or the bench's timer
                   cut it after 200 ticks
=================  ===================================================

Usage: ``python -m examples.own_system.make_logs OUT.csv [--runs N] [--seed S]``
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np

from examples.own_system.rig_env import RigEnv

COLUMNS = ["run", "tick", "pos", "vel", "cmd", "reward", "done"]


def write_logs(out: Path, runs: int = 20, seed: int = 0) -> int:
    """Run the operator's controller for ``runs`` runs and write them; returns the ticks
    (the rows of steps, not counting each run's final-state row)."""
    rng = np.random.default_rng(seed)
    env = RigEnv()
    rows = 0
    out.parent.mkdir(parents=True, exist_ok=True)
    with out.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(COLUMNS)
        for run in range(runs):
            kp, kd = rng.uniform(0.2, 2.0), rng.uniform(0.0, 0.8)
            obs, _ = env.reset(seed=seed * 1000 + run)
            done, tick = False, 0
            while not done:
                cmd = float(np.clip(-kp * obs[0] - kd * obs[1] + rng.normal(0, 0.5), -1, 1))
                nxt, reward, end_stop, timeout, _ = env.step(np.array([cmd], np.float32))
                writer.writerow(
                    [run, tick, f"{obs[0]:.6f}", f"{obs[1]:.6f}", f"{cmd:.6f}", f"{reward:.6f}", 0]
                )
                obs, done, tick = nxt, end_stop or timeout, tick + 1
                rows += 1
            writer.writerow([run, tick, f"{obs[0]:.6f}", f"{obs[1]:.6f}", "", "", 1])
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    rows = write_logs(args.out, args.runs, args.seed)
    print(f"{args.out}: {rows} ticks of {args.runs} runs")


if __name__ == "__main__":
    main()
