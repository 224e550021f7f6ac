"""``benchmarks/rollout_sources.py``: the rollouts' transition rule swapped, in part or whole,
for the real env put in each state."""

from __future__ import annotations

import numpy as np
import pytest

from rehearsal_data.sim.artifact import SimArtifact
from rehearsal_data.sim.dynamics import SimDynamics
from rehearsal_data.sim.options import SimEnvConfig
from rehearsal_data.sim.tables import tables_of
from tests.benchmarks.scripts import BENCHMARKS, load_script
from tests.train.trainer_helpers import make_sim

sources = load_script("rollout_sources")


@pytest.fixture(scope="module")
def reacher(tmp_path_factory: pytest.TempPathFactory):
    """The compiled delta simulator of 1000 random Reacher-v5 steps, and a batch of its
    stored states with random actions."""
    _, sim = make_sim(tmp_path_factory.mktemp("r"), env_id="Reacher-v5", steps=1000, cells=20)
    t = tables_of(SimArtifact.load(sim))
    dyn = SimDynamics(t, SimEnvConfig(next_obs="delta", lookup="joint"))
    o = t.obs[:60].astype(np.float64)
    a = np.random.default_rng(0).uniform(-1, 1, size=(60, 2))
    return t, dyn, (t.assign_cells(o), o, np.zeros(60, np.int64), a, np.zeros(60))


def test_the_real_env_answers_as_itself_from_each_state(reacher) -> None:
    _, _, args = reacher
    real = sources.RealDynamics("Reacher-v5")
    b = real.step(*args)
    assert real.max_gap < 1e-3  # put in the state, it shows the stored observation
    # Its reward is Reacher's: minus the distance to the target and the torque's cost.
    dist = np.linalg.norm(b.next_obs[:, 8:10], axis=1)
    assert np.allclose(b.reward, -dist - (args[3] ** 2).sum(1), atol=1e-6)


@pytest.mark.parametrize("state_is_real", [False, True])
def test_mixed_takes_the_next_state_from_one_source_and_the_reward_from_another(
    reacher, state_is_real
) -> None:
    t, dyn, args = reacher
    real = sources.RealDynamics("Reacher-v5")
    state, reward = (real, dyn) if state_is_real else (dyn, real)
    mixed = sources.Mixed(state, reward, t, state_is_real).step(*args)
    moved, paid = state.step(*args), reward.step(*args)
    assert np.allclose(mixed.next_obs, moved.next_obs)
    assert np.allclose(mixed.reward, paid.reward) and not np.allclose(mixed.reward, moved.reward)
    # The next step's cell is the next observation's own.
    assert np.array_equal(mixed.next_cells, t.assign_cells(moved.next_obs))


@pytest.mark.parametrize(
    ("reward_from", "quantile", "message"),
    [("compiled", "0.9", "no ensemble"), ("ensemble", "1.5", "a share in")],
)
def test_a_bad_stop_quantile_is_refused_before_anything_is_made(
    monkeypatch, capsys, tmp_path, reward_from, quantile, message
) -> None:
    argv = ["rollout_sources.py", "--source", "real", "--reward-from", reward_from]
    argv += ["--env", "Reacher-v5", "--seed", "0", "--data", "d", "--sim", "s"]
    argv += ["--grid", str(BENCHMARKS / "grids" / "box-utd.toml"), "--config", "sac-rehearse-utd2"]
    argv += ["--out", str(tmp_path / "out"), "--stop-quantile", quantile]
    monkeypatch.setattr("sys.argv", argv)
    with pytest.raises(SystemExit) as exited:
        sources.main()
    assert exited.value.code == 2 and message in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
