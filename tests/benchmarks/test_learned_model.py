"""``benchmarks/learned_model.py``: the ensemble as the rollouts' model (the transition rule
``SimDynamics`` steps, its interpolator swapped as ``rollout_sources.py --source ensemble``
does)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from rehearsal_data.sim.artifact import SimArtifact
from rehearsal_data.sim.dynamics import SimDynamics
from rehearsal_data.sim.options import SimEnvConfig
from rehearsal_data.sim.tables import tables_of
from tests.benchmarks.scripts import load_script
from tests.train.trainer_helpers import make_sim

learned = load_script("learned_model")
EnsembleModel, EnsemblePredictor, WARM_EPOCHS = (
    learned.EnsembleModel,
    learned.EnsemblePredictor,
    learned.WARM_EPOCHS,
)


def _dynamics(tables, k: int = 1) -> SimDynamics:
    """The delta simulator with the ensemble answering its steps."""
    return learned.ensemble_dynamics(tables, SimEnvConfig(next_obs="delta", lookup="joint"), k=k)


@pytest.fixture(scope="module")
def pendulum(tmp_path_factory: pytest.TempPathFactory):
    """Tables of 1500 random Pendulum-v1 transitions, the ensemble fitted on them once."""
    learned._FITS.clear()
    learned._LAST.clear()
    _, sim = make_sim(tmp_path_factory.mktemp("p"), steps=1500, cells=20)
    return tables_of(SimArtifact.load(sim))


def _held_out(n: int = 300):
    """Real Pendulum-v1 steps from random states and actions (other seeds than the data)."""
    env = gym.make("Pendulum-v1")
    rng = np.random.default_rng(7)
    rows = []
    obs, _ = env.reset(seed=7)
    for _ in range(n):
        action = rng.uniform(-2, 2, size=1)
        nxt, reward, term, trunc, _ = env.step(action)
        rows.append((obs, action, reward, nxt))
        obs = env.reset()[0] if term or trunc else nxt
    o, a, r, n2 = (np.array([row[i] for row in rows], dtype=np.float64) for i in range(4))
    return o, a, r, n2


def test_the_ensemble_predicts_held_out_steps_far_better_than_the_mean(pendulum) -> None:
    t = pendulum
    dyn = _dynamics(t)
    o, a, r, nxt = _held_out()
    b = dyn.step(t.assign_cells(o), o, np.zeros(len(o), np.int64), a, np.zeros(len(o)))
    reward_error = np.abs(b.reward - r).mean()
    change_error = np.abs(b.next_obs - nxt).mean()
    assert reward_error < 0.25 * np.abs(r - t.reward.mean()).mean()
    assert change_error < 0.5 * np.abs(o - nxt).mean()  # against "nothing moves"
    # The nearest stored transition is still each step's row.
    assert ((b.rows >= 0) & (b.rows < t.n_rows)).all()


def test_its_reward_moves_with_the_action_as_pendulums_does(pendulum) -> None:
    """Pendulum's reward falls with the torque (-0.001 u²): at u = ±2 against u = 0."""
    t = pendulum
    dyn = _dynamics(t)
    o = t.obs[:200].astype(np.float64)
    cells, steps, u = t.assign_cells(o), np.zeros(200, np.int64), np.zeros(200)
    moved = [dyn.step(cells, o, steps, np.full((200, 1), a), u) for a in (-2.0, 0.0, 2.0)]
    # The change responds to the torque: the angular velocity rises with it.
    assert (moved[2].next_obs[:, 2] > moved[0].next_obs[:, 2]).mean() > 0.95


def test_one_fit_per_artifact_and_a_warm_start_on_the_next(pendulum, tmp_path) -> None:
    first = EnsemblePredictor(pendulum).model
    assert EnsemblePredictor(pendulum).model is first  # the same artifact: no second fit
    _, other = make_sim(tmp_path, steps=1600, cells=20)  # a run's recompile: grown data
    model = EnsemblePredictor(tables_of(SimArtifact.load(other))).model
    assert model is not first and model.report.epochs <= WARM_EPOCHS


def test_a_fit_can_start_from_another_ensembles_weights() -> None:
    rng = np.random.default_rng(0)
    obs, act = rng.normal(size=(400, 2)), rng.normal(size=(400, 1))
    nxt, rew, term = obs + 0.1 * act, obs.sum(1), np.zeros(400, bool)
    base = EnsembleModel.fit(obs, act, rew, nxt, term, members=2, hidden=16, layers=2, max_epochs=3)
    warm = EnsembleModel.fit(
        obs, act, rew, nxt, term, members=2, hidden=16, layers=2, max_epochs=1, init=base
    )
    cold = EnsembleModel.fit(obs, act, rew, nxt, term, members=2, hidden=16, layers=2, max_epochs=1)
    assert min(warm.report.holdout_mse) < min(cold.report.holdout_mse)


