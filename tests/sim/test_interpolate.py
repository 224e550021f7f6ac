"""Interpolating lookups (``combine``): answers computed by hand on a three-transition line
world, then through the env, the vector env and eval-sim."""

from __future__ import annotations

import re

import numpy as np
import pytest
from gymnasium import spaces

from rehearsal_data.errors import InputError
from rehearsal_data.sim import interpolate
from rehearsal_data.sim.env import RehearsalEnv
from rehearsal_data.sim.fidelity import evaluate_fidelity
from rehearsal_data.sim.interpolate import Interpolator
from rehearsal_data.sim.options import SimEnvConfig
from tests.sim.simenv_helpers import line_tables

# Cell 1 of the line world (cell = round(obs), identity scaling) holds three transitions
# whose reward and change are exactly linear in the action: r = 1 + 2a, Δ = a.
#   A: o = 1.0, a = 0.0, r = 1, Δ = 0
#   B: o = 1.0, a = 0.5, r = 2, Δ = 0.5
#   C: o = 1.2, a = -0.5, r = 0, Δ = -0.5
CELL = [
    (1.0, 0.0, 1.0, 1.0, False, 0, 0),
    (1.0, 0.5, 2.0, 1.5, False, 0, 1),
    (1.2, -0.5, 0.0, 0.7, False, 1, 0),
]


def tables(terminated: tuple[bool, bool, bool] = (False, False, False)):
    rows = [(*t[:4], term, *t[5:]) for t, term in zip(CELL, terminated, strict=True)]
    return line_tables(rows, n_cells=3)


def ask(model: Interpolator, obs: float, action: float) -> interpolate.Prediction:
    return model.predict(np.array([1]), np.array([[obs]]), np.array([[action]]))


def row_of(t, action: float) -> int:
    return int(np.flatnonzero(t.action[:, 0] == action)[0])


def test_weighted_is_the_inverse_distance_mean_of_the_k_nearest() -> None:
    t = tables()
    # From (o, a) = (1.0, 0.8), joint distances: B 0.3, A 0.8, C √(1.3² + 0.2²) ≈ 1.315.
    # k = 2 keeps B and A with weights (1/0.3², 1/0.8²) / sum = (64/73, 9/73).
    p = ask(Interpolator(t, "weighted", k=2, lookup="joint"), 1.0, 0.8)
    assert p.reward[0] == pytest.approx(64 / 73 * 2 + 9 / 73 * 1)  # 137/73
    assert p.change[0, 0] == pytest.approx(64 / 73 * 0.5)  # 32/73
    assert p.rows[0] == row_of(t, 0.5) and p.action_distance[0] == pytest.approx(0.3)
    assert p.neighbours[0] == 2 and not p.fitted[0] and not p.terminated[0]


def test_weighted_exact_match_takes_all_the_weight() -> None:
    p = ask(Interpolator(tables(), "weighted", k=3, lookup="joint"), 1.0, 0.5)
    assert p.reward[0] == pytest.approx(2.0) and p.change[0, 0] == pytest.approx(0.5)


def test_linear_fit_recovers_linear_data_and_moves_with_the_action() -> None:
    # Three points, three parameters (intercept, slope in a, slope in o): exact at λ = 0,
    # also outside the stored actions when unbounded (0.8 and 0.9 extrapolate beyond B's 0.5).
    model = Interpolator(tables(), "linear", k=3, lookup="joint", ridge=0.0, bound="none")
    for action in (0.2, 0.8, 0.9):
        p = ask(model, 1.0, action)
        assert p.fitted[0]
        assert p.reward[0] == pytest.approx(1 + 2 * action)
        assert p.change[0, 0] == pytest.approx(action)
    # Copying the nearest answers 0.8 and 0.9 alike (B's reward 2).
    weighted = Interpolator(tables(), "weighted", k=1, lookup="joint")
    assert ask(weighted, 1.0, 0.8).reward[0] == ask(weighted, 1.0, 0.9).reward[0] == 2.0


def test_linear_fit_is_bounded_by_its_neighbours_answers() -> None:
    # The same fit, bounded (the default): within the neighbours' rewards [0, 2] and
    # changes [-0.5, 0.5] it is the fit itself, and it still moves with the action;
    # past B's action 0.5 it stays at the most any neighbour answered.
    model = Interpolator(tables(), "linear", k=3, lookup="joint", ridge=0.0)
    inside = [ask(model, 1.0, a) for a in (-0.2, 0.2, 0.4)]
    assert [p.reward[0] for p in inside] == pytest.approx([0.6, 1.4, 1.8])
    assert [p.change[0, 0] for p in inside] == pytest.approx([-0.2, 0.2, 0.4])
    for action in (0.8, 0.9, 5.0):
        p = ask(model, 1.0, action)
        assert p.fitted[0]
        assert p.reward[0] == pytest.approx(2.0) and p.change[0, 0] == pytest.approx(0.5)
    low = ask(model, 1.0, -3.0)
    assert low.reward[0] == pytest.approx(0.0) and low.change[0, 0] == pytest.approx(-0.5)


