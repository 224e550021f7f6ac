"""Lookups that interpolate, against today's and a learned model, on held-out real data.

For each compiled artifact (one per ``--cells``) and each lookup — today's trainer default
(joint lookup, ``next_obs="delta"``, the nearest stored transition), ``combine="weighted"``
and ``combine="linear"`` — and for an MBPO-style MLP ensemble fitted on the same
transitions (``benchmarks/learned_model.py``), side by side:

- **one-step errors** on held-out real transitions: scaled L2 of the next observation,
  reward MAE, termination agreement — ``evaluate_fidelity``, the code behind ``rehearsal
  eval-sim --holdout``, with each lookup's options (the ensemble through the same
  open-loop code with its own step, and the one-step figures computed the same way);
- **H-step errors** (H = 5, 10) replaying held-out episodes' actions from their real start:
  scaled L2 of the observation and error of the H-step return;
- **action response**: at held-out states, the finite differences of the predicted reward
  and change with respect to each action dimension (``a ± δ·e_j``, clipped to the action
  space) against the real env's. The real env is put in the held-out state with
  ``env.unwrapped.set_state(qpos, qvel)``: Hopper's observation omits the x position, so
  x = 0 (the reward's forward term is a velocity and its control cost depends on the
  action only; the script checks that stepping with the held-out action reproduces the
  stored reward and next observation). Reported as Pearson correlation and relative error
  ``|sim − real| / |real|`` (L2 over states and dimensions; 1.0 = "no response at all"),
  the change in scaled units; and the share of finite differences that are exactly 0;
- **fit time** (compile + the joint index's first build; the ensemble's training) and
  **step speed**: transitions/s of one batched step of 1024 held-out states, beside the
  real env's single-env steps/s in the same process.

Everything runs on one thread (``OMP/OPENBLAS/MKL_NUM_THREADS=1``, torch and FAISS
likewise) so that figures do not depend on how many cores are free. A sweep of ``k`` and
``linear_ridge`` (one-step figures only) goes to ``sweep.csv``, and cheaper fits of the
ensemble (``--model-epochs``: what a smaller training budget gives up) to
``model_budget.csv``.

Run (the datasets are made as in ``docs/benchmarks.md``, "Lookups that interpolate")::

    .venv/bin/python benchmarks/lookup_fidelity.py --dataset lf/train --holdout lf/holdout \\
        --cells auto,300 --out benchmarks/results/lookup-fidelity

Writes ``results.json`` (everything), ``results.csv`` (one row per artifact × lookup),
``sweep.csv`` and ``model_budget.csv`` into ``--out``, and prints the table.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import csv  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402
from types import SimpleNamespace  # noqa: E402
from typing import Any  # noqa: E402

import faiss  # noqa: E402
import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from rehearsal_data.data.store import TransitionStore, parse_ref  # noqa: E402
from rehearsal_data.sim import fidelity  # noqa: E402
from rehearsal_data.sim.artifact import SimArtifact  # noqa: E402
from rehearsal_data.sim.compiler import CompileConfig, compile_sim  # noqa: E402
from rehearsal_data.sim.dynamics import SimDynamics  # noqa: E402
from rehearsal_data.sim.options import SimEnvConfig  # noqa: E402
from rehearsal_data.sim.tables import SimTables, tables_of  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from learned_model import EnsembleModel  # noqa: E402

Predict = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]

#: The lookups compared (name → options); the trainer's default first.
LOOKUPS: dict[str, dict[str, Any]] = {
    "joint k=1 (default)": {"lookup": "joint", "next_obs": "delta"},
    "weighted k=8": {"lookup": "joint", "next_obs": "delta", "combine": "weighted", "k": 8},
    **{
        f"linear k={k}": {
            "lookup": "joint",
            "next_obs": "delta",
            "combine": "linear",
            "k": k,
            "linear_ridge": 0.01,
        }
        for k in (32, 64)
    },
}
HORIZONS = (1, 5, 10)
SWEEP = [
    *({"combine": "weighted", "k": k} for k in (2, 4, 8, 16)),
    *(
        {"combine": "linear", "k": k, "linear_ridge": ridge}
        for k in (8, 16, 32, 64, 128)
        for ridge in (0.001, 0.01, 0.1)
    ),
]


# ---------------------------------------------------------------- the real env
def real_outcomes(env: Any, obs: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Reward and change of one real Hopper step from each (observation, action).

    The state is set from the observation: ``qpos = [0, obs[:5]]`` (x omitted by the
    observation, set to 0), ``qvel = obs[5:]``.
    """
    nq = env.unwrapped.model.nq
    rewards, changes = np.empty(len(obs)), np.empty_like(obs)
    for i, (o, a) in enumerate(zip(obs, actions, strict=True)):
        env.unwrapped.set_state(np.r_[0.0, o[: nq - 1]], o[nq - 1 :])
        nxt, r, *_ = env.unwrapped.step(a)
        rewards[i], changes[i] = r, nxt - o
    return rewards, changes