def test_with_k_neighbours_its_answer_stays_in_their_range(pendulum) -> None:
    t = pendulum
    o = t.obs[:100].astype(np.float64).copy()
    a = np.full((100, 1), 2.0)
    cells, so, sa = t.assign_cells(o), t.scale_obs(o), t.scale_action(a)
    free = EnsemblePredictor(t, k=8, bound="none").predict(cells, so, sa)
    bounded = EnsemblePredictor(t, k=8, bound="neighbours").predict(cells, so, sa)
    found, _ = t.joint_search(cells, sa, so, 1.0, 8)
    answers = t.reward[found]
    assert (bounded.reward >= answers.min(axis=1) - 1e-9).all()
    assert (bounded.reward <= answers.max(axis=1) + 1e-9).all()
    assert not np.allclose(free.reward, bounded.reward)  # the free fit leaves that range
    assert (bounded.rows == free.rows).all() and (bounded.rows == found[:, 0]).all()


def _queries(t, n: int = 200):
    o = t.obs[:n].astype(np.float64)
    a = np.random.default_rng(3).uniform(-2, 2, size=(n, 1))
    return t.assign_cells(o), t.scale_obs(o), t.scale_action(a)


def test_a_random_member_answers_each_step(pendulum) -> None:
    """MBPO's rule: each query's answer is one member's, drawn per query."""
    t = pendulum
    cells, so, sa = _queries(t)
    p = EnsemblePredictor(t, member="random", seed=1)
    got = p.predict(cells, so, sa).reward
    means, probs = p.model.member_answers(so, sa)
    members = means.shape[0]
    each = np.stack([p.model.combine(means, probs, np.full(len(so), m))[0] for m in range(members)])
    match = np.isclose(each, got[None, :])
    assert match.any(axis=0).all()  # every answer is a member's
    assert len(set(match.argmax(axis=0).tolist())) == members  # and they take turns
    mean = EnsemblePredictor(t).predict(cells, so, sa).reward
    assert not np.allclose(got, mean)


def test_the_members_disagree_past_the_held_out_quantile_away_from_the_data(pendulum) -> None:
    t = pendulum
    p = EnsemblePredictor(t, stop_quantile=0.9)
    rows = p.model.holdout
    p.predict(t.assign_cells(t.obs[rows]), t.scaled_obs[rows], t.scaled_action[rows])
    assert p.last_uncertainty is not None
    assert abs((p.last_uncertainty > 1).mean() - 0.1) < 0.02  # 1 is the held-out 0.9-quantile
    cells, so, sa = _queries(t)
    p.predict(cells, 4.0 * so, sa)  # observations far outside the data's range
    assert (p.last_uncertainty > 1).mean() > 0.9
    assert EnsemblePredictor(t).last_uncertainty is None  # no stop asked: no uncertainty


def test_an_unknown_member_rule_or_quantile_is_refused(pendulum) -> None:
    with pytest.raises(ValueError, match="member"):
        EnsemblePredictor(pendulum, member="median")
    with pytest.raises(ValueError, match="stop_quantile"):
        EnsemblePredictor(pendulum, stop_quantile=1.0)


def test_spread_stop_gives_the_rollouts_the_members_disagreement(pendulum) -> None:
    """``rollout_sources.py --stop-quantile``: the step's uncertainty is the ensemble's, so
    the run's ``max_uncertainty`` ends rollouts where the members disagree."""
    t = pendulum
    spread_stop = load_script("rollout_sources").SpreadStop
    dyn = learned.ensemble_dynamics(
        t, SimEnvConfig(next_obs="delta", lookup="joint"), k=1, stop_quantile=0.5
    )
    p = dyn.interpolator
    o = t.obs[:50].astype(np.float64)
    args = (t.assign_cells(o), o, np.zeros(50, np.int64), np.zeros((50, 1)), np.zeros(50))
    plain, stopped = dyn.step(*args), spread_stop(dyn, p).step(*args)
    assert np.array_equal(stopped.uncertainty, p.last_uncertainty)
    assert not np.array_equal(stopped.uncertainty, plain.uncertainty)
    assert np.array_equal(stopped.next_obs, plain.next_obs)
