"""RehearsalVectorEnv: batched, Gymnasium-1.x autoreset, equal to single envs step for step."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.vector import AutoresetMode

import rehearsal_data  # noqa: F401  (registers rehearsal/Sim-v0)
from rehearsal_data.errors import InputError
from rehearsal_data.sim.env import RehearsalEnv
from rehearsal_data.sim.vector_env import RehearsalVectorEnv
from tests.sim.simenv_helpers import compiled, line_tables, walk

DATA = (
    walk(0, [1.0, 1.0, 1.0, 1.0], 0)
    + walk(2, [-1.0, -1.0, 0.5, 0.5, 0.5], 1)
    + walk(1, [0.3, -0.7, 0.9, -0.2, 0.6, 0.8], 2)
)


@pytest.fixture
def line() -> object:
    return line_tables(DATA, max_episode_steps=6)


def discrete_line() -> object:
    data = [
        (x, a, 10 * x + a + 0.1 * e, float(np.clip(x + (a - 1), 0, 3)), False, e, s)
        for e in range(3)
        for s, (x, a) in enumerate([(0.0, 2.0), (1.0, 1.0), (1.0, 2.0), (2.0, 0.0), (1.0, 0.0)])
    ]
    return line_tables(data, action_space=spaces.Discrete(3))


OPTIONS = [
    {"start": "any", "k": 2, "horizon": 4},
    {"start": "episode_starts", "lookup": "joint"},
    {"start": "recent", "recent_n": 5, "pessimism": "penalty", "penalty_coef": 0.5},
    {"start": "any", "k": 3, "combine": "linear", "next_obs": "delta", "lookup": "joint"},
]


@pytest.mark.parametrize("options", OPTIONS)
def test_matches_single_envs_step_for_step(line, options) -> None:
    n, seed = 5, 11
    venv = RehearsalVectorEnv(n, artifact=line, **options)
    envs = [RehearsalEnv(line, **options) for _ in range(n)]
    vobs, _ = venv.reset(seed=seed)
    sobs = np.stack([env.reset(seed=seed + i)[0] for i, env in enumerate(envs)])
    np.testing.assert_array_equal(vobs, sobs)
    rng = np.random.default_rng(0)
    ended = np.zeros(n, dtype=bool)
    for _ in range(40):
        actions = rng.uniform(-1, 1, (n, 1)).astype(np.float32)
        vobs, vrew, vterm, vtrunc, vinfo = venv.step(actions)
        for i, env in enumerate(envs):
            if ended[i]:  # next-step autoreset: this step only resets sub-env i
                obs, info = env.reset()
                rew, term, trunc = 0.0, False, False
            else:
                obs, rew, term, trunc, info = env.step(actions[i])
                assert (
                    vinfo["row"][i] == info["row"] and vinfo["end_reason"][i] == info["end_reason"]
                )
            np.testing.assert_array_equal(vobs[i], obs)
            assert (vrew[i], vterm[i], vtrunc[i]) == (pytest.approx(rew), term, trunc)
            ended[i] = term or trunc
    assert venv.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP


def test_discrete_matches_single_envs() -> None:
    tables = discrete_line()
    n = 4
    venv = RehearsalVectorEnv(n, artifact=tables, start="any", horizon=3)
    envs = [RehearsalEnv(tables, start="any", horizon=3) for _ in range(n)]
    venv.reset(seed=3)
    for i, env in enumerate(envs):
        env.reset(seed=3 + i)
    rng = np.random.default_rng(1)
    ended = np.zeros(n, dtype=bool)
    for _ in range(25):
        actions = rng.integers(0, 3, n)
        vobs, vrew, *_ = venv.step(actions)
        for i, env in enumerate(envs):
            if ended[i]:
                obs, rew, ended[i] = env.reset()[0], 0.0, False
            else:
                obs, rew, term, trunc, _ = env.step(actions[i])
                ended[i] = term or trunc
            np.testing.assert_array_equal(vobs[i], obs)
            assert vrew[i] == pytest.approx(rew)


def test_discrete_lookup_split_into_bounded_passes_gives_the_same_steps(monkeypatch) -> None:
    from rehearsal_data.sim import dynamics

    tables = discrete_line()

    def trajectory() -> list[np.ndarray]:
        venv = RehearsalVectorEnv(16, artifact=tables, start="any")
        venv.reset(seed=5)
        rng, rows = np.random.default_rng(2), []
        for _ in range(12):
            rows.append(venv.step(rng.integers(0, 3, 16))[4]["row"].copy())
        return rows

    whole = trajectory()
    monkeypatch.setattr(dynamics, "MAX_SEGMENT_ROWS", 3)  # every pass a query or two
    np.testing.assert_array_equal(trajectory(), whole)


def test_a_lone_discrete_query_gets_the_segment_layouts_answer() -> None:
    # One sub-env takes a short cut through its cell's rows; it must pick the same row,
    # ties and fallbacks included, for every cell, action and uniform draw.
    tables = discrete_line()
    dyn = RehearsalVectorEnv(1, artifact=tables).dynamics
    rng = np.random.default_rng(0)
    for cell in np.flatnonzero(tables.counts > 0):
        for action in range(3):
            for u in rng.random(10):
                query = np.array([[float(action)]])
                single = dyn._single_discrete_lookup(int(cell), query, float(u))
                segment = dyn._discrete_lookup(np.array([cell]), query, np.array([u]))
                np.testing.assert_array_equal(single[0], segment[0])
                np.testing.assert_array_equal(single[1], segment[1])


@pytest.mark.parametrize("k", [1, 3])
@pytest.mark.parametrize("weight", [1.0, 0.25, 0.0])
def test_joint_lookup_is_the_nearest_in_scaled_state_and_action(line, k, weight) -> None:
    # The FAISS joint index against the definition, d² = |a − aᵢ|² + w·|o − oᵢ|², brute force.
    rng = np.random.default_rng(1)
    n = 40
    cells = rng.choice(np.flatnonzero(line.counts > 0), n)
    obs = line.obs[rng.integers(len(line.obs), size=n)] + rng.normal(0, 0.2, (n, 1))
    actions = rng.uniform(-1, 1, (n, 1))
    qa, qo = line.scale_action(actions), line.scale_obs(obs)
    rows, dist = line.joint_search(cells, qa, qo, weight, k)
    for i, c in enumerate(cells):
        lo, hi = line.cell_offsets[c], line.cell_offsets[c + 1]
        d2 = ((line.scaled_action[lo:hi] - qa[i]) ** 2).sum(1)
        d2 += weight * ((line.scaled_obs[lo:hi] - qo[i]) ** 2).sum(1)
        found = rows[i][rows[i] >= 0]
        assert len(found) == min(k, hi - lo)
        np.testing.assert_allclose(
            dist[i][: len(found)], np.sort(np.sqrt(d2))[: len(found)], atol=1e-5
        )
        np.testing.assert_allclose(np.sqrt(d2[found - lo]), dist[i][: len(found)], atol=1e-5)


def test_one_index_query_per_batch(line, monkeypatch) -> None:
    venv = RehearsalVectorEnv(64, artifact=line, start="any")
    calls = []
    search = line._search
    monkeypatch.setattr(line, "_search", lambda c, a, k: calls.append(len(c)) or search(c, a, k))
    venv.reset(seed=0)
    for _ in range(5):
        venv.step(np.zeros((64, 1), dtype=np.float32))
    assert len(calls) == 5 and max(calls) <= 64


def test_same_step_autoreset_hands_over_the_final_observation(line) -> None:
    venv = RehearsalVectorEnv(3, artifact=line, autoreset_mode="SameStep", start="any", horizon=2)
    single = [RehearsalEnv(line, start="any", horizon=2) for _ in range(3)]
    venv.reset(seed=0)
    for i, env in enumerate(single):
        env.reset(seed=i)
    actions = np.full((3, 1), 0.5, dtype=np.float32)
    venv.step(actions)
    for env in single:
        env.step(actions[0])
    obs, _, terminated, truncated, info = venv.step(actions)
    assert (terminated | truncated).all() and info["_final_obs"].all()
    for i, env in enumerate(single):
        final, _, term, trunc, single_info = env.step(actions[0])
        assert (term, trunc) == (terminated[i], truncated[i])
        np.testing.assert_array_equal(info["final_obs"][i], final)
        assert info["final_info"]["end_reason"][i] == single_info["end_reason"]
        assert info["final_info"]["row"][i] == single_info["row"]
        np.testing.assert_array_equal(obs[i], env.reset()[0])  # already the next episode
    assert venv.metadata["autoreset_mode"] is AutoresetMode.SAME_STEP


def test_disabled_autoreset_with_reset_mask(line) -> None:
    venv = RehearsalVectorEnv(
        2, artifact=line, autoreset_mode=AutoresetMode.DISABLED, start="any", horizon=1
    )
    venv.reset(seed=0)
    venv.step(np.zeros((2, 1), dtype=np.float32))
    with pytest.raises(gym.error.ResetNeeded, match=r"sub-envs \[0, 1\] have ended"):
        venv.step(np.zeros((2, 1), dtype=np.float32))
    _, info = venv.reset(options={"reset_mask": np.array([True, True])})
    assert info["_cell"].all()
    venv.step(np.zeros((2, 1), dtype=np.float32))


def test_make_vec_through_the_vector_entry_point(line) -> None:
    venv = gym.make_vec(
        "rehearsal/Sim-v0", num_envs=8, vectorization_mode="vector_entry_point", artifact=line
    )
    assert isinstance(venv, RehearsalVectorEnv) and venv.num_envs == 8
    obs, _ = venv.reset(seed=0)
    assert obs.shape == (8, 1) and venv.observation_space.contains(obs.astype(np.float64))
    venv.step(venv.action_space.sample())
    limited = gym.make_vec(
        "rehearsal/Sim-v0",
        num_envs=2,
        vectorization_mode="vector_entry_point",
        artifact=line,
        max_episode_steps=3,
    )
    assert limited.dynamics.time_limit == 3
    with pytest.raises(InputError, match="option num_envs: expected an integer >= 1"):
        RehearsalVectorEnv(0, artifact=line)
    with pytest.raises(InputError, match="option autoreset_mode: expected one of"):
        RehearsalVectorEnv(2, artifact=line, autoreset_mode="Later")


def test_make_vec_from_a_compiled_path_matches_gym_make(tmp_path) -> None:
    path = str(compiled(tmp_path, "CartPole-v1", steps=1500, cells=40).path)
    n = 6
    venv = gym.make_vec(
        "rehearsal/Sim-v0", num_envs=n, vectorization_mode="vector_entry_point", artifact=path
    )
    envs = [gym.make("rehearsal/Sim-v0", artifact=path) for _ in range(n)]
    np.testing.assert_array_equal(
        venv.reset(seed=21)[0], np.stack([e.reset(seed=21 + i)[0] for i, e in enumerate(envs)])
    )
    rng = np.random.default_rng(2)
    ended = np.zeros(n, dtype=bool)
    for _ in range(60):
        actions = rng.integers(0, 2, n)
        vobs, vrew, vterm, vtrunc, _ = venv.step(actions)
        for i, env in enumerate(envs):
            if ended[i]:
                obs, rew, term, trunc = env.reset()[0], 0.0, False, False
            else:
                obs, rew, term, trunc, _ = env.step(int(actions[i]))
            np.testing.assert_array_equal(vobs[i], obs)
            assert (vrew[i], vterm[i], vtrunc[i]) == (rew, term, trunc)
            ended[i] = term or trunc
