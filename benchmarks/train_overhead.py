"""What the trainer costs on top of plain stable-baselines3, and what a simulated step costs.

In one process, side by side, for the same number of steps with the same hyperparameters:

1. ``plain``: SB3 PPO ``learn(N)`` on ``VecNormalize(DummyVecEnv([gym.make(ENV)]))`` — the
   baseline a user would write;
2. ``trainer real-only``: ``rehearsal train --schedule real-only:N`` (recorder writing every
   transition to a dataset, phase callbacks, shared normalizer, checkpoint), evaluation off;
3. ``trainer sim phase``: the trained model of (2) learning N more steps in the trainer's
   simulator env (``SimEnvs``: batched simulator, VecMonitor, shared normalizer), compiled
   from the N real transitions (2) recorded. PPO's gradient steps cost the same in both;
   the difference is the env step.
4. ``keep-best write``: writing ``RUN_DIR/best`` (``--keep-best``, at most once per
   evaluation) against writing a checkpoint (after every phase) and against one real
   evaluation of 10 episodes (which each keep-best write follows), on the model of (2).

Usage::

    python benchmarks/train_overhead.py --env Hopper-v5 --steps 4096 --repeats 3

"trainer real-only" includes the trainer's set-up (env, dataset, model, first checkpoint),
so it is compared with plain SB3 timed from making its env; the sim phase is compared
with plain ``learn`` alone (both start from a built model).
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

import gymnasium as gym
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from rehearsal_data.data.store import TransitionStore
from rehearsal_data.sim.compiler import CompileConfig, compile_sim
from rehearsal_data.train.config import TrainConfig
from rehearsal_data.train.presets import PRESETS
from rehearsal_data.train.trainer import Trainer

PRESET = PRESETS["zoo-ppo-hopper"]


def plain(env_id: str, steps: int, seed: int) -> tuple[float, float]:
    """(seconds of ``learn`` alone, seconds with making the env and the model)."""
    from rehearsal_data.train.algorithms import resolve_policy_kwargs

    built = time.perf_counter()
    venv = VecNormalize(DummyVecEnv([lambda: gym.make(env_id)]), gamma=PRESET.hyperparams["gamma"])
    model = PPO(
        "MlpPolicy",
        venv,
        policy_kwargs=resolve_policy_kwargs(PRESET.policy_kwargs),
        seed=seed,
        device="cpu",
        **PRESET.hyperparams,
    )
    start = time.perf_counter()
    model.learn(steps)
    end = time.perf_counter()
    return end - start, end - built


def trainer_runs(
    env_id: str, steps: int, seed: int, root: Path
) -> tuple[float, float, float, Trainer]:
    """(seconds of the real-only run incl. its set-up, of the compile, of the sim phase; the trainer)."""
    out = root / f"run{seed}"
    cfg = TrainConfig(
        env_id=env_id,
        out=str(out),
        preset="zoo-ppo-hopper",
        schedule=f"real-only:{steps}",
        real_budget=steps,
        eval_episodes=0,
        seed=seed,
        **{k: v for k, v in PRESET.fields().items() if k != "schedule"},
    )
    start = time.perf_counter()
    trainer = Trainer(cfg)
    summary = trainer.run()
    real_seconds = time.perf_counter() - start
    store = TransitionStore.open(summary["dataset"])
    start = time.perf_counter()
    artifact = compile_sim(store, None, root / f"sim{seed}", CompileConfig(seed=seed))
    compile_seconds = time.perf_counter() - start
    return real_seconds, compile_seconds, _sim_phase(trainer, artifact, steps), trainer


def _sim_phase(trainer: Trainer, artifact, steps: int) -> float:
    from rehearsal_data.sim.options import SimEnvConfig
    from rehearsal_data.train.callbacks import PhaseBudget
    from rehearsal_data.train.envs import SimEnvs

    envs = SimEnvs(
        artifact,
        1,
        SimEnvConfig(),
        trainer.normalizer,
        update=False,
        seed=0,
        real_spaces=trainer.real_spaces,
        well_covered=4,
    )
    trainer.model.set_env(envs.venv)
    start = time.perf_counter()
    trainer.model.learn(steps, reset_num_timesteps=False, callback=PhaseBudget(steps))
    return time.perf_counter() - start


def keep_best_costs(trainer: Trainer, repeats: int = 5) -> tuple[float, float, float]:
    """Median seconds of a ``best/`` write, of a checkpoint write, and one 10-episode evaluation."""
    from rehearsal_data.train.evaluate import evaluate_policy

    folder, model, save_norm = trainer.folder, trainer.model, trainer._save_normalizer
    record = {"by": "real", "score": 0.0}
    best, checkpoint = [], []
    for _ in range(repeats):  # interleaved, so both see the same load
        start = time.perf_counter()
        folder.write_best(record, model.save, save_norm)
        best.append(time.perf_counter() - start)
        start = time.perf_counter()
        folder.write_checkpoint(trainer.state, model.save, save_norm)
        checkpoint.append(time.perf_counter() - start)
    env_id = trainer.config.env_id
    start = time.perf_counter()
    evaluate_policy(model, lambda: gym.make(env_id), trainer.normalizer, 10, 0)
    evaluation = time.perf_counter() - start
    return statistics.median(best), statistics.median(checkpoint), evaluation


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="Hopper-v5")
    parser.add_argument("--steps", type=int, default=4096)
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(1)
    plain_t, plain_all_t, real_t, compile_t, sim_t, keep_t = [], [], [], [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(args.repeats):
            learn_only, with_setup = plain(args.env, args.steps, seed)
            plain_t.append(learn_only)
            plain_all_t.append(with_setup)
            r, c, s, trainer = trainer_runs(args.env, args.steps, seed, Path(tmp))
            real_t.append(r)
            compile_t.append(c)
            sim_t.append(s)
            keep_t.append(keep_best_costs(trainer))
            print(
                f"repeat {seed}: plain learn {learn_only:.1f} s (with set-up {with_setup:.1f} s), "
                f"trainer real-only {r:.1f} s, compile {c:.2f} s, sim phase {s:.1f} s; "
                f"load average {os.getloadavg()[0]:.1f}",
                flush=True,
            )
    med = statistics.median
    p, p_all, r, c, s = (med(x) for x in (plain_t, plain_all_t, real_t, compile_t, sim_t))
    ratios_real = [x / y for x, y in zip(real_t, plain_all_t, strict=True)]
    ratios_sim = [x / y for x, y in zip(sim_t, plain_t, strict=True)]
    print(f"{args.env}, {args.steps} steps, PPO zoo hyperparameters, median of {args.repeats}:")
    print(f"  plain SB3 learn        {p:7.1f} s  ({args.steps / p:6.0f} steps/s)")
    print(f"  plain, with set-up     {p_all:7.1f} s  ({args.steps / p_all:6.0f} steps/s)")
    print(
        f"  trainer real-only      {r:7.1f} s  ({args.steps / r:6.0f} steps/s)  "
        f"x{med(ratios_real):.2f} of plain with set-up (per repeat "
        + ", ".join(f"{x:.2f}" for x in ratios_real)
        + ")"
    )
    print(f"  compile {args.steps} transitions {c:5.2f} s")
    print(
        f"  trainer sim phase      {s:7.1f} s  ({args.steps / s:6.0f} steps/s)  "
        f"x{med(ratios_sim):.2f} of plain learn (per repeat "
        + ", ".join(f"{x:.2f}" for x in ratios_sim)
        + ")"
    )
    b, ck, ev = (med(x[i] for x in keep_t) for i in range(3))
    print(
        f"  keep-best write        {b * 1000:7.1f} ms  x{b / ck:.2f} of a checkpoint write "
        f"({ck * 1000:.1f} ms), x{b / ev:.3f} of one 10-episode evaluation ({ev:.2f} s)"
    )


if __name__ == "__main__":
    main()
