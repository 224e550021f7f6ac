"""A sweep's results.csv with known returns (one run of the six unfinished)."""

from __future__ import annotations

import csv
from pathlib import Path


def fake_results(sweep: Path) -> None:
    rows = []
    for config, base in (("real", -1200.0), ("rehearse", -800.0)):
        for seed in range(3):
            for step in (100, 200, 300):
                if config == "rehearse" and seed == 2 and step == 300:
                    continue  # a run that has not finished
                rows.append(
                    {
                        "env": "Pendulum-v1",
                        "config": config,
                        "seed": seed,
                        "phase": step // 100,
                        "real_steps": step,
                        "sim_steps": 4 * step,
                        "eval_return": base + step + seed,
                        "eval_std": 1.0,
                        "eval_velocity": "",
                        "wall_seconds": 1.0,
                    }
                )
    with open(sweep / "results.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