def reproduction(env: Any, held: dict[str, np.ndarray], rows: np.ndarray) -> dict[str, float]:
    """How exactly set_state + step reproduces stored held-out transitions."""
    obs, act = held["obs"][rows], held["action"][rows]
    r, change = real_outcomes(env, obs, act)
    info_check = []
    for o, a in zip(obs[:50], act[:50], strict=True):  # the reward's parts, from info
        env.unwrapped.set_state(np.r_[0.0, o[:5]], o[5:])
        _, reward, _, _, info = env.unwrapped.step(a)
        ctrl = -1e-3 * float(np.sum(np.square(a)))
        info_check.append(
            max(
                abs(info["reward_ctrl"] - ctrl),
                abs(
                    reward - (info["reward_forward"] + info["reward_ctrl"] + info["reward_survive"])
                ),
            )
        )
    return {
        "transitions": len(rows),
        "max_reward_error": float(np.abs(r - held["reward"][rows]).max()),
        "max_next_obs_error": float(np.abs(obs + change - held["next_obs"][rows]).max()),
        "max_reward_parts_error": float(max(info_check)),
    }


# ---------------------------------------------------------------- action response
def action_response(
    predict: Predict,
    real: tuple[np.ndarray, np.ndarray],
    obs: np.ndarray,
    base: np.ndarray,
    delta: float,
    tables: SimTables,
) -> dict[str, float]:
    """Finite differences of ``predict`` against the real env's (module docstring)."""
    plus, minus, h = perturbations(base, delta)
    reps = np.repeat(obs, base.shape[1], axis=0)
    r_p, c_p = predict(reps, plus)
    r_m, c_m = predict(reps, minus)
    sim_r = (r_p - r_m) / h
    sim_c = scaled_change(tables, reps, (c_p - c_m) / h[:, None])
    real_r, real_c = real
    out: dict[str, float] = {}
    for name, s, r in (("reward", sim_r, real_r), ("change", sim_c.ravel(), real_c.ravel())):
        out[f"{name}_corr"] = float(np.corrcoef(s, r)[0, 1]) if np.ptp(s) > 0 else 0.0
        out[f"{name}_rel_error"] = float(np.linalg.norm(s - r) / np.linalg.norm(r))
        out[f"{name}_zero_share"] = float(np.mean(np.abs(s) < 1e-12))
    return out


