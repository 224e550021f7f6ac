"""A conservative critic term on simulated states (COMBO's), composed with SB3's SAC/TD3.

Rehearsing SAC's critic overestimates where its targets bootstrap from a model's next
states (docs/benchmarks.md, "Which half of the simulated answer harms"). COMBO (Yu et al.
2021) answers with a term in the critic's loss that lowers Q where the model's data is
and raises it where the real data is::

    critic loss += beta × Σ_heads ( mean_{s ~ simulated, a ~ π(s)} Q(s, a)
                                  − mean_{(s, a) ~ real} Q(s, a) )

over the rows of the very batch SB3's update drew (:attr:`.replay.MixedReplayBuffer.last_batch`:
real rows first, then simulated ones). The policy's actions are sampled fresh, without a
gradient to the actor; only the critic moves.

SB3's ``train()`` is not forked: the term's gradient is added by a step pre-hook on the
critic's optimizer (``torch.optim.Optimizer.register_step_pre_hook``), which runs after
SB3's ``critic_loss.backward()`` and before its ``critic.optimizer.step()``. A hook is
not saved with the model, so it is attached again whenever a model is built or loaded.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from stable_baselines3.common.base_class import BaseAlgorithm

from rehearsal_data.train.replay import last_mixed_batch

__all__ = ["ConservativeTerm", "attach_conservative"]


@dataclass
class ConservativeTerm:
    """The term on one model's critic, and what it saw since :meth:`take_gap` last ran.

    Attributes:
        model: the SB3 SAC or TD3 model whose critic it acts on.
        beta: its weight (> 0).
        gap_sum: the sum, over the critic updates with simulated rows, of
            ``mean_sim Q − mean_real Q`` (averaged over the critic's heads) before the step.
        updates: how many critic updates added the term.
    """

    model: BaseAlgorithm
    beta: float
    gap_sum: float = 0.0
    updates: int = 0

    def gap(self) -> torch.Tensor | None:
        """``Σ_heads (mean_sim Q(s, π(s)) − mean_real Q(s, a))`` on the buffer's last
        batch, with a gradient to the critic only; None without simulated rows."""
        mixed = last_mixed_batch(self.model)
        if mixed is None:
            return None
        batch, n_real = mixed
        critic, actor = self.model.critic, self.model.actor  # type: ignore[attr-defined]
        sim_obs = batch.observations[n_real:]
        with torch.no_grad():
            if hasattr(actor, "action_log_prob"):  # SAC: a sample of the stochastic policy
                actions, _ = actor.action_log_prob(sim_obs)
            else:  # TD3: its deterministic actor
                actions = actor(sim_obs)
        with torch.enable_grad():
            q_sim = torch.cat(critic(sim_obs, actions), dim=1).mean(dim=0)
            q_real = torch.cat(
                critic(batch.observations[:n_real], batch.actions[:n_real]), dim=1
            ).mean(dim=0)
            return (q_sim - q_real).sum()

    def __call__(self, _optimizer: Any, _args: Any, _kwargs: Any) -> None:
        """The optimizer's step pre-hook: add ``beta × gap``'s gradient to the critic's."""
        gap = self.gap()
        if gap is None:
            return
        (self.beta * gap).backward()
        heads = len(self.model.critic.q_networks)  # type: ignore[attr-defined]
        self.gap_sum += float(gap.detach()) / heads
        self.updates += 1

    def take_gap(self) -> float | None:
        """The mean gap per head since the last call (None if no update added the term)."""
        mean = self.gap_sum / self.updates if self.updates else None
        self.gap_sum, self.updates = 0.0, 0
        return mean


def attach_conservative(model: BaseAlgorithm, beta: float) -> ConservativeTerm:
    """Add the conservative term of weight ``beta`` to ``model``'s critic updates.

    Raises:
        ValueError: ``model`` has no critic optimizer (not SAC or TD3), or ``beta <= 0``.
    """
    if beta <= 0:
        raise ValueError(f"beta: expected a number > 0, got {beta!r}")
    critic = getattr(model, "critic", None)
    optimizer = getattr(critic, "optimizer", None)
    if not isinstance(optimizer, torch.optim.Optimizer):
        raise ValueError(f"{type(model).__name__}: has no critic optimizer (SAC or TD3 only)")
    term = ConservativeTerm(model, float(beta))
    optimizer.register_step_pre_hook(term)
    return term