def test_linear_ridge_shrinks_the_slope_by_hand() -> None:
    # k = 2 by action alone: B (0.3 away) and A (0.8), weights 64/73 and 9/73. Offsets
    # from a = 0.8: x_B = -0.3, x_A = -0.8, weighted mean x̄ = -26.4/73; centred Gram
    # 144/73², and the cross term with the reward 288/73². Slope 288 / (144 + 73²·λ), the
    # value at the query ȳ - x̄·slope = 137/73 + 26.4/73 · slope. Both rows start at
    # o = 1.0 = the query's, so the observation input is 0 and adds λ on its own axis only.
    # Unbounded: the fit's own value (2.6 lies above both neighbours' rewards).
    t = tables()
    exact = ask(Interpolator(t, "linear", k=2, lookup="action", ridge=0.0, bound="none"), 1.0, 0.8)
    assert not exact.fitted[0]  # the observation axis is degenerate without a ridge
    assert exact.reward[0] == pytest.approx(137 / 73)  # so: the weighted mean
    action_only = Interpolator(
        t, "linear", k=2, lookup="action", joint_obs_weight=0.0, ridge=0.0, bound="none"
    )
    p = ask(action_only, 1.0, 0.8)
    assert p.fitted[0] and p.reward[0] == pytest.approx(137 / 73 + 26.4 / 73 * 2)  # 2.6
    p = ask(
        Interpolator(t, "linear", k=2, lookup="action", ridge=144 / 73**2, bound="none"), 1.0, 0.8
    )
    assert p.fitted[0] and p.reward[0] == pytest.approx(137 / 73 + 26.4 / 73 * 1)
    assert p.change[0, 0] == pytest.approx(32 / 73 + 26.4 / 73 * 0.5)  # Δ's slope 1 → 0.5
    # A huge ridge leaves the weighted mean.
    p = ask(Interpolator(t, "linear", k=2, lookup="action", ridge=1e12, bound="none"), 1.0, 0.8)
    assert p.reward[0] == pytest.approx(137 / 73)


def test_a_single_neighbour_falls_back_to_it() -> None:
    t = line_tables([(1.0, 0.5, 2.0, 1.5, False, 0, 0), (2.0, 0.0, 9.0, 2.0, False, 0, 1)])
    p = ask(Interpolator(t, "linear", k=4, lookup="joint"), 1.0, -0.3)
    assert p.neighbours[0] == 1 and not p.fitted[0]
    assert p.reward[0] == 2.0 and p.change[0, 0] == pytest.approx(0.5)


@pytest.mark.parametrize(
    ("terminated", "expected"),
    [((False, True, False), True), ((True, False, False), False), ((True, True, False), True)],
)
def test_termination_is_a_weighted_vote(terminated, expected) -> None:
    # Weights from (1.0, 0.8), k = 2: B 64/73, A 9/73 (C not among the two).
    p = ask(Interpolator(tables(terminated), "weighted", k=2, lookup="joint"), 1.0, 0.8)
    assert bool(p.terminated[0]) is expected


def test_batches_split_into_passes_answer_as_one(monkeypatch) -> None:
    model = Interpolator(tables(), "linear", k=3, lookup="joint", ridge=0.01)
    actions = np.linspace(-1, 1, 11)[:, None]
    obs = np.linspace(0.6, 1.4, 11)[:, None]
    cells = np.ones(11, dtype=np.int64)
    whole = model.predict(cells, obs, actions)
    monkeypatch.setattr(interpolate, "_PAIRS_PER_PASS", 6)  # 2 queries a pass
    split = model.predict(cells, obs, actions)
    np.testing.assert_array_equal(split.reward, whole.reward)
    np.testing.assert_array_equal(split.change, whole.change)
    np.testing.assert_array_equal(split.rows, whole.rows)


# ---------------------------------------------------------------- the option, end to end
def env_tables():
    # The three rows of cell 1, plus one in cell 2 so that a step into it goes on.
    return line_tables([*CELL, (2.0, 0.0, 5.0, 2.0, False, 2, 0)], n_cells=3)


LINEAR = {"combine": "linear", "k": 3, "linear_ridge": 0.0, "next_obs": "delta", "lookup": "joint"}


