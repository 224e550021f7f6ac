"""Branched rollouts: they start at real replay states, step the current policy through the
simulator's rule, and a rollout cut at its horizon is not terminal."""

from __future__ import annotations

import numpy as np
import pytest
from stable_baselines3 import SAC, TD3
from stable_baselines3.common.vec_env import DummyVecEnv

from rehearsal_data.errors import InputError
from rehearsal_data.sim.artifact import SimArtifact
from rehearsal_data.sim.options import SimEnvConfig
from rehearsal_data.sim.tables import tables_of
from rehearsal_data.train.envs import make_gym_env
from rehearsal_data.train.replay import MixedReplayBuffer
from rehearsal_data.train.rollout_options import RolloutConfig, parse_horizon
from rehearsal_data.train.rollouts import Rollouts
from tests.train.trainer_helpers import make_sim

DELTA = SimEnvConfig(lookup="joint", next_obs="delta")


def _model(algo, env_id: str, ratio: float = 0.5):
    cls = {"sac": SAC, "td3": TD3}[algo]
    env = DummyVecEnv([lambda: make_gym_env(env_id)])
    return cls(
        "MlpPolicy",
        env,
        seed=0,
        device="cpu",
        replay_buffer_class=MixedReplayBuffer,
        replay_buffer_kwargs={"sim_ratio": ratio, "sim_size": 10_000},
    )


def _fill_real(model, artifact: SimArtifact, n: int) -> np.ndarray:
    """Put the artifact's first ``n`` transitions in the model's real buffer; returns their obs."""
    buf = model.replay_buffer
    for i in range(n):
        buf.add(
            artifact.obs[i][None], artifact.next_obs[i][None], np.zeros((1, buf.action_dim)),
            np.array([artifact.reward[i]]), np.array([False]), [{}],
        )  # fmt: skip
    return np.asarray(artifact.obs[:n])


def test_rollouts_start_at_recent_replay_states_and_step_the_current_policy(tmp_path) -> None:
    _, sim = make_sim(tmp_path)
    artifact = SimArtifact.load(sim)
    model = _model("td3", "Pendulum-v1")
    real = _fill_real(model, artifact, 300)
    cfg = RolloutConfig(count=200, horizon="1", recent_n=20, noise=0.0)
    stats = Rollouts(tables_of(artifact), DELTA, cfg, seed=0).run(
        model, model.replay_buffer, lambda o: np.asarray(o, np.float32), horizon=1
    )
    sim_buf = model.replay_buffer.simulated
    n = sim_buf.size()
    assert n == stats.transitions == stats.started > 0
    starts = sim_buf.observations[:n, 0]
    recent = real[-20:].astype(np.float32)
    # Every start is one of the 20 most recent real states, and they are drawn among them.
    assert all((np.abs(recent - s).max(axis=1) < 1e-6).any() for s in starts)
    assert len(np.unique(starts, axis=0)) > 5
    # TD3 with no rollout noise: the stored action is the current actor's, in [-1, 1] units.
    actor, _ = model.policy.predict(starts, deterministic=True)
    np.testing.assert_allclose(sim_buf.actions[:n, 0], model.policy.scale_action(actor), atol=1e-5)


@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_a_rollout_cut_at_its_horizon_is_not_terminal(tmp_path, algo) -> None:
    _, sim = make_sim(tmp_path)  # Pendulum never terminates
    artifact = SimArtifact.load(sim)
    model = _model(algo, "Pendulum-v1")
    _fill_real(model, artifact, 200)
    cfg = RolloutConfig(count=64, horizon="3")
    stats = Rollouts(tables_of(artifact), DELTA, cfg, seed=1).run(
        model, model.replay_buffer, lambda o: np.asarray(o, np.float32), horizon=3
    )
    sim_buf = model.replay_buffer.simulated
    assert stats.terminated == 0 and sim_buf.dones.sum() == 0
    # Every rollout runs its 3 steps unless it reaches a dead end (kept, then stopped).
    assert stats.started * 3 - 2 * stats.dead_ends <= stats.transitions <= stats.started * 3
    assert stats.transitions == sim_buf.size() > 0


