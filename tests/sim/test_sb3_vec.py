"""SB3VecEnv: the batched simulator under stable-baselines3, truncations bootstrapped."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from stable_baselines3 import A2C, PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecMonitor

from rehearsal_data.errors import InputError
from rehearsal_data.sim.env import RehearsalEnv
from rehearsal_data.sim.sb3_vec import SB3_INFO_KEYS, SB3VecEnv
from rehearsal_data.sim.vector_env import RehearsalVectorEnv
from tests.sim.simenv_helpers import compiled, line_tables, walk


@pytest.fixture
def line() -> object:
    data = walk(0, [1.0, 1.0, 1.0, 1.0], 0) + walk(2, [-1.0, -1.0, 0.5, 0.5, 0.5], 1)
    return line_tables(data)


def test_infos_follow_sb3_conventions(line) -> None:
    venv = SB3VecEnv.from_artifact(
        line, num_envs=2, start="states", start_states=np.array([[1.0]]), horizon=2
    )
    single = RehearsalEnv(line, start="states", start_states=np.array([[1.0]]), horizon=2)
    venv.seed(4)
    obs = venv.reset()
    assert obs.shape == (2, 1) and venv.reset_infos[0]["cell"] == 1
    single.reset(seed=4)
    actions = np.array([[-1.0], [1.0]], dtype=np.float32)
    _, _, dones, infos = venv.step(actions)
    assert not dones.any() and infos[0]["TimeLimit.truncated"] is False
    assert set(infos[1]) == {*SB3_INFO_KEYS, "TimeLimit.truncated"}
    single.step(actions[0])
    obs, rewards, dones, infos = venv.step(np.array([[0.5], [1.0]], dtype=np.float32))
    final, reward, *_ = single.step(np.array([0.5]))
    assert dones.all()
    # Horizon truncation: SB3 must bootstrap, so TimeLimit.truncated and the last obs.
    assert infos[0]["TimeLimit.truncated"] is True and infos[0]["end_reason"] == "horizon"
    np.testing.assert_array_equal(infos[0]["terminal_observation"], final)
    assert rewards[0] == pytest.approx(reward)
    assert obs[0].tolist() == [1.0]  # already reset: the start state again
    every = SB3VecEnv.from_artifact(line, num_envs=2, info_keys=None)
    every.reset()
    assert {"next_cell", "episode_id", "halted", "dead_end"} <= set(every.step(actions)[3][0])
    with pytest.raises(InputError, match="autoreset_mode SAME_STEP"):
        SB3VecEnv(RehearsalVectorEnv(2, artifact=line))


class RawRewards(BaseCallback):
    """Copies each step's rewards before SB3 adds its bootstrap term in place."""

    def __init__(self) -> None:
        super().__init__()
        self.rewards: list[np.ndarray] = []
        self.dones: list[np.ndarray] = []
        self.infos: list[list[dict]] = []

    def _on_step(self) -> bool:
        self.rewards.append(np.array(self.locals["rewards"], dtype=np.float64))
        self.dones.append(np.array(self.locals["dones"]))
        self.infos.append([dict(i) for i in self.locals["infos"]])
        return True


@pytest.mark.parametrize("algo", [PPO, A2C])
def test_ppo_and_a2c_bootstrap_at_horizon_truncations_not_at_terminations(line, algo) -> None:
    # From 1, three steps right reach the goal: terminated on the horizon step, while
    # other paths are truncated by the horizon H=3.
    venv = SB3VecEnv.from_artifact(
        line, num_envs=4, start="states", start_states=np.array([[1.0]]), horizon=3
    )
    gamma = 0.9
    sizes = {"batch_size": 48} if algo is PPO else {}
    model = algo("MlpPolicy", venv, n_steps=12, gamma=gamma, seed=0, device="cpu", **sizes)
    raw = RawRewards()
    _, callback = model._setup_learn(48, callback=raw)
    callback.on_training_start(locals(), globals())
    model.collect_rollouts(model.env, callback, model.rollout_buffer, n_rollout_steps=12)
    stored = model.rollout_buffer.rewards  # (n_steps, n_envs) after SB3's bootstrap term
    seen = {"truncated": 0, "terminated": 0}
    for t in range(12):
        for i in range(4):
            info = raw.infos[t][i]
            expected = raw.rewards[t][i]
            if raw.dones[t][i] and info["TimeLimit.truncated"]:
                seen["truncated"] += 1
                final = torch.as_tensor(info["terminal_observation"][None], dtype=torch.float32)
                with torch.no_grad():
                    expected += gamma * model.policy.predict_values(final)[0, 0].item()
            elif raw.dones[t][i]:
                seen["terminated"] += 1
                assert info["end_reason"] == "terminated"
            assert stored[t, i] == pytest.approx(expected, rel=1e-5, abs=1e-5)
    assert seen["truncated"] > 0 and seen["terminated"] > 0


def test_ppo_learns_a_few_hundred_steps_on_the_batched_env(tmp_path) -> None:
    artifact = compiled(tmp_path, "Pendulum-v1", steps=1000, cells=20)
    venv = VecMonitor(SB3VecEnv.from_artifact(artifact, num_envs=8, start="any", horizon=25))
    model = PPO("MlpPolicy", venv, n_steps=32, batch_size=64, n_epochs=2, seed=0, device="cpu")
    model.learn(512)
    assert model.num_timesteps == 512
    assert len(model.ep_info_buffer) > 0  # VecMonitor saw whole (horizon-truncated) episodes
    assert venv.get_attr("artifact_id") == [artifact.artifact_id] * 8
