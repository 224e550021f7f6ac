"""What off-policy rehearsal costs per real step, and so which UTD two cores can run.

In one process, side by side, on one env (default Hopper-v5):

1. ``real step``: ``env.step`` with random actions (what a real-only learner pays besides
   its updates);
2. ``update (plain buffer)``: one SB3 SAC gradient step (``model.train(1)``, batch 256,
   SB3's default networks) sampling from SB3's ``ReplayBuffer``;
3. ``update (mixed buffer)``: the same sampling half of every batch from the simulated part
   of :class:`~rehearsal_data.train.replay.MixedReplayBuffer`;
4. ``rollout round``: one round of branched rollouts (``--count`` rollouts of ``--horizon``
   steps through the trainer's default simulator), amortized over ``--every`` real steps.

From these it projects the wall time of 100k real steps at several UTDs, with and without
rehearsal (one run per core; evaluation and recompiles aside). The buffer is filled with
``--data`` random transitions, compiled into the artifact the rollouts step.

Usage::

    python benchmarks/offpolicy_cost.py --env Hopper-v5 --data 20000 --repeats 3
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import DummyVecEnv

from rehearsal_data.data.sources import IngestOptions, ingest
from rehearsal_data.data.store import TransitionStore
from rehearsal_data.sim.compiler import CompileConfig, compile_sim
from rehearsal_data.sim.options import SIM_PRESETS
from rehearsal_data.sim.tables import tables_of
from rehearsal_data.train.envs import make_gym_env
from rehearsal_data.train.replay import MixedReplayBuffer
from rehearsal_data.train.rollout_options import RolloutConfig
from rehearsal_data.train.rollouts import Rollouts


def _model(env_id: str, ratio: float) -> SAC:
    env = DummyVecEnv([lambda: make_gym_env(env_id)])
    kwargs = {}
    if ratio > 0:
        kwargs = {
            "replay_buffer_class": MixedReplayBuffer,
            "replay_buffer_kwargs": {"sim_ratio": ratio, "sim_size": 100_000},
        }
    model = SAC("MlpPolicy", env, seed=0, device="cpu", **kwargs)
    model.set_logger(configure(None, []))  # train() logs; learn() would set this up
    return model


def _fill(model: SAC, data: dict[str, np.ndarray]) -> None:
    buf = model.replay_buffer
    n = len(data["reward"])
    actions = model.policy.scale_action(data["action"].astype(np.float32))
    buf.observations[:n, 0] = data["obs"]
    buf.next_observations[:n, 0] = data["next_obs"]
    buf.actions[:n, 0] = actions
    buf.rewards[:n, 0] = data["reward"]
    buf.dones[:n, 0] = data["terminated"]
    buf.pos = n
    if isinstance(buf, MixedReplayBuffer):
        buf.simulated.extend(
            data["obs"], data["next_obs"], actions, data["reward"], data["terminated"]
        )


def _per_second(fn, n: int) -> float:
    started = time.perf_counter()
    fn(n)
    return n / (time.perf_counter() - started)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="Hopper-v5")
    parser.add_argument("--data", type=int, default=20_000)
    parser.add_argument("--updates", type=int, default=500)
    parser.add_argument("--count", type=int, default=1000)
    parser.add_argument("--horizon", type=int, default=5)
    parser.add_argument("--every", type=int, default=250)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    torch.set_num_threads(1)

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        ingest(f"gym:{args.env}", root / "d", IngestOptions(steps=args.data, seed=0))
        store = TransitionStore.open(root / "d")
        artifact = compile_sim(store, None, root / "s", CompileConfig(cells="auto", seed=0))
        data = store.read_numpy(columns=["obs", "next_obs", "action", "reward", "terminated"])

        env = make_gym_env(args.env)
        env.reset(seed=0)

        def real_steps(n: int) -> None:
            for _ in range(n):
                _, _, term, trunc, _ = env.step(env.action_space.sample())
                if term or trunc:
                    env.reset()

        plain, mixed = _model(args.env, 0.0), _model(args.env, 0.5)
        for model in (plain, mixed):
            _fill(model, data)
            model.train(gradient_steps=20, batch_size=256)  # warm up
        rollouts = Rollouts(
            tables_of(artifact), SIM_PRESETS["default"], RolloutConfig(count=args.count), seed=0
        )
        mixed.replay_buffer.simulated.reset()

        def rollout_rounds(n: int) -> None:
            for _ in range(n):
                rollouts.run(
                    mixed, mixed.replay_buffer, lambda o: np.asarray(o, np.float32), args.horizon
                )

        rates: dict[str, list[float]] = {"real": [], "plain": [], "mixed": [], "rounds": []}
        for _ in range(args.repeats):  # interleaved, so a busy moment hits every figure alike
            rates["real"].append(_per_second(real_steps, 5000))
            rates["plain"].append(
                _per_second(lambda n: plain.train(gradient_steps=n, batch_size=256), args.updates)
            )
            rates["mixed"].append(
                _per_second(lambda n: mixed.train(gradient_steps=n, batch_size=256), args.updates)
            )
            rates["rounds"].append(_per_second(rollout_rounds, 3))
    med = {k: statistics.median(v) for k, v in rates.items()}
    print(f"env {args.env}, {args.data} transitions, 1 torch thread, median of {args.repeats}")
    print(f"  real steps/s               {med['real']:10.0f}")
    print(f"  updates/s (plain buffer)   {med['plain']:10.1f}")
    print(
        f"  updates/s (mixed buffer)   {med['mixed']:10.1f}   ({med['mixed'] / med['plain']:.2f}x plain)"
    )
    print(
        f"  rollout round/s            {med['rounds']:10.2f}   ({args.count} x {args.horizon} steps, "
        f"{args.count * args.horizon * med['rounds']:.0f} simulated steps/s)"
    )
    per_real_rollout = 1 / med["rounds"] / args.every
    print("  projected minutes per 100k real steps (one core; evaluation and recompiles aside):")
    print("    UTD   real-only SAC   rehearsing SAC")
    for utd in (1, 2, 4, 10, 20):
        real = 100_000 * (1 / med["real"] + utd / med["plain"]) / 60
        rehearse = 100_000 * (1 / med["real"] + utd / med["mixed"] + per_real_rollout) / 60
        print(f"    {utd:3d}   {real:13.0f}   {rehearse:14.0f}")


if __name__ == "__main__":
    main()
