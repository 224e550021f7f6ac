"""The learned termination rule (``terminate="tree"``): the tree by itself on a known rule,
then through the simulator and eval-sim on CartPole-v1, whose episodes end at thresholds
of the pole's angle and the cart's position."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rehearsal_data.data.sources.base import IngestOptions
from rehearsal_data.data.sources.gym import collect
from rehearsal_data.data.store import TransitionStore
from rehearsal_data.sim import termination
from rehearsal_data.sim.dynamics import SimDynamics
from rehearsal_data.sim.fidelity import evaluate_fidelity
from rehearsal_data.sim.options import SimEnvConfig
from rehearsal_data.sim.tables import SimTables
from rehearsal_data.sim.termination import TerminationTree
from tests.sim.simenv_helpers import compiled


def _rule(x: np.ndarray) -> np.ndarray:
    return (x[:, 0] > 0.7) | (x[:, 1] < -0.7)


def test_the_tree_learns_a_threshold_rule_from_rare_ends() -> None:
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, (4000, 3))
    x[:, :2] *= 0.75  # most states stay inside: ends are rare, as in an env's data
    ends = _rule(x)
    assert 0.005 < ends.mean() < 0.1
    model = TerminationTree.fit(x, ends)
    held = rng.uniform(-1, 1, (4000, 3))
    assert (model(held) == _rule(held)).mean() > 0.98
    assert model(held)[_rule(held)].mean() > 0.95


def test_nothing_to_learn_answers_the_constant() -> None:
    x = np.zeros((10, 2))
    assert not TerminationTree.fit(x, np.zeros(10, bool))(np.ones((3, 2))).any()
    assert TerminationTree.fit(x, np.ones(10, bool))(np.ones((3, 2))).all()


def test_a_large_table_is_fitted_on_every_end_and_a_weighted_sample(monkeypatch) -> None:
    rng = np.random.default_rng(1)
    x = rng.uniform(-1, 1, (6000, 2))
    ends = _rule(x)
    monkeypatch.setattr(termination, "MAX_FIT_ROWS", 1500)
    model = TerminationTree.fit(x, ends, seed=3)
    again = TerminationTree.fit(x, ends, seed=3)
    held = rng.uniform(-1, 1, (3000, 2))
    np.testing.assert_array_equal(model(held), again(held))  # deterministic
    assert (model(held) == _rule(held)).mean() > 0.97


@pytest.fixture(scope="module")
def cartpole(tmp_path_factory: pytest.TempPathFactory) -> tuple[SimTables, dict]:
    root = tmp_path_factory.mktemp("cartpole")
    artifact = compiled(root, "CartPole-v1", steps=3000, cells=40)
    collect("CartPole-v1", root / "held", IngestOptions(steps=1500, seed=7))
    return SimTables.from_artifact(artifact), TransitionStore.open(root / "held").read_numpy()


def test_the_simulator_ends_episodes_where_the_tree_says(cartpole) -> None:
    tables, _ = cartpole
    dyn = SimDynamics(tables, SimEnvConfig(next_obs="delta", terminate="tree"))
    # From the stored states, a step lands where the tree is asked.
    rows = np.arange(0, len(tables.reward), 7)
    cells = tables.assign_cells(tables.obs[rows])
    keep = tables.counts[cells] > 0
    rows, cells = rows[keep], cells[keep]
    batch = dyn.step(
        cells,
        tables.obs[rows],
        np.zeros(len(rows), dtype=np.int64),
        tables.action[rows].astype(np.int64).reshape(-1),
        np.full(len(rows), 0.5),
    )
    np.testing.assert_array_equal(batch.terminated, dyn.termination(batch.next_obs))
    assert batch.terminated.any() and not batch.terminated.all()


def test_eval_sim_counts_the_ends_it_catches(cartpole) -> None:
    tables, held = cartpole
    caught, false_alarms = {}, {}
    for terminate in ("stored", "tree"):
        config = SimEnvConfig(next_obs="delta", terminate=terminate)
        report = evaluate_fidelity(tables, held, horizon=5, horizons=(1, 5), config=config)
        ends = report["one_step"]["terminations"]
        assert report["options"]["terminate"] == terminate
        assert ends["real"] == int(held["terminated"].sum()) > 20
        caught[terminate], false_alarms[terminate] = ends["caught"], ends["false_alarms"]
    # CartPole ends at |angle| > 0.2095 or |x| > 2.4: thresholds a tree finds, a stored
    # neighbour's flag (a transition that started nearby) only sometimes. (Measured: 78%
    # of 69 ends caught and 0.3% false alarms, against 38% and 3.1%.)
    assert caught["tree"] > 0.6 and caught["tree"] > caught["stored"] + 0.2
    assert false_alarms["tree"] < false_alarms["stored"] < 0.05


def test_the_option_is_checked_and_recorded() -> None:
    from rehearsal_data.errors import InputError

    with pytest.raises(InputError, match="terminate"):
        SimEnvConfig(terminate="bogus")  # type: ignore[arg-type]
    assert SimEnvConfig().terminate == "stored"


def test_a_cli_flag_and_a_grid_key(tmp_path: Path) -> None:
    from rehearsal_data.train.presets import config_from_keys

    cfg = config_from_keys({"sim_terminate": "tree"}, env_id="CartPole-v1", out=str(tmp_path))
    assert cfg.sim_options.terminate == "tree"


def test_fitted_on_the_tables_as_on_their_arrays(cartpole, monkeypatch) -> None:
    tables, held = cartpole
    monkeypatch.setattr(termination, "MAX_FIT_ROWS", 1000)  # the sampled path too
    for seed in (0, 1):
        from_tables = TerminationTree.from_tables(tables, seed=seed)
        from_arrays = TerminationTree.fit(tables.next_obs, tables.terminated, seed=seed)
        np.testing.assert_array_equal(from_tables(held["next_obs"]), from_arrays(held["next_obs"]))
