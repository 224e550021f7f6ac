"""RehearsalEnv: exact answers on the line world, the Gymnasium contract, SB3 on top."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

import rehearsal_data  # noqa: F401  (registers rehearsal/Sim-v0)
from rehearsal_data.errors import InputError
from rehearsal_data.sim.env import RehearsalEnv
from rehearsal_data.sim.options import SimEnvConfig
from tests.sim.simenv_helpers import compiled, line_tables, walk


@pytest.fixture
def line() -> object:
    # Episode 0 walks right from 0 to the goal 4; episode 1 goes 2 → 1 → 0 → 1 → ... .
    data = walk(0, [1.0, 1.0, 1.0, 1.0], 0) + walk(2, [-1.0, -1.0, 0.5, 0.5, 0.5], 1)
    return line_tables(data, max_episode_steps=8)


def row_of(tables, obs: float, action: float) -> int:
    hits = np.flatnonzero((tables.obs[:, 0] == obs) & (tables.action[:, 0] == action))
    assert hits.size == 1
    return int(hits[0])


def test_step_takes_the_nearest_stored_action_in_the_cell(line) -> None:
    env = RehearsalEnv(line, start="states", start_states=np.array([[1.0]]))
    obs, info = env.reset(seed=0)
    assert obs.tolist() == [1.0] and info == {"cell": 1, "row": -1}
    # Cell 1 holds actions +1 (episode 0), -1 and +0.5 (episode 1); 0.8 is nearest to +1.
    obs, reward, terminated, truncated, info = env.step(np.array([0.8]))
    assert info["row"] == row_of(line, 1.0, 1.0)
    assert reward == pytest.approx(11.0) and obs.tolist() == [2.0]
    assert info["cell"] == 1 and info["next_cell"] == 2
    assert info["action_distance"] == pytest.approx(0.2)
    assert not terminated and not truncated and info["end_reason"] == ""
    # 0.6 is nearest to the stored +0.5 of episode 1.
    env.reset(seed=0)
    _, reward, *_, info = env.step(np.array([0.6]))
    assert info["row"] == row_of(line, 1.0, 0.5) and reward == pytest.approx(10.5)
    assert info["episode_id"] == 1 and info["step"] == 3


def test_observations_are_the_stored_next_obs_and_termination_is_stored(line) -> None:
    env = RehearsalEnv(line, start="states", start_states=np.array([[3.0]]))
    env.reset(seed=1)
    obs, reward, terminated, truncated, info = env.step(np.array([1.0]))
    assert obs.tolist() == [4.0] and reward == pytest.approx(31.0)
    assert terminated and not truncated and info["end_reason"] == "terminated"


def test_dead_end_truncates_with_the_reason(line) -> None:
    # The goal cell 4 has no outgoing transition; add a non-terminal way into it.
    data = [*walk(0, [1.0, 1.0], 0), (3.0, 1.0, 0.0, 4.0, False, 1, 0)]
    env = RehearsalEnv(line_tables(data), start="states", start_states=np.array([[3.0]]))
    env.reset(seed=0)
    obs, _, terminated, truncated, info = env.step(np.array([1.0]))
    assert obs.tolist() == [4.0]
    assert truncated and not terminated
    assert info["dead_end"] is True and info["end_reason"] == "dead_end"
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.array([1.0]))


def test_time_limit_from_the_artifact_and_as_an_option(line) -> None:
    env = RehearsalEnv(line, start="states", start_states=np.array([[1.0]]))  # artifact says 8
    env.reset(seed=0)
    ends = []
    for _ in range(8):  # 1 ↔ 0 forever: -1 from 1, +0.5 from 0
        action = -1.0 if env.unwrapped._obs[0, 0] == 1.0 else 0.5
        *_, terminated, truncated, info = env.step(np.array([action]))
        ends.append((terminated, truncated, info["end_reason"]))
    assert ends[:-1] == [(False, False, "")] * 7 and ends[-1] == (False, True, "time_limit")
    short = RehearsalEnv(line, start="states", start_states=np.array([[1.0]]), time_limit=2)
    short.reset(seed=0)
    assert short.step(np.array([-1.0]))[3] is False
    assert short.step(np.array([0.5]))[4]["end_reason"] == "time_limit"
    unlimited = RehearsalEnv(line, time_limit=None)
    assert unlimited.dynamics.time_limit is None


def test_joint_lookup_prefers_the_transition_that_started_nearer() -> None:
    # Cell 1 holds obs 0.6 with action 0.5 and obs 1.4 with action 0.4.
    data = [
        (0.6, 0.5, 1.0, 2.0, False, 0, 0),
        (1.4, 0.4, 2.0, 2.0, False, 1, 0),
        (2.0, 0.0, 0.0, 2.0, False, 2, 0),
    ]
    tables = line_tables(data)
    start = {"start": "states", "start_states": np.array([[0.6]])}
    by_action = RehearsalEnv(tables, **start)
    by_action.reset(seed=0)
    assert by_action.step(np.array([0.42]))[1] == 2.0  # nearest action 0.4
    joint = RehearsalEnv(tables, lookup="joint", **start)
    joint.reset(seed=0)
    _, reward, *_, info = joint.step(np.array([0.42]))
    assert reward == 1.0  # |0.6-0.6|² + 0.08² beats |0.6-1.4|² + 0.02²
    assert info["action_distance"] == pytest.approx(0.08)


def test_delta_moves_the_observation_by_the_stored_change(line) -> None:
    # From 1.3 (cell 1), action 0.8 takes the stored row 1 → 2 (+1): stored mode jumps to
    # that row's next observation 2, delta mode to 1.3 + 1.
    start = {"start": "states", "start_states": np.array([[1.3]])}
    stored = RehearsalEnv(line, **start)
    stored.reset(seed=0)
    assert stored.step(np.array([0.8]))[0].tolist() == [2.0]
    env = RehearsalEnv(line, next_obs="delta", **start)
    env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(np.array([0.8]))
    assert info["row"] == row_of(line, 1.0, 1.0) and reward == pytest.approx(11.0)
    assert obs.tolist() == [pytest.approx(2.3)] and info["next_cell"] == 2
    assert not terminated and not truncated
    assert info["stitch_distance"] == pytest.approx(0.3)
    # The next step is taken from 2.3, in cell 2 (the stored row 2 → 3 moves it to 3.3).
    obs, *_, info = env.step(np.array([1.0]))
    assert info["cell"] == 2 and obs.tolist() == [pytest.approx(3.3)]
    assert info["next_cell"] == 3


def test_delta_clips_to_the_space_and_ends_in_an_empty_cell() -> None:
    # The space is [-10, 10]; the transition from cell 9 moves +1, to the bound.
    data = [(9.0, 1.0, 0.0, 10.0, False, 0, 0), (10.0, 0.0, 0.0, 9.0, False, 0, 1)]
    tables = line_tables(data, n_cells=12)
    env = RehearsalEnv(tables, next_obs="delta", start="states", start_states=np.array([[9.4]]))
    env.reset(seed=0)
    obs, _, terminated, truncated, info = env.step(np.array([1.0]))
    assert obs.tolist() == [10.0]  # 9.4 + 1, clipped to the space's high bound
    assert info["next_cell"] == 10 and not truncated  # cell 10 holds a transition
    empty = line_tables([(9.0, 1.0, 0.0, 9.5, False, 0, 0)], n_cells=12)
    env = RehearsalEnv(empty, next_obs="delta", start="states", start_states=np.array([[9.4]]))
    env.reset(seed=0)
    obs, _, terminated, truncated, info = env.step(np.array([1.0]))
    # 9.4 + 0.5 = 9.9 lies in cell 10, which holds nothing: a dead end, as in stored mode.
    assert obs.tolist() == [pytest.approx(9.9)] and info["next_cell"] == 10
    assert truncated and not terminated and info["end_reason"] == "dead_end"


def test_k_nearest_draws_among_the_k_with_the_env_rng(line) -> None:
    env = RehearsalEnv(line, k=2, start="states", start_states=np.array([[1.0]]))
    seen = set()
    for seed in range(30):
        env.reset(seed=seed)
        seen.add(env.step(np.array([0.8]))[4]["row"])
    # The two nearest to 0.8 in cell 1 are +1 and +0.5, never -1.
    assert seen == {row_of(line, 1.0, 1.0), row_of(line, 1.0, 0.5)}


def test_discrete_actions_draw_among_matching_rows_and_fall_back() -> None:
    space = spaces.Discrete(3)
    # Cell 0: action 1 twice (to 1 and to 2), action 0 once. Action 2 never seen.
    data = [
        (0.0, 1.0, 1.0, 1.0, False, 0, 0),
        (0.0, 1.0, 2.0, 2.0, False, 1, 0),
        (0.0, 0.0, 3.0, 0.0, False, 2, 0),
        (1.0, 0.0, 0.0, 1.0, False, 0, 1),
        (2.0, 0.0, 0.0, 2.0, False, 1, 1),
    ]
    tables = line_tables(data, action_space=space)
    env = RehearsalEnv(tables, start="states", start_states=np.array([[0.0]]))
    rewards = set()
    for seed in range(20):
        env.reset(seed=seed)
        _, reward, *_, info = env.step(1)
        assert info["action_fallback"] is False
        rewards.add(reward)
    assert rewards == {1.0, 2.0}
    env.reset(seed=0)
    _, reward, *_, info = env.step(np.int64(2))
    assert info["action_fallback"] is True and reward in (1.0, 2.0)  # nearest stored value is 1
    with pytest.raises(InputError, match=r"action: expected integers in \[0, 3\)"):
        env.step(3)


def test_same_seed_same_actions_same_trajectory(line) -> None:
    def run(seed: int) -> list[tuple]:
        env = RehearsalEnv(line, start="any", k=2)
        obs, _ = env.reset(seed=seed)
        rng = np.random.default_rng(7)
        out = [tuple(obs)]
        for _ in range(20):
            obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, 1))
            out.append((*obs, r, term, trunc, info["row"]))
            if term or trunc:
                obs, _ = env.reset()
                out.append(tuple(obs))
        return out

    assert run(3) == run(3)
    assert any(run(3) != run(s) for s in range(4, 10))


def test_bad_actions_and_options_are_refused(line) -> None:
    env = RehearsalEnv(line)
    env.reset(seed=0)
    with pytest.raises(InputError, match=r"action: expected shape \(1,\)"):
        env.step(np.zeros(2))
    with pytest.raises(InputError, match="action: expected finite values"):
        env.step(np.array([np.nan]))
    with pytest.raises(InputError, match=r"unknown simulator option\(s\) \['horizn'\]"):
        RehearsalEnv(line, horizn=5)
    with pytest.raises(InputError, match="option lookup: expected one of"):
        RehearsalEnv(line, config=SimEnvConfig(lookup="nearest"))  # type: ignore[arg-type]
    with pytest.raises(InputError, match="option artifact: required"):
        RehearsalEnv()
    with pytest.raises(
        InputError,
        match="option artifact: expected a SimArtifact, the path to one, or SimTables, got int",
    ):
        RehearsalEnv(artifact=3)
    with pytest.raises(InputError, match="not a simulator artifact"):
        gym.make("rehearsal/Sim-v0", artifact="no/such/dir")


def test_gymnasium_and_sb3_check_env_pass(line) -> None:
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    check_env(RehearsalEnv(line), skip_render_check=True)
    sb3_check_env(RehearsalEnv(line), warn=True)


def test_gym_make_with_options(line) -> None:
    env = gym.make("rehearsal/Sim-v0", artifact=line, horizon=3, start="any")
    assert env.unwrapped.config.horizon == 3
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    env.close()


def start_obs(env: RehearsalEnv, seeds: range = range(40)) -> set[float]:
    return {float(env.reset(seed=s)[0][0]) for s in seeds}


def test_start_at_episode_starts_any_recent_and_given_states(line) -> None:
    assert start_obs(RehearsalEnv(line)) == {0.0, 2.0}  # the two episodes' step-0 observations
    # A log that begins mid-episode: its first stored step is its start.
    late = line_tables(
        [
            (3.0, 1.0, 0.0, 4.0, True, 7, 12),
            (1.0, 1.0, 0.0, 2.0, False, 7, 10),
            (2.0, 1.0, 0.0, 3.0, False, 7, 11),
        ]
    )
    assert start_obs(RehearsalEnv(late)) == {1.0}
    assert start_obs(RehearsalEnv(line, start="any")) == {0.0, 1.0, 2.0, 3.0}
    # The most recent two stored states: episode 1's steps 3 and 4 (observations 1 and 2).
    assert start_obs(RehearsalEnv(line, start="recent", recent_n=2)) == {1.0, 2.0}
    with pytest.warns(UserWarning, match="1 of 3 states fall in cells with no stored transitions"):
        given = RehearsalEnv(line, start="states", start_states=np.array([[3.0], [0.2], [4.0]]))
    # Real observations are handed out as given (0.2, not its cell's 0); 4.0 lies in the
    # goal cell, which has no outgoing transition, so it is dropped.
    assert start_obs(given) == {3.0, 0.2}
    obs, info = given.reset(seed=0)
    assert info["cell"] == round(float(obs[0]))
    with pytest.raises(
        InputError, match="none of the 1 states falls in a cell with stored transitions"
    ):
        RehearsalEnv(line, start="states", start_states=np.array([[4.0]]))
    with pytest.raises(InputError, match='option start_states: required with start="states"'):
        RehearsalEnv(line, start="states")


def test_horizon_truncates_before_the_time_limit(line) -> None:
    env = RehearsalEnv(line, horizon=2, start="states", start_states=np.array([[1.0]]))
    env.reset(seed=0)
    assert env.step(np.array([-1.0]))[2:4] == (False, False)
    _, _, terminated, truncated, info = env.step(np.array([0.5]))
    assert truncated and not terminated and info["end_reason"] == "horizon"
    # A stored termination on the horizon step is still a termination.
    end = RehearsalEnv(line, horizon=1, start="states", start_states=np.array([[3.0]]))
    end.reset(seed=0)
    assert end.step(np.array([1.0]))[2:4] == (True, False)
    both = RehearsalEnv(
        line, horizon=5, time_limit=2, start="states", start_states=np.array([[1.0]])
    )
    both.reset(seed=0)
    both.step(np.array([-1.0]))
    assert both.step(np.array([0.5]))[4]["end_reason"] == "time_limit"


# ---------------------------------------------------------------- compiled artifacts
# The product's path: a real env → the store → compile_sim → the artifact on disk.

ENV_IDS = ["Pendulum-v1", "CartPole-v1", "MountainCarContinuous-v0"]


@pytest.fixture(scope="module")
def artifacts(tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    root = tmp_path_factory.mktemp("artifacts")
    return {env_id: compiled(root, env_id, steps=1200, cells=30, name=env_id) for env_id in ENV_IDS}


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_compiled_artifact_passes_both_env_checkers(artifacts, env_id: str) -> None:
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    path = str(artifacts[env_id].path)
    check_env(gym.make("rehearsal/Sim-v0", artifact=path).unwrapped, skip_render_check=True)
    sb3_check_env(RehearsalEnv(path), warn=False)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_compiled_artifact_hands_out_stored_observations(artifacts, env_id: str) -> None:
    artifact = artifacts[env_id]
    env = gym.make("rehearsal/Sim-v0", artifact=artifact)
    assert env.unwrapped.dynamics.time_limit == gym.spec(env_id).max_episode_steps
    tables = env.unwrapped.tables
    obs, info = env.reset(seed=0)
    np.testing.assert_array_equal(obs, tables.obs[info["row"]].astype(obs.dtype))
    assert tables.step[info["row"]] == 0  # the paper's start: a real episode start
    env.action_space.seed(0)
    for _ in range(300):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        row = info["row"]
        assert info["cell"] == tables.cell[row]
        np.testing.assert_array_equal(obs, tables.next_obs[row].astype(obs.dtype))
        assert reward == tables.reward[row] and terminated == bool(tables.terminated[row])
        if terminated or truncated:
            assert info["end_reason"] in ("terminated", "dead_end", "time_limit")
            obs, info = env.reset()


def test_delta_on_a_compiled_artifact_passes_both_checkers_and_adds_the_change(
    artifacts,
) -> None:
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    path = str(artifacts["Pendulum-v1"].path)
    check_env(
        gym.make("rehearsal/Sim-v0", artifact=path, next_obs="delta").unwrapped,
        skip_render_check=True,
    )
    sb3_check_env(RehearsalEnv(path, next_obs="delta", lookup="joint"), warn=False)
    env = RehearsalEnv(path, next_obs="delta", start="any", horizon=50)
    tables = env.tables
    low, high = env.observation_space.low, env.observation_space.high
    obs, info = env.reset(seed=0)
    env.action_space.seed(0)
    moved_off_the_data = 0
    for _ in range(300):
        before = obs.astype(np.float64)
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        row = info["row"]
        change = tables.next_obs[row] - tables.obs[row]
        np.testing.assert_allclose(obs, np.clip(before + change, low, high), rtol=1e-5, atol=1e-5)
        assert info["next_cell"] == tables.assign_cells(obs[None].astype(np.float64))[0]
        assert reward == tables.reward[row]
        moved_off_the_data += not np.isclose(tables.obs, obs, atol=1e-6).all(axis=1).any()
        if terminated or truncated:
            obs, info = env.reset()
    assert moved_off_the_data > 100  # delta leaves the stored states; stored mode never does


def test_same_artifact_seed_and_actions_give_the_same_trajectory(artifacts) -> None:
    path = artifacts["CartPole-v1"].path

    def run() -> list[int]:
        env = gym.make("rehearsal/Sim-v0", artifact=str(path), start="any")
        env.reset(seed=5)
        rows = []
        for a in np.random.default_rng(3).integers(0, 2, 200):
            *_, terminated, truncated, info = env.step(int(a))
            rows.append(info["row"])
            if terminated or truncated:
                env.reset()
        return rows

    assert run() == run()


def test_ppo_trains_on_it_unmodified(artifacts) -> None:
    from stable_baselines3 import PPO

    env = gym.make("rehearsal/Sim-v0", artifact=artifacts["Pendulum-v1"], start="any", horizon=50)
    model = PPO("MlpPolicy", env, n_steps=128, batch_size=64, n_epochs=2, seed=0, device="cpu")
    model.learn(256)
    assert model.num_timesteps == 256
