"""Train the behaviour policy that collected the shipped Hopper-v5 dataset.

The dataset card (``datasets/hopper-v5-medium.md``) gives the exact commands. This script
trains stable-baselines3 PPO with rl-zoo3's tuned Hopper hyperparameters
(``docs/training.md``), minus observation normalization, so that the saved model file is
self-contained and ``rehearsal ingest gym:Hopper-v5 --policy MODEL`` can replay it without
a separate normalizer. A short budget gives a policy of moderate skill, which is what a
dataset logged on a real system usually looks like.

Usage::

    python datasets/train_collector_policy.py --steps 120000 --seed 0 --out /tmp/hopper-ppo.zip
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.evaluation import evaluate_policy

__all__ = ["main"]


def main(argv: list[str] | None = None) -> None:
    """Train, evaluate over 10 deterministic episodes, save the model zip."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="Hopper-v5")
    parser.add_argument("--steps", type=int, default=120_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", required=True, help="where to save the model .zip")
    args = parser.parse_args(argv)

    torch.set_num_threads(1)
    env = gym.make(args.env)
    model = PPO(
        "MlpPolicy",
        env,
        n_steps=512,
        batch_size=32,
        n_epochs=5,
        gamma=0.999,
        gae_lambda=0.99,
        learning_rate=9.80828e-5,
        ent_coef=0.00229519,
        clip_range=0.2,
        max_grad_norm=0.7,
        vf_coef=0.835671,
        policy_kwargs={
            "log_std_init": -2,
            "ortho_init": False,
            "activation_fn": torch.nn.ReLU,
            "net_arch": {"pi": [256, 256], "vf": [256, 256]},
        },
        seed=args.seed,
        device="cpu",
    )
    model.learn(args.steps)
    model.save(args.out)
    mean, std = evaluate_policy(model, gym.make(args.env), n_eval_episodes=10, deterministic=True)
    print(f"saved {args.out}: deterministic return {mean:.1f} ± {std:.1f} over 10 episodes")


if __name__ == "__main__":
    main()
