"""SimDynamics.step on batches: the fast paths against a straightforward reference.

The reference takes each episode of the batch alone and does what the docs say, in
float64: the stored row of its cell nearest in joint space, the observation moved by that
row's change (clipped to the space), the k-means centre nearest to the moved observation.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from rehearsal_data.sim import joint_index
from rehearsal_data.sim.dynamics import SimDynamics
from rehearsal_data.sim.options import SimEnvConfig
from rehearsal_data.sim.tables import SimTables, tables_of
from tests.sim.simenv_helpers import compiled

#: Distances equal to within this share are ties (float32 rounding of the FAISS scan).
TIE = 1e-5


@pytest.fixture(scope="module")
def artifact(tmp_path_factory: pytest.TempPathFactory) -> Any:
    # ~100 transitions a cell: batches of a few hundred share cells, as rollouts do.
    return compiled(tmp_path_factory.mktemp("dynamics"), "Pendulum-v1", steps=2000, cells=20)


def nearest_or_tie(d2: np.ndarray, got: int) -> int:
    """The reference's pick, or ``got`` where ``got`` ties with it."""
    best = int(d2.argmin())
    return got if d2[got] <= d2[best] * (1 + TIE) + 1e-12 else best


def reference_step(
    artifact: Any, cells: np.ndarray, obs: np.ndarray, actions: np.ndarray, fast: Any
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows, next observations and next cells, one episode at a time (ties: ``fast``'s)."""
    t = tables_of(artifact)
    centres = getattr(artifact.discretizer, "discretizer_", artifact.discretizer).cell_centers_
    scaled_a, scaled_o = t.scale_action(actions), t.scale_obs(obs)
    rows = np.empty(len(cells), dtype=np.int64)
    for i, c in enumerate(cells):
        lo, hi = t.cell_offsets[c], t.cell_offsets[c + 1]
        d2 = ((t.scaled_action[lo:hi] - scaled_a[i]) ** 2).sum(axis=1)
        d2 += ((t.scaled_obs[lo:hi] - scaled_o[i]) ** 2).sum(axis=1)  # joint_obs_weight 1
        rows[i] = lo + nearest_or_tie(d2, int(fast.rows[i]) - lo)
    space = t.observation_space
    moved = np.clip(obs + t.next_obs[rows] - t.obs[rows], space.low, space.high)
    scaled = t.scale_obs(moved)
    next_cells = np.array(
        [
            nearest_or_tie(((centres.astype(np.float64) - x) ** 2).sum(axis=1), int(c))
            for x, c in zip(scaled, fast.next_cells, strict=True)
        ]
    )
    return rows, moved, next_cells


@pytest.mark.parametrize("path", ["scan", "matrix products"])
def test_batched_steps_match_the_reference(
    artifact: Any, path: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Every cell takes the FAISS scan, or every cell the crowded cells' matrix products.
    monkeypatch.setattr(joint_index, "CROWDED_PAIRS", 1 << 62 if path == "scan" else 1)
    t = tables_of(artifact)
    dynamics = SimDynamics(t, SimEnvConfig(lookup="joint", next_obs="delta", start="any"))
    rng = np.random.default_rng(7)
    n = 600
    start = rng.integers(0, t.n_rows, n)
    cells, obs = t.cell[start], t.obs[start]
    steps = np.zeros(n, dtype=np.int64)
    changed_cell = 0
    for _ in range(6):
        actions = rng.uniform(-2.0, 2.0, (n, t.act_dim))
        b = dynamics.step(cells, obs, steps, actions, np.zeros(n))
        rows, next_obs, next_cells = reference_step(artifact, cells, obs, actions, b)
        np.testing.assert_array_equal(b.rows, rows)
        np.testing.assert_array_equal(b.next_obs, next_obs)
        np.testing.assert_array_equal(b.next_cells, next_cells)
        changed_cell += int((b.next_cells != cells).sum())
        go_on = t.counts[b.next_cells] > 0
        cells, obs, steps = b.next_cells[go_on], b.next_obs[go_on], b.steps[go_on]
        n = len(cells)
    assert changed_cell > 500  # the moved observations really are assigned anew


def test_a_crowded_cell_takes_the_matrix_products(
    artifact: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    t = SimTables.from_artifact(artifact)  # its own joint index, not the cached tables'
    index_calls: list[int] = []
    dynamics = SimDynamics(t, SimEnvConfig(lookup="joint", next_obs="delta", start="any"))
    cell = int(np.argmax(t.counts))
    n = -(-joint_index.CROWDED_PAIRS // int(t.counts[cell]))  # just enough queries
    obs = t.obs[t.cell_offsets[cell] + np.arange(n) % t.counts[cell]]
    actions = np.random.default_rng(0).uniform(-2.0, 2.0, (n, t.act_dim))
    dynamics.step(np.full(n, cell), obs, np.zeros(n, dtype=np.int64), actions, np.zeros(n))
    index = t._joint_indexes[1.0]
    search = index.index.search
    monkeypatch.setattr(index.index, "search", lambda *a: index_calls.append(1) or search(*a))
    b = dynamics.step(np.full(n, cell), obs, np.zeros(n, dtype=np.int64), actions, np.zeros(n))
    assert index_calls == [] and set(index._crowded) == {cell}
    b1 = dynamics.step(
        np.full(n - 1, cell), obs[1:], np.zeros(n - 1, dtype=np.int64), actions[1:], np.zeros(n - 1)
    )
    assert index_calls == [1]  # one query fewer: below CROWDED_PAIRS, the FAISS scan
    np.testing.assert_array_equal(b.rows[1:], b1.rows)
