"""Write logs of the rig as its own logger would: a CSV with the bench's column names.

This stands in for the logs you already have. An operator ran the rig under a hand-tuned
controller (a PD law with a different gain each run, plus exploration noise on the
command); every control tick is one row:

=================  ===================================================
``run``            the run's number (an episode)
``tick``           the tick within the run, from 0
``pos``, ``vel``   position and velocity before the command (m, m/s)
``cmd``            the motor command sent, in [-1, 1]
``reward``         the bench's score of the tick
``pos_next``,      position and velocity read after the command
``vel_next``
``end_stop``       1 when the slider hit an end stop (the run ended there)
``timeout``        1 on the last tick of a run cut by the bench's timer
=================  ===================================================

Usage: ``python -m examples.own_system.make_logs OUT.csv [--runs N] [--seed S]``
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np

from examples.own_system.rig_env import RigEnv

COLUMNS = ["run", "tick", "pos", "vel", "cmd", "reward", "pos_next", "vel_next", "end_stop",
           "timeout"]  # fmt: skip


def write_logs(out: Path, runs: int = 20, seed: int = 0) -> int:
    """Run the operator's controller for ``runs`` runs and write every tick; returns rows."""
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
                writer.writerow([run, tick, f"{obs[0]:.6f}", f"{obs[1]:.6f}", f"{cmd:.6f}",
                                 f"{reward:.6f}", f"{nxt[0]:.6f}", f"{nxt[1]:.6f}",
                                 int(end_stop), int(timeout)])  # fmt: skip
                obs, done, tick = nxt, end_stop or timeout, tick + 1
                rows += 1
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
