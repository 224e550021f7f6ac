"""How long ``learned_model.py``'s ensemble must train: held-out errors by fit length and size.

On one artifact's transitions, the ensemble is fitted with each ``--fit`` given
(``EPOCHS:PATIENCE`` at the rollouts' size, or ``EPOCHS:PATIENCE:HIDDENxLAYERS``), and
reported on the fit's own held-out split (10 % of the transitions, never trained on):
the reward's mean absolute error, and each observation dimension's mean absolute error
of the predicted next observation in units of the data's per-dimension std (what
``offpolicy_diagnose.py`` reports along rollouts). Also the epochs run and the fit's
wall time. One thread, as the rollouts fit.

Run (a run's last artifact)::

    .venv/bin/python benchmarks/ensemble_fit.py --artifact RUN/artifacts/0010 \\
        --fit 60:5 --fit 200:20 --fit 200:20:200x4 --out fit.json
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from learned_model import SIM_ENSEMBLE, EnsembleModel  # noqa: E402

from rehearsal_data.sim.artifact import SimArtifact  # noqa: E402
from rehearsal_data.sim.tables import SimTables, tables_of  # noqa: E402

torch.set_num_threads(1)


def parse_fit(text: str) -> dict[str, int]:
    """``EPOCHS:PATIENCE[:HIDDENxLAYERS]`` → ``EnsembleModel.fit`` arguments."""
    parts = text.split(":")
    if len(parts) not in (2, 3) or not all(p.isdigit() for p in parts[:2]):
        raise argparse.ArgumentTypeError(f"expected EPOCHS:PATIENCE[:HIDDENxLAYERS], got {text!r}")
    size = dict(SIM_ENSEMBLE)
    if len(parts) == 3:
        hidden, _, layers = parts[2].partition("x")
        if not (hidden.isdigit() and layers.isdigit()):
            raise argparse.ArgumentTypeError(f"expected HIDDENxLAYERS, got {parts[2]!r}")
        size.update(hidden=int(hidden), layers=int(layers))
    return {**size, "max_epochs": int(parts[0]), "patience": int(parts[1])}


def held_out_errors(t: SimTables, fit: dict[str, int], seed: int) -> dict[str, Any]:
    """One fit on the artifact's transitions and its errors on its held-out split."""
    started = time.perf_counter()
    model = EnsembleModel.fit(
        t.scaled_obs, t.scaled_action, t.reward, t.next_obs, t.terminated,
        obs_target=t.obs, seed=seed, **fit,
    )  # fmt: skip
    seconds = time.perf_counter() - started
    rows = model.holdout
    reward, change, _ = model.predict(t.scaled_obs[rows], t.scaled_action[rows])
    std = np.maximum(t.obs.std(axis=0), 1e-8)
    gap = np.abs(t.obs[rows] + change - t.next_obs[rows]) / std
    return {
        "fit": fit,
        "epochs": model.report.epochs,
        "seconds": round(seconds, 1),
        "held_out": len(rows),
        "reward_error": float(np.abs(reward - t.reward[rows]).mean()),
        "state_error": float(np.linalg.norm(gap, axis=1).mean() / np.sqrt(gap.shape[1])),
        "state_error_by_dim": [round(float(x), 4) for x in gap.mean(axis=0)],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--artifact", type=Path, required=True)
    parser.add_argument("--fit", type=parse_fit, action="append", required=True)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    t = tables_of(SimArtifact.load(args.artifact))
    results = []
    for fit in args.fit:
        row = held_out_errors(t, fit, args.seed)
        results.append(row)
        print(json.dumps({k: v for k, v in row.items() if k != "fit"}), flush=True)
    if args.out:
        report = {
            "artifact": str(args.artifact),
            "transitions": t.n_rows,
            "command": " ".join(["benchmarks/ensemble_fit.py", *sys.argv[1:]]),
            "results": results,
        }
        args.out.write_text(json.dumps(report, indent=2) + "\n")


if __name__ == "__main__":
    main()
