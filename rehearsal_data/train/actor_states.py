"""The actor learns at the batch's real states only, composed with SB3's SAC/TD3.

Off-policy rehearsal draws each gradient batch partly from real transitions and partly
from simulated ones (:class:`.replay.MixedReplayBuffer`), and SB3's ``train()`` gives
the whole batch to the critic *and* to the actor. At a simulated state the actor climbs
the critic's action gradient at a state the model produced, which the system may never
reach. With an honest critic (COMBO's term, :mod:`.conservative`) rehearsing SAC still
ended 6 points below real-only SAC on Reacher-v5 (docs/benchmarks.md): a worse policy,
not an inflated Q. This keeps the simulated rows for the critic's targets and takes
them out of the policy's update:

* SAC: the actor's loss ``mean(α log π(a|s) − min_i Q_i(s, a))``, a ~ π(s), and the
  entropy coefficient's loss ``−log α · mean(log π(a|s) + target entropy)`` are taken
  over the batch's real rows only (with α as SB3 used it, before its own step);
* TD3: the actor's loss ``−mean Q_1(s, μ(s))`` over the real rows only.

SB3's ``train()`` is not forked: a step pre-hook on each optimizer
(``torch.optim.Optimizer.register_step_pre_hook``) runs after SB3's ``backward()`` and
before its ``step()``; it zeroes the gradient SB3 computed on the whole batch and puts
the real rows' one in its place. Batches without simulated rows are left as they are. A
hook is not saved with the model, so it is attached again whenever a model is built or
loaded. SB3's logged ``train/actor_loss`` stays its own, over the whole batch.

Measured on Reacher-v5 (the linear fit, UTD 2, 3 seeds) it is no lever: the critic
still overestimates as much, and the late mean is -16.7 against -23.4 without it
(docs/benchmarks.md, "Which half of the simulated answer harms").
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from stable_baselines3.common.base_class import BaseAlgorithm

from rehearsal_data.train.replay import last_mixed_batch

__all__ = ["RealStateActor", "attach_real_state_actor"]


@dataclass
class RealStateActor:
    """The hooks on one model's actor (and SAC's entropy coefficient) optimizers.

    Attributes:
        model: the SB3 SAC or TD3 model.
        updates: actor updates whose gradient was taken over real rows only.
    """

    model: BaseAlgorithm
    updates: int = 0
    _ent_coef: torch.Tensor | None = None

    def _real_obs(self) -> torch.Tensor | None:
        """The real rows' observations of the batch SB3 drew; None if it had no simulated
        rows (SB3's gradient is then the real rows' already) or no real ones."""
        mixed = last_mixed_batch(self.model)
        return None if mixed is None else mixed[0].observations[: mixed[1]]

    def actor_loss(self, obs: torch.Tensor) -> torch.Tensor:
        """The actor's loss at ``obs``, as SB3's ``train()`` writes it."""
        model: Any = self.model
        if hasattr(model.actor, "action_log_prob"):  # SAC
            actions, log_prob = model.actor.action_log_prob(obs)
            q = torch.cat(model.critic(obs, actions), dim=1)
            min_q, _ = torch.min(q, dim=1, keepdim=True)
            ent_coef = self._ent_coef if self._ent_coef is not None else model.ent_coef_tensor
            return (ent_coef * log_prob.reshape(-1, 1) - min_q).mean()
        return -model.critic.q1_forward(obs, model.actor(obs)).mean()  # TD3

    def entropy_loss(self, obs: torch.Tensor) -> torch.Tensor:
        """SAC's entropy coefficient loss at ``obs``, as SB3's ``train()`` writes it."""
        model: Any = self.model
        with torch.no_grad():
            _, log_prob = model.actor.action_log_prob(obs)
        return -(model.log_ent_coef * (log_prob.reshape(-1, 1) + model.target_entropy)).mean()

    def _replace_gradient(self, optimizer: Any, loss: Any) -> bool:
        """Put ``loss(real rows)``'s gradient in place of the one SB3 left in
        ``optimizer``'s parameters; False (nothing done) without a mixed batch."""
        obs = self._real_obs()
        if obs is None:
            return False
        optimizer.zero_grad()
        with torch.enable_grad():
            loss(obs).backward()
        return True

    def on_actor_step(self, optimizer: Any, _args: Any, _kwargs: Any) -> None:
        """The actor optimizer's step pre-hook: the real rows' gradient replaces SB3's."""
        if self._replace_gradient(optimizer, self.actor_loss):
            self.updates += 1

    def on_entropy_step(self, optimizer: Any, _args: Any, _kwargs: Any) -> None:
        """SAC's entropy coefficient step pre-hook: keep α as SB3 used it (the actor's loss
        takes it), and put the real rows' gradient in place of SB3's."""
        model: Any = self.model
        self._ent_coef = torch.exp(model.log_ent_coef.detach()).clone()
        self._replace_gradient(optimizer, self.entropy_loss)


def attach_real_state_actor(model: BaseAlgorithm) -> RealStateActor:
    """Make ``model``'s actor (and SAC's entropy coefficient) learn at the real rows of
    each mixed batch only.

    Raises:
        ValueError: ``model`` has no actor optimizer (not SAC or TD3).
    """
    optimizer = getattr(getattr(model, "actor", None), "optimizer", None)
    if not isinstance(optimizer, torch.optim.Optimizer) or not hasattr(model, "critic"):
        raise ValueError(f"{type(model).__name__}: has no actor optimizer (SAC or TD3 only)")
    hooks = RealStateActor(model)
    optimizer.register_step_pre_hook(hooks.on_actor_step)
    entropy_optimizer = getattr(model, "ent_coef_optimizer", None)
    if isinstance(entropy_optimizer, torch.optim.Optimizer):
        entropy_optimizer.register_step_pre_hook(hooks.on_entropy_step)
    return hooks
