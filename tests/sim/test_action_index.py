"""The FAISS action index: exact nearest stored action within a cell, batched."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rehearsal_data.errors import InputError
from rehearsal_data.sim.action_index import ActionIndex

# Rows sorted by cell: cell 0 holds rows 0-2, cell 1 is empty, cell 2 holds rows 3-4.
ACTIONS = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 3.0], [5.0, 5.0], [-5.0, 5.0]], dtype=np.float32)
OFFSETS = np.array([0, 3, 3, 5])


@pytest.fixture
def index() -> ActionIndex:
    return ActionIndex.build(ACTIONS, OFFSETS)


def test_nearest_within_the_cell_only(index: ActionIndex) -> None:
    cells = np.array([0, 0, 2, 2])
    queries = np.array([[0.9, 0.1], [0.0, 2.0], [4.0, 4.0], [0.1, 0.0]], dtype=np.float32)
    rows, dist = index.search(cells, queries)
    assert rows.shape == (4, 1) and rows.dtype == np.int64 and dist.dtype == np.float32
    np.testing.assert_array_equal(rows[:, 0], [1, 2, 3, 3])
    # L2, not squared: |(0.9,0.1)-(1,0)| = sqrt(0.02); |(0,2)-(0,3)| = 1; |(4,4)-(5,5)| = sqrt(2).
    np.testing.assert_allclose(
        dist[:, 0], [np.sqrt(0.02), 1.0, np.sqrt(2.0), np.hypot(4.9, 5.0)], rtol=1e-5
    )


def test_k_nearest_are_sorted_and_padded(index: ActionIndex) -> None:
    rows, dist = index.search(np.array([0, 1, 2]), np.zeros((3, 2), dtype=np.float32), k=3)
    np.testing.assert_array_equal(rows[0], [0, 1, 2])
    np.testing.assert_allclose(dist[0], [0.0, 1.0, 3.0])
    # The empty cell has no neighbours; cell 2 has two.
    np.testing.assert_array_equal(rows[1], [-1, -1, -1])
    assert np.isinf(dist[1]).all()
    assert rows[2, 2] == -1 and np.isinf(dist[2, 2]) and set(rows[2, :2].tolist()) == {3, 4}


def test_matches_brute_force_on_random_data() -> None:
    rng = np.random.default_rng(0)
    n_cells, n = 50, 2000
    cells = np.sort(rng.integers(0, n_cells, n))
    actions = rng.standard_normal((n, 3)).astype(np.float32)
    offsets = np.concatenate([[0], np.cumsum(np.bincount(cells, minlength=n_cells))])
    index = ActionIndex.build(actions, offsets)
    q_cells = rng.integers(0, n_cells, 500)
    queries = rng.standard_normal((500, 3)).astype(np.float32)
    rows, dist = index.search(q_cells, queries)
    for i in range(500):
        members = np.arange(offsets[q_cells[i]], offsets[q_cells[i] + 1])
        d = np.linalg.norm(actions[members] - queries[i], axis=1)
        assert rows[i, 0] == members[np.argmin(d)]
        assert dist[i, 0] == pytest.approx(d.min(), rel=1e-4, abs=1e-5)


def test_save_and_load_round_trip(index: ActionIndex, tmp_path: Path) -> None:
    index.save(tmp_path / "index.faiss")
    again = ActionIndex.load(tmp_path / "index.faiss")
    assert (again.n_cells, again.dim, again.ntotal) == (3, 2, 5)
    q = np.array([[0.9, 0.1]], dtype=np.float32)
    np.testing.assert_array_equal(
        again.search(np.array([0]), q)[0], index.search(np.array([0]), q)[0]
    )


def test_bad_queries_are_refused(index: ActionIndex, tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"cell ids must lie in \[0, 3\), got \[0, 3\]"):
        index.search(np.array([0, 3]), np.zeros((2, 2), dtype=np.float32))
    with pytest.raises(InputError, match=r"expected \(1, 2\) actions for 1 cells, got \(1, 3\)"):
        index.search(np.array([0]), np.zeros((1, 3), dtype=np.float32))
    with pytest.raises(InputError, match="offsets ending at n"):
        ActionIndex.build(ACTIONS, np.array([0, 2]))
    (tmp_path / "junk.faiss").write_bytes(b"not an index")
    with pytest.raises(InputError, match=r"junk\.faiss: not a FAISS index"):
        ActionIndex.load(tmp_path / "junk.faiss")


def test_empty_batch(index: ActionIndex) -> None:
    rows, dist = index.search(np.zeros(0, dtype=np.int64), np.zeros((0, 2), dtype=np.float32), k=2)
    assert rows.shape == (0, 2) and dist.shape == (0, 2)
