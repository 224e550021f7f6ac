"""The simulator's tables: rows read from the artifact's own arrays, whole tables on demand."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

import rehearsal_data  # noqa: F401  (registers rehearsal/Sim-v0)
from rehearsal_data.sim.artifact import SimArtifact
from rehearsal_data.sim.compiler import CompileConfig, compile_arrays
from rehearsal_data.sim.tables import TABLE_NAMES, SimTables, tables_of


@pytest.fixture
def artifact(tmp_path: Path) -> SimArtifact:
    rng = np.random.default_rng(1)
    n = 300
    obs = rng.standard_normal((n, 3)) * [1.0, 5.0, 0.1]
    cols = {
        "obs": obs,
        "action": rng.uniform(-2, 2, (n, 2)),
        "reward": rng.standard_normal(n),
        "next_obs": obs + 0.01,
        "terminated": np.zeros(n, bool),
    }
    return compile_arrays(
        cols,
        tmp_path / "sim",
        CompileConfig(cells=6),
        observation_space=spaces.Box(-np.inf, np.inf, (3,)),
        action_space=spaces.Box(-2.0, 2.0, (2,)),
    )


def test_rows_equal_the_whole_float64_tables(artifact: SimArtifact) -> None:
    lazy, whole = SimTables.from_artifact(artifact), SimTables.from_artifact(artifact)
    rows = np.array([0, 5, 5, 299, 17])
    for name in TABLE_NAMES:
        table = getattr(whole, name)
        assert table.dtype == np.float64 and table.shape[0] == 300
        got = lazy.rows(name, rows)
        assert got.dtype == np.float64
        np.testing.assert_array_equal(got, table[rows])
        np.testing.assert_array_equal(lazy.rows(name, slice(10, 20)), table[10:20])
        np.testing.assert_array_equal(whole.rows(name, rows), table[rows])  # from the built one
    np.testing.assert_array_equal(whole.obs, np.asarray(artifact.obs, dtype=np.float64))
    with pytest.raises(KeyError, match="unknown table 'reward'"):
        lazy.rows("reward", rows)


def test_stepping_the_paper_lookup_builds_no_whole_table(artifact: SimArtifact) -> None:
    env = gym.make_vec(
        "rehearsal/Sim-v0", num_envs=4, vectorization_mode="vector_entry_point", artifact=artifact
    )
    env.reset(seed=0)
    for _ in range(20):
        env.step(np.zeros((4, 2)))
    tables = tables_of(artifact)
    # The tables hold the artifact's mapped arrays; no private float64 copy was made.
    assert not set(TABLE_NAMES) & set(vars(tables))
    assert tables.reward.base is not None and np.shares_memory(tables.reward, artifact.reward)