def test_a_stored_termination_ends_the_rollout_as_terminal(tmp_path) -> None:
    _, sim = make_sim(tmp_path, env_id="InvertedPendulum-v5", steps=1500, cells=20)
    artifact = SimArtifact.load(sim)
    assert artifact.terminated.any()
    model = _model("sac", "InvertedPendulum-v5")
    _fill_real(model, artifact, 1500)
    cfg = RolloutConfig(count=500, horizon="20")
    stats = Rollouts(tables_of(artifact), DELTA, cfg, seed=0).run(
        model, model.replay_buffer, lambda o: np.asarray(o, np.float32), horizon=20
    )
    assert stats.terminated > 0
    assert model.replay_buffer.simulated.dones.sum() == stats.terminated


def _rollout(tmp_path, sim_config: SimEnvConfig, cfg: RolloutConfig):
    """One round of 5-step rollouts of an untrained SAC on Pendulum's artifact."""
    _, sim = make_sim(tmp_path)
    artifact = SimArtifact.load(sim)
    model = _model("sac", "Pendulum-v1")
    _fill_real(model, artifact, 200)
    stats = Rollouts(tables_of(artifact), sim_config, cfg, 0).run(
        model, model.replay_buffer, lambda o: np.asarray(o, np.float32), horizon=5
    )
    return stats, model.replay_buffer.simulated


def test_max_uncertainty_drops_the_uncertain_steps(tmp_path) -> None:
    stats, kept = _rollout(tmp_path, DELTA, RolloutConfig(count=200, max_uncertainty=0.0))
    assert stats.dropped > 0 and stats.transitions == kept.size()
    assert stats.transitions < stats.started * 5


def test_max_distance_ends_rollouts_where_the_state_leaves_the_data(tmp_path) -> None:
    uncut, _ = _rollout(tmp_path / "a", DELTA, RolloutConfig(count=200))
    assert uncut.dropped == 0 and uncut.mean_distance > 0
    limit = 0.5 * uncut.mean_distance
    cut, kept = _rollout(tmp_path / "b", DELTA, RolloutConfig(count=200, max_distance=limit))
    assert cut.dropped > 0 and cut.transitions == kept.size() < uncut.transitions
    assert cut.mean_distance <= limit
    # The same cut as u made of the stitch distance alone, whatever u's weights are.
    stitch_u = SimEnvConfig(lookup="joint", next_obs="delta", uncertainty_weights=(0, 0, 0, 1))
    same, same_kept = _rollout(
        tmp_path / "c", stitch_u, RolloutConfig(count=200, max_uncertainty=limit)
    )
    assert (same.transitions, same.dropped) == (cut.transitions, cut.dropped)
    n = kept.size()
    np.testing.assert_array_equal(same_kept.observations[:n], kept.observations[:n])
    np.testing.assert_array_equal(same_kept.rewards[:n], kept.rewards[:n])


def test_horizon_schedules() -> None:
    assert parse_horizon("5") == (5, 5, 0, 0)
    mbpo = RolloutConfig(horizon="1, 15, 20000, 100000")
    assert mbpo.horizon == "1,15,20000,100000"
    assert [mbpo.horizon_at(s) for s in (0, 20_000, 60_000, 100_000, 200_000)] == [1, 1, 8, 15, 15]
    assert mbpo.sim_size == 20 * 1000 * 15
    with pytest.raises(InputError, match=r"option horizon: expected H .* got '0'"):
        RolloutConfig(horizon="0")
    with pytest.raises(InputError, match=r"option horizon: .* got '1,5,100,100'"):
        RolloutConfig(horizon="1,5,100,100")
    with pytest.raises(InputError, match=r"option ratio: expected a share in \[0, 1\), got 1"):
        RolloutConfig(ratio=1)
    with pytest.raises(InputError, match="option every: expected an integer >= 1, got 0"):
        RolloutConfig(every=0)
    with pytest.raises(InputError, match="option max_distance: expected a number >= 0 or none"):
        RolloutConfig(max_distance=-0.1)
    assert RolloutConfig(max_distance=0).max_distance == 0
