"""``benchmarks/sim_step.py --batch-step``: rollouts stepped with a named simulator preset."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from rehearsal_data.sim.artifact import SimArtifact
from rehearsal_data.sim.options import SIM_PRESETS
from rehearsal_data.sim.tables import tables_of
from tests.benchmarks.scripts import load_script
from tests.train.trainer_helpers import make_sim

sim_step = load_script("sim_step")


@pytest.fixture(scope="module")
def pendulum(tmp_path_factory: pytest.TempPathFactory):
    """Tables of 1500 random Pendulum-v1 transitions in 20 cells."""
    _, sim = make_sim(tmp_path_factory.mktemp("p"), steps=1500, cells=20)
    return tables_of(SimArtifact.load(sim))


@pytest.mark.parametrize("preset", sorted(SIM_PRESETS))
def test_batched_rollouts_step_the_named_preset(pendulum, preset: str) -> None:
    dynamics = sim_step.rollout_dynamics(pendulum, preset)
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
