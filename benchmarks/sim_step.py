"""Simulator steps per second, single and batched, against real Hopper-v5 in the same run.

Collects a real dataset (random policy), compiles it, then times, each for a fixed wall
time with pre-drawn random actions (so only stepping is measured, resets included):

- the real env (``gym.make(ENV)``, a plain loop) — the baseline;
- one ``rehearsal/Sim-v0`` env (the unwrapped RehearsalEnv, a plain loop);
- the batched ``RehearsalVectorEnv`` at 64 and 1024 sub-envs (one lookup per batch);
- the SB3 adapter (``SB3VecEnv``) at 64 sub-envs, and at 1 (what the trainer steps with
  a one-env preset such as zoo-ppo-hopper);
- the same with ``lookup="joint"`` (single env, adapter at 1, vector env at 1024);
- with ``--next-obs both``, every simulator row also with ``next_obs="delta"`` (the next
  observation moved by the stored change, its cell assigned anew), beside the stored
  mode in the same process.

With ``--batch-step`` it times instead what off-policy rehearsal calls: ``SimDynamics.step``
with the trainer's default simulator options (``SIM_PRESETS["default"]``: the joint lookup,
``next_obs="delta"``) as branched rollouts use them (no horizon or time limit of the env's
own), on batches of 1024 and 4096 states: each batch starts at observations drawn from
the artifact's ``recent_n`` most recent rows (where rollouts start: recent real states),
is stepped with uniform random actions for ``--horizon`` steps (an ended rollout starts
again at a fresh state, so the batch stays full), then starts anew. With ``--actions
stored`` the actions are instead the data's own, as a policy that produced the data
would act: each state's action is the stored action of a row drawn from its cell, plus
Gaussian noise of 0.1 of the action range's half-width (clipped to the space). Real Hopper-v5 steps
and simulated batches alternate in rounds of ``--seconds`` each, and each round's ratio
is taken against the real rate of the same round (the median over ``--rounds`` rounds is
reported), so a machine shared with other jobs slows both sides alike. ``--threads N``
caps the BLAS and FAISS (OpenMP) threads at N; the rows name the counts in force.
``--preset offpolicy`` steps the rollouts with the off-policy trainer's options instead
(``SIM_PRESETS["offpolicy"]``: the bounded linear fit of the 32 nearest stored
transitions, episodes ended by a learned tree).

Run::

    .venv/bin/python benchmarks/sim_step.py --env Hopper-v5 --transitions 100000 --seconds 3

or, on an artifact a training run left (``--artifact RUN/artifacts/0049``; the real env
named by ``--env`` is still the baseline)::

    .venv/bin/python benchmarks/sim_step.py --artifact RUN/artifacts/0049 --seconds 3

or, for batched rollout steps (the trainer's benchmark runs pin one thread a run)::

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/sim_step.py --artifact A --batch-step

Prints a table and, with ``--json``, one JSON object.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import rehearsal_data  # noqa: F401  (registers rehearsal/Sim-v0)
from rehearsal_data.data.sources.base import IngestOptions
from rehearsal_data.data.sources.gym import collect
from rehearsal_data.data.store import TransitionStore
from rehearsal_data.sim.artifact import SimArtifact
from rehearsal_data.sim.compiler import CompileConfig, compile_sim
from rehearsal_data.sim.dynamics import SimDynamics
from rehearsal_data.sim.env import RehearsalEnv
from rehearsal_data.sim.options import SIM_PRESETS
from rehearsal_data.sim.sb3_vec import SB3VecEnv
from rehearsal_data.sim.tables import SimTables, tables_of
from rehearsal_data.sim.vector_env import RehearsalVectorEnv


def time_single(env: gym.Env[Any, Any], seconds: float, seed: int) -> float:
    """Steps/s of a plain ``step`` loop (reset on episode end)."""
    env.action_space.seed(seed)
    actions = [env.action_space.sample() for _ in range(4096)]
    env.reset(seed=seed)
    steps, start = 0, time.perf_counter()
    while True:
        for a in actions:
            _, _, terminated, truncated, _ = env.step(a)
            if terminated or truncated:
                env.reset()
        steps += len(actions)
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            return steps / elapsed


def time_vector(venv: Any, seconds: float, seed: int, sb3: bool = False) -> float:
    """Sub-env steps/s of a batched env (autoreset inside)."""
    rng = np.random.default_rng(seed)
    space = venv.single_action_space if not sb3 else venv.action_space
    n = venv.num_envs
    if isinstance(space, gym.spaces.Discrete):
        batches = [rng.integers(0, space.n, n) for _ in range(64)]
    else:
        batches = [
            rng.uniform(space.low, space.high, (n, *space.shape)).astype(space.dtype)
            for _ in range(64)
        ]
    if sb3:
        venv.seed(seed)
        venv.reset()
    else:
        venv.reset(seed=seed)
    steps, start = 0, time.perf_counter()
    while True:
        for a in batches:
            venv.step(a)
        steps += len(batches) * n
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            return steps / elapsed


def rollout_dynamics(tables: SimTables, preset: str = "default") -> SimDynamics:
    """A preset simulator (the trainer's default, or the off-policy trainer's), as branched
    rollouts step it (their own horizon)."""
    config = dataclasses.replace(SIM_PRESETS[preset], horizon=None, time_limit=None, start="any")
    return SimDynamics(tables, config)


class BatchRollouts:
    """Batches of branched rollouts through ``SimDynamics.step``, timed step by step."""

    def __init__(
        self, dynamics: SimDynamics, n: int, horizon: int, seed: int, actions: str = "uniform"
    ) -> None:
        t = dynamics.tables
        self.dynamics, self.n, self.horizon, self.actions = dynamics, n, horizon, actions
        self.rng = np.random.default_rng(seed)
        order = np.lexsort((t.step, t.episode_id))
        self.start_rows = order[-dynamics.config.recent_n :]
        space = t.action_space
        self.low, self.high = space.low, space.high
        self._new_batch()

    def _new_batch(self) -> None:
        t = self.dynamics.tables
        rows = self.rng.choice(self.start_rows, self.n)
        self.obs, self.cells = t.obs[rows].copy(), t.cell[rows].copy()
        self.steps = np.zeros(self.n, dtype=np.int64)

    def _actions(self) -> np.ndarray:
        """(n, act_dim) actions for the batch's states (see the module's docstring)."""
        t = self.dynamics.tables
        if self.actions == "uniform":
            return self.rng.uniform(self.low, self.high, (self.n, t.act_dim))
        draw = (self.rng.random(self.n) * t.counts[self.cells]).astype(np.int64)
        stored = t.rows("action", t.cell_offsets[self.cells] + draw)
        noise = self.rng.normal(0.0, 0.1, stored.shape) * (self.high - self.low) / 2
        return np.clip(stored + noise, self.low, self.high)

    def run(self, seconds: float) -> float:
        """Simulated steps/s over ``seconds`` of ``step`` calls (drawing and bookkeeping
        outside the clock)."""
        t, total, steps = self.dynamics.tables, 0.0, 0
        uniforms = np.zeros(self.n)
        while total < seconds:
            actions = self._actions()
            start = time.perf_counter()
            b = self.dynamics.step(self.cells, self.obs, self.steps, actions, uniforms)
            total += time.perf_counter() - start
            steps += self.n
            if int(b.steps[0]) >= self.horizon:
                self._new_batch()
                continue
            self.obs, self.cells, self.steps = b.next_obs, b.next_cells, b.steps
            ended = np.flatnonzero(b.terminated | b.truncated)
            if len(ended):
                rows = self.rng.choice(self.start_rows, len(ended))
                self.obs[ended], self.cells[ended] = t.obs[rows], t.cell[rows]
        return steps / total


def thread_counts() -> dict[str, int]:
    """The BLAS and FAISS (OpenMP) thread counts in force."""
    import faiss
    from threadpoolctl import threadpool_info

    blas = [p["num_threads"] for p in threadpool_info() if p.get("user_api") == "blas"]
    return {"blas": max(blas, default=1), "faiss": int(faiss.omp_get_max_threads())}


def batch_step(artifact: SimArtifact, args: argparse.Namespace) -> dict[str, Any]:
    """Real Hopper-v5 steps and batched rollout steps, in alternating rounds."""
    tables = tables_of(artifact)
    batches = {
        n: BatchRollouts(
            rollout_dynamics(tables, args.preset), n, args.horizon, args.seed, args.actions
        )
        for n in (1024, 4096)
    }
    for b in batches.values():  # first use builds the joint index and the crowded cells'
        b.run(0.2)
    real_env = gym.make(args.env)
    rounds: list[dict[str, float]] = []
    for r in range(args.rounds):
        row = {"real": time_single(real_env, args.seconds, args.seed + r)}
        for n, b in batches.items():
            row[str(n)] = b.run(args.seconds)
        rounds.append(row)
    counts = np.diff(artifact.cell_offsets)
    out: dict[str, Any] = {
        "env": args.env,
        "transitions": artifact.n_transitions,
        "cells": artifact.n_cells,
        "largest_cell": int(counts.max()),
        "row_weighted_cell_size": round(
            float((counts.astype(np.float64) ** 2).sum() / counts.sum())
        ),
        "threads": thread_counts(),
        "preset": args.preset,
        "horizon": args.horizon,
        "actions": args.actions,
        "rounds": args.rounds,
        "real_steps_per_s": round(statistics.median(r["real"] for r in rounds)),
        "rows": [],
    }
    for n in batches:
        out["rows"].append(
            {
                "num_states": n,
                "steps_per_s": round(statistics.median(r[str(n)] for r in rounds)),
                "x_real": round(statistics.median(r[str(n)] / r["real"] for r in rounds), 1),
                "x_real_range": [
                    round(min(r[str(n)] / r["real"] for r in rounds), 1),
                    round(max(r[str(n)] / r["real"] for r in rounds), 1),
                ],
            }
        )
    return out


def print_batch_step(result: dict[str, Any]) -> None:
    print(
        f"{result['env']}: {result['transitions']} transitions, {result['cells']} cells "
        f"(largest {result['largest_cell']}, {result['row_weighted_cell_size']} a row's cell "
        f"on average); threads {result['threads']}; preset {result['preset']}; "
        f"{result['actions']} actions; {result['rounds']} rounds"
    )
    print(f"real {result['env']}: {result['real_steps_per_s']:,d} steps/s (median)")
    print(f"{'SimDynamics.step, states':28s} {'steps/s':>12s} {'x real':>8s} {'range':>14s}")
    for row in result["rows"]:
        lo, hi = row["x_real_range"]
        print(
            f"{row['num_states']:28d} {row['steps_per_s']:12,d} {row['x_real']:8.1f} {lo:6.1f}-{hi:.1f}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env", default="Hopper-v5")
    parser.add_argument(
        "--transitions", type=int, default=100_000, help="real transitions to collect and compile"
    )
    parser.add_argument("--cells", default="auto", help="cells of the k-means discretizer, or auto")
    parser.add_argument("--seconds", type=float, default=3.0, help="wall time per measurement")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--artifact", type=Path, help="time this compiled artifact instead of a fresh one"
    )
    parser.add_argument(
        "--next-obs",
        choices=("stored", "delta", "both"),
        default="stored",
        help="the simulator's next_obs option; both: each simulator row in both modes",
    )
    parser.add_argument(
        "--batch-step",
        action="store_true",
        help="time SimDynamics.step on batches of 1024 and 4096 rollouts instead",
    )
    parser.add_argument("--horizon", type=int, default=5, help="--batch-step: rollout steps")
    parser.add_argument("--rounds", type=int, default=5, help="--batch-step: alternating rounds")
    parser.add_argument(
        "--actions",
        choices=("uniform", "stored"),
        default="uniform",
        help="--batch-step: uniform random actions, or the stored actions of the states' cells "
        "plus noise",
    )
    parser.add_argument(
        "--preset",
        choices=tuple(SIM_PRESETS),
        default="default",
        help="--batch-step: the simulator options (SIM_PRESETS), e.g. the trainer's default or "
        "the off-policy trainer's (linear fit of 32 neighbours, tree termination)",
    )
    parser.add_argument("--threads", type=int, help="cap BLAS and FAISS threads at this many")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    if args.threads is not None:
        import faiss
        from threadpoolctl import threadpool_limits

        threadpool_limits(args.threads)
        faiss.omp_set_num_threads(args.threads)

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        collect_s = compile_s = 0.0
        if args.artifact is not None:
            artifact = SimArtifact.load(args.artifact)
        else:
            t0 = time.perf_counter()
            collect(args.env, root / "data", IngestOptions(steps=args.transitions, seed=args.seed))
            collect_s = time.perf_counter() - t0
            cells = args.cells if args.cells == "auto" else int(args.cells)
            t0 = time.perf_counter()
            artifact = compile_sim(
                TransitionStore.open(root / "data"),
                None,
                root / "sim",
                CompileConfig(cells=cells, seed=args.seed),
            )
            compile_s = time.perf_counter() - t0

        if args.batch_step:
            result = batch_step(artifact, args)
            print(json.dumps(result)) if args.json else print_batch_step(result)
            return
        s, seed = args.seconds, args.seed
        rows: list[tuple[str, int, float]] = []
        real = time_single(gym.make(args.env), s, seed)
        rows.append((f"real {args.env}", 1, real))
        modes = ("stored", "delta") if args.next_obs == "both" else (args.next_obs,)
        for lookup in ("action", "joint"):
            for mode in modes:
                opts = {"lookup": lookup, "next_obs": mode}
                tag = ("" if lookup == "action" else " lookup=joint") + (
                    " next_obs=delta" if mode == "delta" else ""
                )
                single = RehearsalEnv(artifact, **opts)
                rows.append((f"sim RehearsalEnv{tag}", 1, time_single(single, s, seed)))
                for n in (1, 64):
                    adapter = SB3VecEnv.from_artifact(artifact, n, **opts)
                    rows.append(
                        (f"sim SB3VecEnv adapter{tag}", n, time_vector(adapter, s, seed, sb3=True))
                    )
                for n in (64, 1024) if lookup == "action" else (1024,):
                    venv = RehearsalVectorEnv(n, artifact=artifact, **opts)
                    rows.append((f"sim RehearsalVectorEnv{tag}", n, time_vector(venv, s, seed)))
        result = {
            "env": args.env,
            "transitions": artifact.n_transitions,
            "cells": artifact.n_cells,
            "collect_seconds": round(collect_s, 2),
            "compile_seconds": round(compile_s, 2),
            "rows": [
                {
                    "what": what,
                    "num_envs": n,
                    "steps_per_s": round(sps),
                    "x_real": round(sps / real, 2),
                }
                for what, n, sps in rows
            ],
        }
    if args.json:
        print(json.dumps(result))
        return
    print(
        f"{args.env}: {result['transitions']} transitions, {result['cells']} cells "
        f"(collect {collect_s:.1f} s, compile {compile_s:.1f} s)"
    )
    print(f"{'what':55s} {'envs':>6s} {'steps/s':>12s} {'x real':>8s}")
    for row in result["rows"]:
        print(
            f"{row['what']:55s} {row['num_envs']:6d} {row['steps_per_s']:12,d} {row['x_real']:8.2f}"
        )


if __name__ == "__main__":
    main()
