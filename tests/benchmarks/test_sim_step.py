"""``benchmarks/sim_step.py --batch-step``: rollouts stepped with a named simulator preset."""

from __future__ import annotations

import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from rehearsal_data.sim.compiler import CompileConfig, compile_arrays
from rehearsal_data.sim.options import SIM_PRESETS
from rehearsal_data.sim.tables import tables_of
from tests.benchmarks.scripts import load_script

sim_step = load_script("sim_step")


def _pendulum_tables(tmp_path: Path):
    env = gym.make("Pendulum-v1")
    obs, _ = env.reset(seed=0)
    env.action_space.seed(0)
    cols: dict[str, list] = {k: [] for k in ("obs", "action", "reward", "next_obs", "terminated")}
    for _ in range(1500):
        action = env.action_space.sample()
        nxt, reward, terminated, truncated, _ = env.step(action)
        for k, v in zip(cols, (obs, action, reward, nxt, terminated), strict=True):
            cols[k].append(v)
        obs = env.reset()[0] if terminated or truncated else nxt
    artifact = compile_arrays(
        {k: np.asarray(v) for k, v in cols.items()},
        tmp_path / "sim",
        CompileConfig(cells=20, seed=0),
        observation_space=env.observation_space,
        action_space=env.action_space,
    )
    return tables_of(artifact)


@pytest.mark.parametrize("preset", sorted(SIM_PRESETS))
def test_batched_rollouts_step_the_named_preset(tmp_path: Path, preset: str) -> None:
    tables = _pendulum_tables(tmp_path)
    dynamics = sim_step.rollout_dynamics(tables, preset)
    want = SIM_PRESETS[preset]
    assert (dynamics.config.combine, dynamics.config.k) == (want.combine, want.k)
    assert dynamics.config.terminate == want.terminate
    # As branched rollouts step it: no horizon or time limit of the env's own.
    assert dynamics.config.horizon is None and dynamics.config.time_limit is None
    rollouts = sim_step.BatchRollouts(dynamics, 64, horizon=3, seed=0)
    assert rollouts.run(0.05) > 0
    assert np.all(rollouts.steps <= 3)


def test_an_unknown_preset_is_refused_with_exit_2(monkeypatch, capsys) -> None:
    monkeypatch.setattr(sys, "argv", ["sim_step.py", "--batch-step", "--preset", "paper2"])
    with pytest.raises(SystemExit) as exit_:
        sim_step.main()
    assert exit_.value.code == 2
    assert "--preset" in capsys.readouterr().err
