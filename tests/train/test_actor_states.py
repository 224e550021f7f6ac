"""The actor at real states only (``--rollout-actor real``) on SB3's SAC and TD3: its
gradient is the actor's loss over the batch's real rows, SAC's entropy coefficient's
too (with α as SB3 used it); batches without simulated rows are SB3's own; the critic
still learns from the whole batch; the trainer attaches it to the built and the resumed
model."""

from __future__ import annotations

import pytest
import torch
from stable_baselines3 import SAC, TD3

from rehearsal_data.errors import InputError
from rehearsal_data.train.actor_states import attach_real_state_actor
from rehearsal_data.train.config import TrainConfig
from rehearsal_data.train.trainer import Trainer
from tests.train.test_conservative import _model
from tests.train.test_offpolicy import ROLLOUTS, _config
from tests.train.trainer_helpers import crash_in_recompile, make_sim


def _grads(module) -> list[torch.Tensor]:
    return [p.grad.clone() for p in module.parameters() if p.grad is not None]


def _assert_same(got: list[torch.Tensor], expected: list[torch.Tensor]) -> None:
    assert len(got) == len(expected) > 0
    for g, e in zip(got, expected, strict=True):
        torch.testing.assert_close(g, e)


def _batch(model):
    batch = model.replay_buffer.sample(64)
    n_real, n_sim = model.replay_buffer.split(64)
    assert (n_real, n_sim) == (32, 32)
    return batch, n_real


def test_td3_s_actor_gradient_is_its_loss_over_the_real_rows() -> None:
    model = _model(TD3)
    model.learn(80)
    hooks = attach_real_state_actor(model)
    batch, n_real = _batch(model)
    optimizer = model.actor.optimizer
    # SB3's own gradient, over the whole batch, is there when its step() calls the hook.
    (
        -model.critic.q1_forward(batch.observations, model.actor(batch.observations)).mean()
    ).backward()
    whole = _grads(model.actor)
    hooks.on_actor_step(optimizer, (), {})
    got = _grads(model.actor)
    optimizer.zero_grad()
    real = batch.observations[:n_real]
    (-model.critic.q1_forward(real, model.actor(real)).mean()).backward()
    _assert_same(got, _grads(model.actor))
    assert any(not torch.allclose(g, w) for g, w in zip(got, whole, strict=True))
    assert hooks.updates == 1


def test_sac_s_actor_and_entropy_gradients_are_their_losses_over_the_real_rows() -> None:
    model = _model(SAC)
    model.learn(80)
    hooks = attach_real_state_actor(model)
    batch, n_real = _batch(model)
    real = batch.observations[:n_real]
    alpha = torch.exp(model.log_ent_coef.detach()).clone()
    entropy = model.ent_coef_optimizer
    entropy.zero_grad()
    torch.manual_seed(3)
    hooks.on_entropy_step(entropy, (), {})
    got_entropy = model.log_ent_coef.grad.clone()
    with torch.no_grad():  # α moves by its step before the actor's: the hook kept it
        model.log_ent_coef.add_(1.0)
    model.actor.optimizer.zero_grad()
    torch.manual_seed(4)
    hooks.on_actor_step(model.actor.optimizer, (), {})
    got_actor = _grads(model.actor)

    entropy.zero_grad()
    with torch.no_grad():
        model.log_ent_coef.sub_(1.0)
        torch.manual_seed(3)
        _, log_prob = model.actor.action_log_prob(real)
    (-(model.log_ent_coef * (log_prob.reshape(-1, 1) + model.target_entropy)).mean()).backward()
    torch.testing.assert_close(got_entropy, model.log_ent_coef.grad)
    model.actor.optimizer.zero_grad()
    torch.manual_seed(4)
    actions, log_prob = model.actor.action_log_prob(real)
    min_q, _ = torch.min(torch.cat(model.critic(real, actions), dim=1), dim=1, keepdim=True)
    (alpha * log_prob.reshape(-1, 1) - min_q).mean().backward()
    _assert_same(got_actor, _grads(model.actor))


def test_without_simulated_rows_sb3_s_gradient_stays() -> None:
    model = _model(SAC, sim_ratio=0.0)
    model.learn(80)
    hooks = attach_real_state_actor(model)
    batch = model.replay_buffer.sample(64)
    assert model.replay_buffer.last_batch[2] == 0
    actions, log_prob = model.actor.action_log_prob(batch.observations)
    (log_prob.mean() - model.critic(batch.observations, actions)[0].mean()).backward()
    before = _grads(model.actor)
    hooks.on_actor_step(model.actor.optimizer, (), {})
    _assert_same(_grads(model.actor), before)
    assert hooks.updates == 0


@pytest.mark.parametrize("cls", [SAC, TD3])
def test_during_learning_every_actor_update_takes_the_real_rows(cls) -> None:
    model = _model(cls)
    model.learn(64)  # up to learning_starts: no update yet
    hooks = attach_real_state_actor(model)
    critic_before = [p.detach().clone() for p in model.critic.parameters()]
    model.learn(100, reset_num_timesteps=False)
    actor_updates = model._n_updates // (model.policy_delay if cls is TD3 else 1)
    assert hooks.updates == actor_updates > 0
    assert any(  # the critic still learns (from the whole batch)
        not torch.equal(a, b) for a, b in zip(critic_before, model.critic.parameters(), strict=True)
    )
    with pytest.raises(ValueError, match="has no actor optimizer"):
        attach_real_state_actor(object())  # type: ignore[arg-type]


def test_the_trainer_attaches_it_to_the_built_and_the_resumed_model(tmp_path, monkeypatch) -> None:
    _, sim = make_sim(tmp_path)
    cfg = _config(tmp_path, sim, real_budget=300, rollouts={**ROLLOUTS, "actor": "real"})
    updates = []
    crash_in_recompile(monkeypatch, cfg, seen=lambda t: updates.append(t.real_state_actor.updates))
    assert sum(updates) > 0
    resumed = Trainer(TrainConfig(env_id="Pendulum-v1", out=str(tmp_path / "run")), resume=True)
    assert resumed.run()["real_steps"] == 300
    assert resumed.config.rollouts.actor == "real"  # read back from config.json
    assert resumed.real_state_actor is not None and resumed.real_state_actor.model is resumed.model
    assert resumed.real_state_actor.updates > 0  # the loaded model's updates take it too


def test_it_is_refused_where_no_simulated_rows_can_come(tmp_path) -> None:
    _, sim = make_sim(tmp_path)
    with pytest.raises(InputError, match=r"the actor at real states only \(--rollout-actor real\)"):
        _config(tmp_path, sim, rollouts={**ROLLOUTS, "ratio": 0.0, "actor": "real"}).validate()
    with pytest.raises(InputError, match=r"actor: expected one of \['all', 'real'\], got 'sim'"):
        _config(tmp_path, sim, rollouts={**ROLLOUTS, "actor": "sim"})
