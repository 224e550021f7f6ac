"""``benchmarks/rollout_sources.py``: the rollouts' transition rule swapped, in part or whole,
for the real env put in each state."""

from __future__ import annotations

import numpy as np
import pytest

from rehearsal_data.sim.artifact import SimArtifact
from rehearsal_data.sim.dynamics import SimDynamics
from rehearsal_data.sim.options import SimEnvConfig
from rehearsal_data.sim.tables import tables_of
from tests.benchmarks.scripts import load_script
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


@pytest.mark.parametrize("part", ["reward", "next_state"])
def test_real_part_takes_one_half_of_the_answer_from_the_env(reacher, part) -> None:
    t, dyn, args = reacher
    real = sources.RealDynamics("Reacher-v5")
    mixed = sources.RealPart(dyn, real, part, t).step(*args)
    model, env = dyn.step(*args), real.step(*args)
    if part == "reward":
        assert np.allclose(mixed.reward, env.reward) and not np.allclose(mixed.reward, model.reward)
        assert np.array_equal(mixed.next_obs, model.next_obs)
    else:
        assert np.allclose(mixed.next_obs, env.next_obs)
        assert np.array_equal(mixed.next_cells, t.assign_cells(env.next_obs))
        assert np.array_equal(mixed.reward, model.reward)


def test_real_part_refuses_an_unknown_part(reacher) -> None:
    t, dyn, _ = reacher
    with pytest.raises(ValueError, match="part"):
        sources.RealPart(dyn, sources.RealDynamics("Reacher-v5"), "terminal", t)