def test_the_env_steps_by_the_fit_and_responds_to_the_action() -> None:
    t = env_tables()
    start = {"start": "states", "start_states": np.array([[1.0]])}
    env = RehearsalEnv(t, **start, **LINEAR, linear_bound="none")
    env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(np.array([0.8]))
    assert reward == pytest.approx(2.6) and obs.tolist() == [pytest.approx(1.8)]
    assert info["row"] == row_of(t, 0.5) and info["action_distance"] == pytest.approx(0.3)
    assert info["next_cell"] == 2 and not terminated and not truncated
    env.reset(seed=0)
    assert env.step(np.array([0.6]))[1] == pytest.approx(2.2)
    # Bounded (the default): within the neighbours' answers it responds as the fit does,
    # past them it stays at the most they answered (B's reward 2 and change 0.5).
    bounded = RehearsalEnv(t, **start, **LINEAR)
    answers = []
    for action in (0.2, 0.4, 0.8):
        bounded.reset(seed=0)
        obs, reward, *_ = bounded.step(np.array([action]))
        answers.append((reward, float(obs[0])))
    assert answers == [pytest.approx(a) for a in [(1.4, 1.2), (1.8, 1.4), (2.0, 1.5)]]
    # The nearest-neighbour lookup answers both actions with B's reward.
    copy = RehearsalEnv(t, start="states", start_states=np.array([[1.0]]), lookup="joint")
    rewards = []
    for action in (0.8, 0.6):
        copy.reset(seed=0)
        rewards.append(copy.step(np.array([action]))[1])
    assert rewards == [2.0, 2.0]


@pytest.mark.parametrize(("combine", "same_for_every_seed"), [("draw", False), ("linear", True)])
def test_combining_draws_nothing(combine, same_for_every_seed) -> None:
    # From one start state, k = 3: "draw" picks one of A, B, C by the env's RNG, "linear"
    # answers the same whatever the seed.
    options = {**LINEAR, "combine": combine, "start": "states", "start_states": np.array([[1.0]])}
    rewards = set()
    for seed in range(8):
        env = RehearsalEnv(env_tables(), **options)
        env.reset(seed=seed)
        rewards.add(env.step(np.array([0.8]))[1])
    assert (len(rewards) == 1) is same_for_every_seed
    assert env.dynamics.random_steps is not same_for_every_seed


def test_eval_sim_scores_the_prediction() -> None:
    t = env_tables()

    def held(action: float) -> dict[str, np.ndarray]:  # a real step on the linear world
        return {
            "obs": np.array([[1.0]]),
            "action": np.array([[action]]),
            "reward": np.array([1 + 2 * action]),
            "next_obs": np.array([[1.0 + action]]),
            "terminated": np.array([False]),
            "episode_id": np.array([0]),
            "step": np.array([0]),
        }

    report = evaluate_fidelity(t, held(0.4), horizon=1, config=SimEnvConfig(**LINEAR))
    one = report["one_step"]
    assert report["options"]["linear_bound"] == "neighbours"
    assert one["reward_mae"]["sim"] == pytest.approx(0.0, abs=1e-12)
    assert one["next_obs_error"]["sim"] == pytest.approx(0.0, abs=1e-12)
    assert one["action_distance"]["sim"] == pytest.approx(0.1)
    nearest = SimEnvConfig(lookup="joint", next_obs="delta")
    one = evaluate_fidelity(t, held(0.4), horizon=1, config=nearest)["one_step"]
    assert one["reward_mae"]["sim"] == pytest.approx(0.2)  # B's 2 for 1.8
    assert one["next_obs_error"]["sim"] == pytest.approx(0.1)  # B's change 0.5 for 0.4
    # Past the neighbours (0.8 > B's 0.5) only the unbounded fit is exact.
    unbounded = SimEnvConfig(**LINEAR, linear_bound="none")
    one = evaluate_fidelity(t, held(0.8), horizon=1, config=unbounded)["one_step"]
    assert one["reward_mae"]["sim"] == pytest.approx(0.0, abs=1e-12)
    one = evaluate_fidelity(t, held(0.8), horizon=1, config=SimEnvConfig(**LINEAR))["one_step"]
    assert one["reward_mae"]["sim"] == pytest.approx(0.6)  # bounded at B's 2 for 2.6


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (
            {"combine": "linear", "k": 8},
            "option combine: 'linear' predicts a change of the observation, so it needs "
            "next_obs=\"delta\", got next_obs='stored'",
        ),
        (
            {"combine": "weighted", "next_obs": "delta"},
            "option combine: 'weighted' combines the k nearest stored transitions: expected "
            "k >= 2, got k=1",
        ),
        ({"combine": "mean"}, "option combine: expected one of ['draw', 'weighted', 'linear']"),
        ({"linear_ridge": -1.0}, "option linear_ridge: expected a finite number >= 0.0, got -1.0"),
    ],
)
def test_bad_combinations_are_refused(options, message) -> None:
    with pytest.raises(InputError, match=re.escape(message)):
        SimEnvConfig(**options)


def test_discrete_actions_keep_the_draw() -> None:
    data = [(1.0, 0.0, 1.0, 1.0, False, 0, 0), (1.0, 1.0, 2.0, 2.0, False, 0, 1)]
    t = line_tables(data, action_space=spaces.Discrete(2))
    env = RehearsalEnv(t, combine="weighted", k=2, next_obs="delta")
    assert env.dynamics.interpolator is None and env.dynamics.random_steps
