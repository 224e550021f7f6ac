"""The conservative critic term (COMBO's) on SB3's SAC and TD3: the gradient it adds is
beta × (mean Q at simulated states − mean Q of real pairs), on the batch SB3 drew; it adds
nothing without simulated rows; it lowers Q at simulated states against real ones; and
the trainer attaches it to the built and the resumed model."""

from __future__ import annotations

import csv

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import SAC, TD3

from rehearsal_data.errors import InputError
from rehearsal_data.train.config import TrainConfig
from rehearsal_data.train.conservative import ConservativeTerm, attach_conservative
from rehearsal_data.train.replay import MixedReplayBuffer
from rehearsal_data.train.trainer import Trainer, train
from tests.train.test_offpolicy import ROLLOUTS, _config
from tests.train.trainer_helpers import crash_in_recompile, make_sim


def _model(cls, sim_ratio=0.5, seed=0):
    """A model on Pendulum-v1 whose simulated buffer holds 500 random transitions, its
    next states and rewards shifted far from the real env's (an optimistic model)."""
    env = gym.make("Pendulum-v1")
    model = cls(
        "MlpPolicy",
        env,
        replay_buffer_class=MixedReplayBuffer,
        replay_buffer_kwargs={"sim_ratio": sim_ratio, "sim_size": 1000},
        learning_starts=64,
        batch_size=64,
        seed=seed,
    )
    rng = np.random.default_rng(seed)
    obs = rng.uniform(-1, 1, (500, 3)).astype(np.float32)
    model.replay_buffer.simulated.extend(
        obs, obs + 0.5, rng.uniform(-1, 1, (500, 1)), np.full(500, 5.0), np.zeros(500, bool)
    )
    return model


def _critic_grads(model) -> list[torch.Tensor]:
    return [p.grad.clone() for p in model.critic.parameters() if p.grad is not None]


def test_the_hook_adds_beta_times_the_gap_s_gradient_on_the_batch_sb3_drew() -> None:
    model = _model(TD3)  # a deterministic actor: the gap can be computed again exactly
    model.learn(80)  # SB3's buffers, logger and a few updates
    term = attach_conservative(model, 2.0)
    buffer = model.replay_buffer
    batch = buffer.sample(64)
    n_real, n_sim = buffer.split(64)
    assert buffer.last_batch is not None and buffer.last_batch[1:] == (n_real, n_sim) == (32, 32)
    optimizer = model.critic.optimizer
    optimizer.zero_grad()
    model.actor.optimizer.zero_grad()
    term(optimizer, (), {})  # as optimizer.step() calls it, before stepping
    added = _critic_grads(model)
    assert all(p.grad is None for p in model.actor.parameters())  # only the critic moves
    optimizer.zero_grad()
    sim_obs = batch.observations[n_real:]
    with torch.no_grad():
        actions = model.actor(sim_obs)
    q_sim = torch.cat(model.critic(sim_obs, actions), dim=1).mean(dim=0)
    q_real = torch.cat(
        model.critic(batch.observations[:n_real], batch.actions[:n_real]), dim=1
    ).mean(dim=0)
    (2.0 * (q_sim - q_real).sum()).backward()
    expected = _critic_grads(model)
    assert len(added) == len(expected) > 0
    for a, e in zip(added, expected, strict=True):
        torch.testing.assert_close(a, e)
    assert term.updates == 1
    gap = term.take_gap()
    assert gap == pytest.approx(float((q_sim - q_real).mean().detach()), rel=1e-5)
    assert term.take_gap() is None and term.updates == 0  # taken: counting starts again


def test_without_simulated_rows_the_term_adds_nothing() -> None:
    model = _model(SAC, sim_ratio=0.0)
    model.learn(80)
    term = attach_conservative(model, 5.0)
    model.replay_buffer.sample(64)
    assert model.replay_buffer.last_batch[2] == 0
    optimizer = model.critic.optimizer
    optimizer.zero_grad()
    term(optimizer, (), {})
    assert _critic_grads(model) == [] and term.updates == 0
    with pytest.raises(ValueError, match="beta: expected a number > 0"):
        attach_conservative(model, 0.0)


def test_it_lowers_q_at_simulated_states_against_real_ones_during_learning() -> None:
    gaps = {}
    for beta in (0.0, 5.0):
        model = _model(SAC, seed=1)
        if beta:
            attach_conservative(model, beta)
        model.learn(400)
        measure = ConservativeTerm(model, 1.0)  # measures the gap, attached to nothing
        values = []
        for _ in range(20):
            model.replay_buffer.sample(256)
            values.append(float(measure.gap().detach()) / 2)  # per head
        gaps[beta] = np.mean(values)
    # The simulated buffer pays 5 a step (Pendulum's real rewards are <= 0): unpenalized,
    # the critic rates the simulated states higher than the real ones.
    assert gaps[0.0] > 0
    assert gaps[5.0] < gaps[0.0] - 1.0


def test_the_trainer_attaches_it_to_the_built_and_the_resumed_model(tmp_path, monkeypatch) -> None:
    _, sim = make_sim(tmp_path)
    cfg = _config(tmp_path, sim, real_budget=300, rollouts={**ROLLOUTS, "conservative": 1.0})
    updates = []
    crash_in_recompile(monkeypatch, cfg, seen=lambda t: updates.append(t.conservative.updates))
    assert sum(updates) > 0  # the built model's critic updates added the term
    resumed = Trainer(TrainConfig(env_id="Pendulum-v1", out=str(tmp_path / "run")), resume=True)
    summary = resumed.run()
    assert summary["real_steps"] == 300
    assert resumed.config.rollouts.conservative == 1.0  # read back from config.json
    assert resumed.conservative is not None and resumed.conservative.model is resumed.model
    # The loaded model's updates add it too: the phase it trained has the mean gap. (The
    # phase the crash cut off is not trained again: its real steps were recorded.)
    with open(tmp_path / "run" / "metrics.csv", newline="") as fh:
        rows = {r["phase"]: r for r in csv.DictReader(fh) if r["kind"] == "real"}
    assert np.isfinite(float(rows["0"]["conservative_gap"]))  # the first process's
    assert np.isfinite(float(rows["2"]["conservative_gap"]))  # the resumed one's


def test_without_the_term_metrics_have_no_gap(tmp_path) -> None:
    _, sim = make_sim(tmp_path)
    train(_config(tmp_path, sim, real_budget=300))
    with open(tmp_path / "run" / "metrics.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert rows and all(r["conservative_gap"] == "" for r in rows)


def test_it_is_refused_where_no_simulated_rows_can_come(tmp_path) -> None:
    _, sim = make_sim(tmp_path)
    with pytest.raises(
        InputError, match=r"conservative critic term 1.0 \(--rollout-conservative\)"
    ):
        _config(tmp_path, sim, rollouts={**ROLLOUTS, "ratio": 0.0, "conservative": 1.0}).validate()
    with pytest.raises(InputError, match="conservative: expected a number >= 0, got -1"):
        _config(tmp_path, sim, rollouts={**ROLLOUTS, "conservative": -1})