def perturbations(base: np.ndarray, delta: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``a ± δ·e_j`` for every row and action dimension, clipped to [-1, 1]; their gaps."""
    n, act_dim = base.shape
    eye = np.tile(np.eye(act_dim), (n, 1))
    reps = np.repeat(base, act_dim, axis=0)
    plus = np.clip(reps + delta * eye, -1.0, 1.0)
    minus = np.clip(reps - delta * eye, -1.0, 1.0)
    return plus, minus, ((plus - minus) * eye).sum(axis=1)


def scaled_change(tables: SimTables, obs: np.ndarray, change: np.ndarray) -> np.ndarray:
    """A change of the observation in the artifact's scaled units."""
    return tables.scale_obs(obs + change) - tables.scale_obs(obs)


def real_response(
    env: Any, obs: np.ndarray, base: np.ndarray, delta: float, tables: SimTables
) -> tuple[np.ndarray, np.ndarray]:
    plus, minus, h = perturbations(base, delta)
    reps = np.repeat(obs, base.shape[1], axis=0)
    r_p, c_p = real_outcomes(env, reps, plus)
    r_m, c_m = real_outcomes(env, reps, minus)
    return (r_p - r_m) / h, scaled_change(tables, reps, (c_p - c_m) / h[:, None])


# ---------------------------------------------------------------- steps and speed
def lookup_predict(dyn: SimDynamics) -> Predict:
    t = dyn.tables

    def predict(obs: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        b = dyn.step(
            t.assign_cells(obs), obs, np.zeros(len(obs), np.int64), actions, np.zeros(len(obs))
        )
        return b.reward, b.next_obs - obs

    return predict


class ModelSteps:
    """The ensemble as the ``dyn`` of eval-sim's open-loop replay (its ``step`` only)."""

    def __init__(self, model: EnsembleModel, tables: SimTables) -> None:
        self.model, self.tables = model, tables
        space = tables.observation_space
        self.low, self.high = space.low.astype(np.float64), space.high.astype(np.float64)

    def step(self, cells, obs, steps, actions, uniforms) -> SimpleNamespace:
        reward, change, terminated = self.model.predict(obs, actions)
        return SimpleNamespace(
            next_cells=cells,  # a model has no cells; eval-sim only carries them along
            next_obs=np.clip(obs + change, self.low, self.high),
            reward=reward,
            terminated=terminated,
            truncated=np.zeros(len(obs), dtype=bool),
        )

    def predict(self, obs: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        b = self.step(None, obs, None, actions, None)
        return b.reward, b.next_obs - obs


def steps_per_second(step: Callable[[], Any], batch: int, seconds: float) -> float:
    step()  # warm up (the joint index is built by now)
    calls, start = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - start) < seconds or calls < 3:
        step()
        calls += 1
    return batch * calls / elapsed


def real_steps_per_second(env_id: str, seconds: float, seed: int) -> float:
    env = gym.make(env_id)
    env.action_space.seed(seed)
    actions = [env.action_space.sample() for _ in range(1000)]
    env.reset(seed=seed)
    steps, start = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - start) < seconds:
        for a in actions:
            if any(env.step(a)[2:4]):
                env.reset()
        steps += len(actions)
    return steps / elapsed


# ---------------------------------------------------------------- figures
def figures(report: dict[str, Any]) -> dict[str, Any]:
    one, loop = report["one_step"], report["open_loop"]["horizons"]
    at = {h["h"]: h for h in loop}
    out = {
        "next_obs_error": one["next_obs_error"]["sim"],
        "stay_baseline": one["next_obs_error"]["baseline"],
        "reward_mae": one["reward_mae"]["sim"],
        "mean_reward_baseline": one["reward_mae"]["baseline"],
        "termination_agreement": one["termination_agreement"]["sim"],
    }
    for h in HORIZONS[1:]:
        out[f"h{h}_obs_error"] = at[h]["obs_error"]["sim"]
        out[f"h{h}_return_error"] = at[h]["return_error"]["sim"]
        out[f"h{h}_sim_running"] = at[h]["sim_running"]
    return out


def model_report(
    model: EnsembleModel, tables: SimTables, held: dict[str, np.ndarray], horizon: int
) -> dict[str, Any]:
    """eval-sim's figures for the ensemble: the same definitions, its own step."""
    n = len(held["reward"])
    obs, act = held["obs"].reshape(n, -1), held["action"].reshape(n, -1)
    reward, change, terminated = model.predict(obs, act)
    steps = ModelSteps(model, tables)
    true_next = tables.scale_obs(held["next_obs"].reshape(n, -1))
    predicted = tables.scale_obs(np.clip(obs + change, steps.low, steps.high))
    one = {
        "next_obs_error": {
            "sim": float(np.linalg.norm(predicted - true_next, axis=1).mean()),
            "baseline": float(np.linalg.norm(tables.scale_obs(obs) - true_next, axis=1).mean()),
        },
        "reward_mae": {
            "sim": float(np.abs(reward - held["reward"]).mean()),
            "baseline": float(np.abs(tables.reward.mean() - held["reward"]).mean()),
        },
        "termination_agreement": {"sim": float((terminated == held["terminated"]).mean())},
    }
    # eval-sim's own open-loop replay, stepping the ensemble.
    loop = fidelity._open_loop(
        tables, steps, held, obs, act, horizon, HORIZONS, np.random.default_rng(0)
    )
    return {"one_step": one, "open_loop": loop}


def fit_model(tables: SimTables, seed: int, max_epochs: int) -> EnsembleModel:
    """The ensemble fitted on the artifact's own transitions."""
    t = tables
    return EnsembleModel.fit(
        t.obs, t.action, t.reward, t.next_obs, t.terminated, seed=seed, max_epochs=max_epochs
    )


# ---------------------------------------------------------------- main
def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--dataset", required=True, help="training dataset PATH[@VERSION]")
    parser.add_argument("--holdout", required=True, help="held-out dataset PATH[@VERSION]")
    parser.add_argument("--out", type=Path, required=True, help="folder for the results")
    parser.add_argument("--cells", default="auto,300", help="comma-separated --cells values")
    parser.add_argument("--env", default="Hopper-v5")
    parser.add_argument("--states", type=int, default=300, help="held-out states for the response")
    parser.add_argument("--delta", type=float, default=0.1, help="action perturbation")
    parser.add_argument("--seconds", type=float, default=2.0, help="wall time per speed figure")
    parser.add_argument("--max-epochs", type=int, default=200, help="the ensemble's bound")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-sweep", action="store_true", help="skip the k/ridge sweep")
    parser.add_argument(
        "--model-epochs",
        default="10,30",
        help="comma-separated epoch bounds of extra, cheaper ensemble fits ('' for none)",
    )
    args = parser.parse_args()
    torch.set_num_threads(1)
    faiss.omp_set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)

    path, version = parse_ref(args.dataset)
    store = TransitionStore.open(path)
    hpath, hversion = parse_ref(args.holdout)
    hstore = TransitionStore.open(hpath)
    held = hstore.read_numpy(hstore.resolve(hversion), columns=list(fidelity.HOLDOUT_COLUMNS))
    held = {k: np.asarray(v) for k, v in held.items()}
    n_held = len(held["reward"])
    rng = np.random.default_rng(args.seed)

    env = gym.make(args.env)
    env.reset(seed=args.seed)
    picks = np.sort(rng.choice(n_held, size=min(args.states, n_held), replace=False))
    result: dict[str, Any] = {
        "env": args.env,
        "dataset": {"transitions": store.count(version)[0]},
        "holdout": {"transitions": n_held, "episodes": int(np.unique(held["episode_id"]).size)},
        "response": {"states": len(picks), "delta": args.delta},
        "reproduction": reproduction(env, held, picks),
        "real_steps_per_s": real_steps_per_second(args.env, args.seconds, args.seed),
        "artifacts": [],
    }
    speed_rows = rng.choice(n_held, size=1024, replace=n_held < 1024)
    rows: list[dict[str, Any]] = []
    sweep_rows: list[dict[str, Any]] = []
    model: EnsembleModel | None = None
    with tempfile.TemporaryDirectory() as tmp:
        for cells_arg in args.cells.split(","):
            cells = cells_arg if cells_arg == "auto" else int(cells_arg)
            t0 = time.perf_counter()
            compile_sim(
                store,
                version,
                Path(tmp) / f"sim-{cells_arg}",
                CompileConfig(cells=cells, seed=args.seed),
            )
            compile_s = time.perf_counter() - t0
            tables = tables_of(SimArtifact.load(Path(tmp) / f"sim-{cells_arg}"))
            t0 = time.perf_counter()
            tables.joint_search(
                np.array([0]), tables.scaled_action[:1], tables.scaled_obs[:1], 1.0, 1
            )
            index_s = time.perf_counter() - t0
            label = f"{tables.n_cells} cells ({tables.n_rows / tables.n_cells:.0f} a cell)"
            print(
                f"{label}: compiled in {compile_s:.1f} s, joint index {index_s:.2f} s",
                file=sys.stderr,
            )
            covered = tables.counts[tables.assign_cells(held["obs"][picks])] > 0
            obs, base = held["obs"][picks][covered], held["action"][picks][covered]
            real = real_response(env, obs, base, args.delta, tables)
            entry: dict[str, Any] = {
                "cells": tables.n_cells,
                "cells_option": cells_arg,
                "transitions_a_cell": tables.n_rows / tables.n_cells,
                "compile_s": compile_s,
                "joint_index_s": index_s,
                "response_states": int(covered.sum()),
                "lookups": {},
            }
            for name, options in LOOKUPS.items():
                config = SimEnvConfig(**options)
                report = fidelity.evaluate_fidelity(
                    tables, held, horizon=HORIZONS[-1], horizons=HORIZONS, config=config
                )
                dyn = SimDynamics(tables, dataclasses.replace(config, time_limit=None))
                predict = lookup_predict(dyn)
                s_obs, s_act = held["obs"][speed_rows], held["action"][speed_rows]
                s_cells = tables.assign_cells(s_obs)
                keep = tables.counts[s_cells] > 0
                s_obs, s_act, s_cells = s_obs[keep], s_act[keep], s_cells[keep]
                zeros_i, zeros_f = np.zeros(len(s_obs), np.int64), np.zeros(len(s_obs))
                speed = steps_per_second(
                    lambda d=dyn, c=s_cells, o=s_obs, a=s_act, zi=zeros_i, zf=zeros_f: d.step(
                        c, o, zi, a, zf
                    ),
                    len(s_obs),
                    args.seconds,
                )
                entry["lookups"][name] = {
                    "options": config.to_dict(),
                    "figures": figures(report),
                    "response": action_response(predict, real, obs, base, args.delta, tables),
                    "fit_s": compile_s + index_s,
                    "steps_per_s_1024": speed,
                    "report": report,
                }
                print(f"  {name}: {entry['lookups'][name]['figures']}", file=sys.stderr)
            if model is None:  # the same transitions whatever the cells
                model = fit_model(tables, args.seed, args.max_epochs)
                print(f"ensemble: {model.describe()}", file=sys.stderr)
            steps = ModelSteps(model, tables)
            s_obs, s_act = held["obs"][speed_rows], held["action"][speed_rows]
            entry["lookups"]["MLP ensemble"] = {
                "options": model.describe(),
                "figures": figures(model_report(model, tables, held, HORIZONS[-1])),
                "response": action_response(steps.predict, real, obs, base, args.delta, tables),
                "fit_s": model.report.seconds,
                "steps_per_s_1024": steps_per_second(
                    lambda s=steps, o=s_obs, a=s_act: s.predict(o, a), len(s_obs), args.seconds
                ),
            }
            for name, e in entry["lookups"].items():
                rows.append(
                    {
                        "cells": tables.n_cells,
                        "lookup": name,
                        **e["figures"],
                        **{f"response_{k}": v for k, v in e["response"].items()},
                        "fit_s": e["fit_s"],
                        "steps_per_s_1024": e["steps_per_s_1024"],
                        "vs_real": e["steps_per_s_1024"] / result["real_steps_per_s"],
                    }
                )
            if not args.no_sweep:
                for options in SWEEP:
                    config = SimEnvConfig(lookup="joint", next_obs="delta", **options)
                    one = fidelity.evaluate_fidelity(
                        tables, held, horizon=1, horizons=(1,), config=config
                    )["one_step"]
                    sweep_rows.append(
                        {
                            "cells": tables.n_cells,
                            **options,
                            "next_obs_error": one["next_obs_error"]["sim"],
                            "reward_mae": one["reward_mae"]["sim"],
                            "termination_agreement": one["termination_agreement"]["sim"],
                        }
                    )
            for e in entry["lookups"].values():
                e.pop("report", None)  # the figures above are what the tables need
            result["artifacts"].append(entry)
        # What a cheaper fit of the ensemble gives up (the model ignores the cells: the last
        # artifact's scaling and response states serve).
        budget_rows = []
        for epochs in [int(e) for e in args.model_epochs.split(",") if e]:
            cheap = fit_model(tables, args.seed, epochs)
            steps = ModelSteps(cheap, tables)
            budget_rows.append(
                {
                    "max_epochs": epochs,
                    "epochs": cheap.report.epochs,
                    "fit_s": cheap.report.seconds,
                    **figures(model_report(cheap, tables, held, HORIZONS[-1])),
                    **{
                        f"response_{k}": v
                        for k, v in action_response(
                            steps.predict, real, obs, base, args.delta, tables
                        ).items()
                    },
                }
            )
            print(f"ensemble, {epochs} epochs: {budget_rows[-1]}", file=sys.stderr)
        result["model_budgets"] = budget_rows

    (args.out / "results.json").write_text(json.dumps(result, indent=2) + "\n")
    write_csv(args.out / "results.csv", rows)
    if sweep_rows:
        write_csv(args.out / "sweep.csv", sweep_rows)
    if budget_rows:
        write_csv(args.out / "model_budget.csv", budget_rows)
    print(markdown(rows, result))


