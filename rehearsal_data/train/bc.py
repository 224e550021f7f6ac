"""``--bc-init``: start the policy from the dataset's episodes (the paper's Apparatus 1 start).

Before the first phase, the actor is behaviour-cloned on the stored transitions and the
critic is fitted to their discounted returns-to-go, so the run starts from what the
data's policy already does instead of from random weights.

- Box actions: the actor's *mean* action is regressed onto the stored action (MSE). The
  policy's ``log_std`` is left alone: a maximum-likelihood fit would shrink it to the
  data's spread and leave the on-policy learner little exploration.
- Discrete actions: cross-entropy (the policy's log-likelihood of the stored action).
- Critic (PPO/A2C): the value head is regressed onto ``G_t = Σ_k γ^k r_{t+k}`` within each
  episode, in the units the learner sees (rewards scaled by the shared normalizer).
- SAC: the deterministic actor action is regressed onto the stored action (in SAC's
  [-1, 1] action units); both Q-networks onto ``G_t`` for the stored (s, a), and the
  target networks are copied.

``bc_top`` keeps only the best-returning fraction of episodes, for datasets that mix good
and bad behaviour.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3 import SAC
from stable_baselines3.common.base_class import BaseAlgorithm

from rehearsal_data.data.spaces import box_shape
from rehearsal_data.errors import InputError
from rehearsal_data.train.normalize import SharedNormalizer, policy_inputs

__all__ = ["BCReport", "behaviour_clone", "returns_to_go", "top_episodes"]


@dataclass(frozen=True)
class BCReport:
    """What the BC start did.

    Attributes:
        transitions: transitions trained on.
        episodes: episodes kept (after ``bc_top``).
        actor_loss_start, actor_loss_end: the actor's loss at the first and last epoch.
        critic_loss_start, critic_loss_end: the same for the critic.
    """

    transitions: int
    episodes: int
    actor_loss_start: float
    actor_loss_end: float
    critic_loss_start: float
    critic_loss_end: float

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def returns_to_go(
    reward: np.ndarray, episode_id: np.ndarray, step: np.ndarray, gamma: float
) -> np.ndarray:
    """``G_t = r_t + γ G_{t+1}`` within each episode, in the input's row order.

    Args:
        reward: (n,) rewards.
        episode_id: (n,) episode of each row.
        step: (n,) step within the episode.
        gamma: discount.
    """
    order = np.lexsort((step, episode_id))
    r = np.asarray(reward, dtype=np.float64)[order]
    ep = np.asarray(episode_id)[order]
    out = np.empty_like(r)
    running = 0.0
    for i in range(len(r) - 1, -1, -1):
        if i == len(r) - 1 or ep[i] != ep[i + 1]:
            running = 0.0
        running = r[i] + gamma * running
        out[i] = running
    result = np.empty_like(out)
    result[order] = out
    return result


def top_episodes(reward: np.ndarray, episode_id: np.ndarray, fraction: float) -> np.ndarray:
    """Boolean (n,) mask of rows whose episode is among the best ``fraction`` by return."""
    ids, inverse = np.unique(episode_id, return_inverse=True)
    totals = np.bincount(inverse, weights=reward)
    keep = max(1, math.ceil(fraction * len(ids)))
    best = np.argsort(-totals, kind="stable")[:keep]
    chosen = np.zeros(len(ids), dtype=bool)
    chosen[best] = True
    return chosen[inverse]


def behaviour_clone(
    model: BaseAlgorithm,
    data: dict[str, np.ndarray],
    normalizer: SharedNormalizer | None,
    top: float = 1.0,
    epochs: int = 10,
    batch_size: int = 256,
    learning_rate: float = 1e-3,
    seed: int = 0,
) -> BCReport:
    """Fit the model's actor and critic to stored transitions, in place.

    Args:
        model: a fresh PPO, A2C or SAC model.
        data: ``obs`` (n, obs_dim), ``action`` (n, act_dim), ``reward`` (n,),
            ``episode_id`` (n,), ``step`` (n,) — as from ``TransitionStore.read_numpy``.
        normalizer: the run's shared normalizer (None: raw observations and rewards).
        top: keep the best-returning fraction of episodes.
        epochs: passes over the data.
        batch_size: minibatch size.
        learning_rate: Adam's step size (a fresh optimizer; the model's is untouched).
        seed: shuffling seed.

    Raises:
        InputError: no transitions to clone.
    """
    n = len(data["reward"])
    if n == 0:
        raise InputError("--bc-init: the dataset holds no transitions to clone")
    mask = top_episodes(data["reward"], data["episode_id"], top)
    gamma = float(getattr(model, "gamma", 0.99))
    targets = returns_to_go(data["reward"], data["episode_id"], data["step"], gamma)[mask]
    if normalizer is not None:
        targets = targets * normalizer.reward_scale()
    # The store keeps observations flat; the policy (and the normalizer) take the env's shape.
    obs = data["obs"][mask].reshape(-1, *box_shape(model.observation_space))
    obs = policy_inputs(normalizer, obs)
    actions = data["action"][mask]
    device = model.device
    obs_t = torch.as_tensor(obs, dtype=torch.float32, device=device)
    ret_t = torch.as_tensor(targets, dtype=torch.float32, device=device)
    discrete = isinstance(model.action_space, spaces.Discrete)
    if discrete:
        act_t = torch.as_tensor(actions.reshape(-1), dtype=torch.long, device=device)
    else:
        act = actions.reshape(len(actions), -1)
        if isinstance(model, SAC):
            act = model.policy.scale_action(act)  # SAC acts in [-1, 1]
        act_t = torch.as_tensor(act, dtype=torch.float32, device=device)

    is_sac = isinstance(model, SAC)
    params = list(model.policy.parameters())
    optimizer = torch.optim.Adam(params, lr=learning_rate)
    rng = np.random.default_rng(seed)
    history: list[tuple[float, float]] = []
    model.policy.set_training_mode(True)
    for _ in range(epochs):
        order = rng.permutation(len(obs_t))
        a_sum = c_sum = 0.0
        for start in range(0, len(order), batch_size):
            idx = torch.as_tensor(order[start : start + batch_size], device=device)
            o, a, g = obs_t[idx], act_t[idx], ret_t[idx]
            actor_loss, critic_loss = (_sac_losses if is_sac else _ac_losses)(
                model, o, a, g, discrete
            )
            optimizer.zero_grad()
            (actor_loss + 0.5 * critic_loss).backward()
            optimizer.step()
            a_sum += float(actor_loss.detach()) * len(idx)
            c_sum += float(critic_loss.detach()) * len(idx)
        history.append((a_sum / len(order), c_sum / len(order)))
    model.policy.set_training_mode(False)
    if isinstance(model, SAC):
        model.critic_target.load_state_dict(model.critic.state_dict())
    return BCReport(
        transitions=int(mask.sum()),
        episodes=len(np.unique(data["episode_id"][mask])),
        actor_loss_start=history[0][0],
        actor_loss_end=history[-1][0],
        critic_loss_start=history[0][1],
        critic_loss_end=history[-1][1],
    )


def _ac_losses(
    model: BaseAlgorithm, o: torch.Tensor, a: torch.Tensor, g: torch.Tensor, discrete: bool
) -> tuple[torch.Tensor, torch.Tensor]:
    policy: Any = model.policy
    dist = policy.get_distribution(o)
    if discrete:
        actor = -dist.log_prob(a).mean()
    else:
        actor = torch.nn.functional.mse_loss(dist.distribution.mean, a)
    critic = torch.nn.functional.mse_loss(policy.predict_values(o).flatten(), g)
    return actor, critic


def _sac_losses(
    model: BaseAlgorithm, o: torch.Tensor, a: torch.Tensor, g: torch.Tensor, discrete: bool
) -> tuple[torch.Tensor, torch.Tensor]:
    sac: Any = model
    actor = torch.nn.functional.mse_loss(sac.actor(o, deterministic=True), a)
    qs = sac.critic(o, a)
    losses = [torch.nn.functional.mse_loss(q.flatten(), g) for q in qs]
    critic = sum(losses[1:], losses[0]) / len(losses)
    return actor, critic
