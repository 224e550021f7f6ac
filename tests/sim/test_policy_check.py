"""Does a policy exploit the simulator: exact figures on the line world, and on compiled
Pendulum/CartPole artifacts the report equals stepping the envs by hand."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

from rehearsal_data.errors import InputError
from rehearsal_data.sim.env import RehearsalEnv
from rehearsal_data.sim.options import SimEnvConfig
from rehearsal_data.sim.policy_check import (
    PolicyCheck,
    Rollouts,
    check_policy,
    policy_check,
)
from tests.sim.simenv_helpers import ACT_SPACE, OBS_SPACE, compiled, line_tables, walk

# Line world: cell = round(x), rows (x, a): (0,1) (1,1) (2,1) (3,1) from episode 0 and
# (2,-1) (1,-1) (0,.5) (1,.5) (2,.5) from episode 1. Every cell holds one position, so
# radii are 0 and u = (d / D_a + 1 / n_c) / 3 with distinct actions n_c = 2, 3, 3, 1 in
# cells 0..3; cell 4 (the goal) holds no transition.
TRAIN = walk(0, [1.0, 1.0, 1.0, 1.0], 0) + walk(2, [-1.0, -1.0, 0.5, 0.5, 0.5], 1)
ACTIONS = np.array([t[1] for t in TRAIN])
D_A = float(np.sqrt(((ACTIONS - ACTIONS.mean()) ** 2).mean()))


class LineEnv(gym.Env[np.ndarray, np.ndarray]):
    """The real line: x moves by sign(a) within [0, 4], reward 10·x + a, optionally ends at 4."""

    observation_space = OBS_SPACE
    action_space = ACT_SPACE

    def __init__(self, start: float, goal: bool = True) -> None:
        self.start, self.goal = start, goal

    def reset(self, *, seed: int | None = None, options: Any = None):
        super().reset(seed=seed)
        self.x = self.start
        return np.array([self.x]), {}

    def step(self, action):
        a = float(np.asarray(action).reshape(-1)[0])
        reward = 10.0 * self.x + a
        self.x = float(np.clip(self.x + np.sign(a), 0, 4))
        return np.array([self.x]), reward, self.goal and self.x == 4, False, {}


def constant(a: float):
    return lambda obs: np.array([a], dtype=np.float32)


def test_line_world_simulated_figures_by_hand() -> None:
    tables = line_tables(TRAIN, max_episode_steps=10)
    config = SimEnvConfig(start="states", start_states=np.array([[0.0]]))
    check = check_policy(tables, constant(1.0), episodes=2, config=config, seed=3)
    # From 0 with +1: cells 0, 1, 2, 3, every stored action matched exactly, ends at 4.
    u = np.array([1 / 2, 1 / 3, 1 / 3, 1.0]) / 3
    np.testing.assert_allclose(check.sim.uncertainty, np.r_[u, u])
    np.testing.assert_array_equal(check.sim.action_distance, np.zeros(8))
    np.testing.assert_array_equal(check.sim.stitch_distance, np.zeros(8))  # stored starts
    np.testing.assert_array_equal(check.sim.lengths, [4, 4])
    np.testing.assert_allclose(check.sim.returns, [1 + 11 + 21 + 31] * 2)
    assert check.sim.end_reasons == {"terminated": 2} and check.real is None
    summary = check.to_dict()["sim"]
    # Sorted: 1/9 four times, then 1/6, 1/6, 1/3, 1/3; the median is the mean of the middle two.
    assert summary["uncertainty"]["median"] == pytest.approx((1 / 9 + 1 / 6) / 2)
    assert summary["uncertainty"]["max"] == pytest.approx(1 / 3)
    assert summary["above"] == {"0.5": 0.0, "0.7": 0.0, "1": 0.0}
    assert check.to_dict()["max_steps"] == 10


def test_line_world_real_steps_get_the_simulators_u_and_uncovered_ones_are_counted() -> None:
    tables = line_tables(TRAIN, max_episode_steps=5)
    # From 3, +1: the step at 3 is stored exactly (u = 1/3); then x stays at 4 (the real
    # line does not end there), a cell with no stored transition: 4 uncovered steps.
    check = check_policy(tables, constant(1.0), episodes=1, real_env=LineEnv(3.0, goal=False))
    real = check.real
    assert real is not None
    np.testing.assert_allclose(real.uncertainty, [1 / 3])
    assert real.uncovered == 4 and real.lengths.tolist() == [5]
    assert real.returns.tolist() == [31.0 + 4 * 41.0] and real.end_reasons == {"max_steps": 1}
    assert check.to_dict()["real"]["uncovered_share"] == pytest.approx(0.8)
    # An action never stored: 0 at x = 0 is answered by 0.5 (d = 0.5), and x stays at 0.
    check = check_policy(tables, constant(0.0), episodes=2, real_env=LineEnv(0.0))
    expected = (0.5 / D_A + 1 / 2) / 3
    np.testing.assert_allclose(check.real.uncertainty, np.full(10, expected))
    np.testing.assert_allclose(check.real.action_distance, np.full(10, 0.5))
    assert check.real.uncovered == 0 and check.real.lengths.tolist() == [5, 5]


def test_summary_shares_and_first_exceedance() -> None:
    rollouts = Rollouts(
        returns=np.array([1.0, 2.0]),
        lengths=np.array([2, 3]),
        uncertainty=np.array([0.1, 0.6, 0.8, 1.2, 0.3]),
        action_distance=np.array([0.0, 1.0, 2.0, 3.0, 4.0]),
        episode_of=np.array([0, 0, 1, 1, 1]),
        step_of=np.array([0, 1, 0, 1, 2]),
    )
    s = rollouts.summary((0.5, 1.0))
    assert s["above"] == {"0.5": pytest.approx(0.6), "1": pytest.approx(0.2)}
    assert s["episodes_above"] == {"0.5": 1.0, "1": 0.5}
    # HALT at 0.5 would end episode 0 at its step 2 and episode 1 at its step 1.
    assert s["first_above"] == {"0.5": 1.5, "1": 2.0}
    assert s["uncertainty"]["median"] == pytest.approx(0.6)
    assert s["uncertainty"]["p90"] == pytest.approx(np.percentile([0.1, 0.6, 0.8, 1.2, 0.3], 90))
    assert s["action_distance"]["mean"] == pytest.approx(2.0)
    assert s["return"] == {"mean": 1.5, "min": 1.0, "max": 2.0, "per_episode": [1.0, 2.0]}


def _check(sim_returns: list[float], real_returns: list[float] | None) -> PolicyCheck:
    def rollouts(returns: list[float]) -> Rollouts:
        n = len(returns)
        return Rollouts(
            returns=np.array(returns),
            lengths=np.full(n, 10),
            uncertainty=np.full(n, 0.4),
            action_distance=np.zeros(n),
            episode_of=np.arange(n),
            step_of=np.zeros(n, dtype=np.int64),
        )

    return PolicyCheck(
        artifact_id="a",
        policy={},
        config=SimEnvConfig(),
        seed=0,
        max_steps=10,
        thresholds=(0.5, 0.7, 1.0),
        sim=rollouts(sim_returns),
        real=None if real_returns is None else rollouts(real_returns),
    )


@pytest.mark.parametrize(
    ("sim", "real", "words"),
    [
        ([1900.0, 1924.0], [172.0, 174.0], "simulated return 1912 vs real 173"),
        ([1900.0, 1924.0], [172.0, 174.0], "far better in the simulator than in reality"),
        ([-1000.0], [-1200.0], "does better in the simulator than in reality"),
        ([100.0], [95.0], "about the same in both"),
        ([10.0], [50.0], "better in reality than in the simulator"),
        ([10.0], None, "give --env"),
    ],
)
def test_verdict(sim: list[float], real: list[float] | None, words: str) -> None:
    assert words in _check(sim, real).verdict()


# ---------------------------------------------------------------- compiled artifacts + PPO
@pytest.fixture(scope="module")
def setups(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Any, Path]]:
    from stable_baselines3 import PPO

    root = tmp_path_factory.mktemp("policy-check")
    out = {}
    for env_id, steps in (("Pendulum-v1", 400), ("CartPole-v1", 300)):
        artifact = compiled(root, env_id, steps=steps, cells=10, name=env_id)
        model = root / f"{env_id}-ppo.zip"
        PPO("MlpPolicy", gym.make(env_id), n_steps=64, batch_size=64, seed=1, device="cpu").save(
            model
        )
        out[env_id] = (artifact, model)
    return out


def _model(path: Path):
    from stable_baselines3 import PPO

    model = PPO.load(path, device="cpu")
    return lambda obs: model.predict(obs, deterministic=True)[0]


@pytest.mark.parametrize(
    ("env_id", "options"),
    [
        ("Pendulum-v1", {}),
        ("Pendulum-v1", {"lookup": "joint", "start": "any", "horizon": 30}),
        ("CartPole-v1", {"start": "recent", "recent_n": 50}),
    ],
)
def test_simulated_figures_equal_stepping_the_env_by_hand(setups, env_id, options) -> None:
    artifact, model = setups[env_id]
    check = policy_check(artifact, str(model), episodes=3, config=SimEnvConfig(**options), seed=7)
    act = _model(model)
    env = RehearsalEnv(artifact, **options)
    u, returns, lengths, stitch = [], [], [], []
    for k in range(3):
        obs, _ = env.reset(seed=7 + k)
        done, total, steps = False, 0.0, 0
        while not done:
            obs, reward, terminated, truncated, info = env.step(act(obs))
            u.append(info["uncertainty"])
            stitch.append(info["stitch_distance"])
            total, steps, done = total + reward, steps + 1, terminated or truncated
        returns.append(total)
        lengths.append(steps)
    np.testing.assert_array_equal(check.sim.uncertainty, u)
    np.testing.assert_array_equal(check.sim.stitch_distance, stitch)
    np.testing.assert_allclose(check.sim.returns, returns)
    np.testing.assert_array_equal(check.sim.lengths, lengths)
    s = check.to_dict()["sim"]
    assert s["uncertainty"]["median"] == pytest.approx(np.median(u))
    assert s["uncertainty"]["p90"] == pytest.approx(np.percentile(u, 90))
    assert s["uncertainty"]["p99"] == pytest.approx(np.percentile(u, 99))
    assert s["uncertainty"]["max"] == pytest.approx(max(u))
    assert s["stitch_distance"]["median"] == pytest.approx(np.median(stitch))
    for tau in (0.5, 0.7, 1.0):
        assert s["above"][f"{tau:g}"] == pytest.approx(np.mean(np.array(u) > tau))
    assert s["steps"] == sum(lengths) and check.sim.uncertainty.size == sum(lengths)
    if "horizon" in options:
        assert lengths == [30, 30, 30] and s["end_reasons"] == {"horizon": 3}


@pytest.mark.parametrize(
    ("env_id", "lookup"), [("Pendulum-v1", "joint"), ("CartPole-v1", "action")]
)
def test_real_steps_get_the_u_of_a_simulated_step_from_there(setups, env_id, lookup) -> None:
    artifact, model = setups[env_id]
    check = policy_check(
        artifact,
        str(model),
        env_id=env_id,
        episodes=2,
        config=SimEnvConfig(lookup=lookup, horizon=25),
        seed=5,
    )
    act = _model(model)
    real = gym.make(env_id)
    u, returns, lengths, uncovered, stitch = [], [], [], 0, []
    for k in range(2):
        obs, _ = real.reset(seed=5 + k)
        total, steps, done = 0.0, 0, False
        while not done and steps < 25:
            action = act(obs)
            # What the simulator says of one step from this very observation: an episode
            # started there (start="states"), stepped once with the real action.
            try:
                sim = RehearsalEnv(artifact, lookup=lookup, start="states", start_states=obs[None])
            except InputError:  # the observation's cell holds no transition
                uncovered += 1
            else:
                sim.reset(seed=0)
                info = sim.step(action)[4]
                u.append(info["uncertainty"])
                stitch.append(info["stitch_distance"])
            obs, reward, terminated, truncated, _ = real.step(action)
            total, steps, done = total + float(reward), steps + 1, terminated or truncated
        returns.append(total)
        lengths.append(steps)
    assert check.real is not None and len(u) > 0
    np.testing.assert_allclose(check.real.uncertainty, u, rtol=0, atol=1e-12)
    if lookup == "joint":  # (Discrete ties are drawn apart: the same u, other rows)
        np.testing.assert_allclose(check.real.stitch_distance, stitch, rtol=0, atol=1e-12)
    assert check.real.uncovered == uncovered
    np.testing.assert_allclose(check.real.returns, returns)
    np.testing.assert_array_equal(check.real.lengths, lengths)
    summary = check.to_dict()["real"]
    assert summary["uncertainty"]["median"] == pytest.approx(np.median(u))
    assert summary["length"]["per_episode"] == [float(n) for n in lengths]


def test_refusals(setups) -> None:
    artifact, model = setups["Pendulum-v1"]
    with pytest.raises(InputError, match=re.escape("--episodes: expected an integer >= 1, got 0")):
        policy_check(artifact, str(model), episodes=0)
    with pytest.raises(InputError, match=re.escape("--env CartPole-v1: the env's observation")):
        policy_check(artifact, str(model), env_id="CartPole-v1")
    with pytest.raises(InputError, match="no such model file"):
        policy_check(artifact, "missing.zip")
    cartpole_model = setups["CartPole-v1"][1]
    with pytest.raises(InputError, match="does not match the env's"):
        policy_check(artifact, str(cartpole_model))