def write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    names = list(dict.fromkeys(k for row in rows for k in row))
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=names)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: round(v, 5) if isinstance(v, float) else v for k, v in row.items()})


def markdown(rows: list[dict[str, Any]], result: dict[str, Any]) -> str:
    head = (
        "| cells | lookup | next-obs err | reward MAE | term. agree | obs err h=5 | h=10 "
        "| return err h=5 | h=10 | dr/da corr | rel. err | dΔ/da corr | rel. err | fit s "
        "| steps/s (1024) | × real |"
    )
    lines = [head, "| " + " | ".join(["---"] * (head.count("|") - 1)) + " |"]
    for r in rows:
        lines.append(
            f"| {r['cells']} | {r['lookup']} | {r['next_obs_error']:.3f} | {r['reward_mae']:.4f} "
            f"| {r['termination_agreement']:.3f} | {r['h5_obs_error']:.2f} | {r['h10_obs_error']:.2f} "
            f"| {r['h5_return_error']:.3f} | {r['h10_return_error']:.3f} "
            f"| {r['response_reward_corr']:.2f} | {r['response_reward_rel_error']:.2f} "
            f"| {r['response_change_corr']:.2f} | {r['response_change_rel_error']:.2f} "
            f"| {r['fit_s']:.1f} | {r['steps_per_s_1024']:,.0f} | {r['vs_real']:.2f} |"
        )
    lines.append(f"\nreal {result['env']}: {result['real_steps_per_s']:,.0f} steps/s (one env)")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
