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

Run::

    .venv/bin/python benchmarks/sim_step.py --env Hopper-v5 --transitions 100000 --seconds 3

or, on an artifact a training run left (``--artifact RUN/artifacts/0049``; the real env
named by ``--env`` is still the baseline)::

    .venv/bin/python benchmarks/sim_step.py --artifact RUN/artifacts/0049 --seconds 3

Prints a table and, with ``--json``, one JSON object.
"""

from __future__ import annotations

import argparse
import json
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
from rehearsal_data.sim.env import RehearsalEnv
from rehearsal_data.sim.sb3_vec import SB3VecEnv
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
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()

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
