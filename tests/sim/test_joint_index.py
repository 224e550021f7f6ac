"""JointIndex: one batch over crowded and scanned cells, against a float64 brute force."""

from __future__ import annotations

import numpy as np
import pytest

from rehearsal_data.sim import joint_index
from rehearsal_data.sim.joint_index import JointIndex


def joint_table(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Scaled actions and observations of three cells (float32 values, as scaling gives):
    a crowded one of 3,000 rows whose rows 100-199 repeat rows 0-99 exactly (exact ties),
    a small one of 40 rows, an empty one and another of 500 rows."""
    rng = np.random.default_rng(seed)
    counts = np.array([3000, 40, 0, 500])
    act = rng.uniform(-1.5, 1.5, (counts.sum(), 3)).astype(np.float32).astype(np.float64)
    obs = rng.normal(size=(counts.sum(), 5)).astype(np.float32).astype(np.float64)
    act[100:200], obs[100:200] = act[:100], obs[:100]
    return act, obs, np.r_[0, np.cumsum(counts)]


def brute_force(
    act: np.ndarray, obs: np.ndarray, offsets: np.ndarray, weight: float, cells, qa, qo
) -> tuple[np.ndarray, np.ndarray]:
    """Each query alone, float64: the nearest row of its cell (the lowest of exact ties)."""
    rows, dist = [], []
    for c, a, o in zip(cells, qa, qo, strict=True):
        lo, hi = offsets[c], offsets[c + 1]
        d2 = ((act[lo:hi] - a) ** 2).sum(axis=1) + weight * ((obs[lo:hi] - o) ** 2).sum(axis=1)
        rows.append(lo + int(d2.argmin()))
        dist.append(float(np.sqrt(d2.min())))
    return np.array(rows), np.array(dist)


@pytest.mark.parametrize("weight", [1.0, 0.3, 0.0])
def test_a_mixed_batch_gets_the_float64_nearest_in_every_cell(
    weight: float, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Cells 0 and 3 take the matrix products (300 x 3000 and 100 x 500 pairs reach the
    # threshold), cell 1 the FAISS scan; the queries come interleaved, so the answers
    # must land back at each query's own place.
    monkeypatch.setattr(joint_index, "CROWDED_PAIRS", 40_000)
    act, obs, offsets = joint_table(0)
    index = JointIndex(act, obs, offsets, weight)
    rng = np.random.default_rng(1)
    cells = rng.permutation(np.repeat([0, 1, 3], [300, 60, 100]))
    # Half the crowded cell's queries sit exactly on a duplicated row: an exact tie of
    # two rows at distance 0, which must go to the lower one.
    on_row = np.flatnonzero(cells == 0)[:150]
    qa = rng.uniform(-1.5, 1.5, (len(cells), 3))
    qo = rng.normal(size=(len(cells), 5))
    qa[on_row], qo[on_row] = act[100 + on_row % 100], obs[100 + on_row % 100]
    assert index._crowded_queries(cells).tolist() == (cells != 1).tolist()
    rows, dist = index.search(cells, qa, qo, 1)
    want_rows, want_dist = brute_force(act, obs, offsets, weight, cells, qa, qo)
    np.testing.assert_array_equal(rows[:, 0], want_rows)
    assert set(rows[on_row, 0]) <= set(range(100))  # the lower of each duplicated pair
    np.testing.assert_allclose(dist[:, 0], want_dist, rtol=1e-6, atol=1e-6)
    assert set(index._crowded) == {0, 3}


def test_the_crowded_path_answers_as_the_scan_does(monkeypatch: pytest.MonkeyPatch) -> None:
    # The same batch, every cell crowded, then every cell scanned: the same rows (no
    # near-ties in this batch: continuous random queries) and distances.
    act, obs, offsets = joint_table(2)
    rng = np.random.default_rng(3)
    cells = rng.choice([0, 1, 3], 400)
    qa, qo = rng.uniform(-1.5, 1.5, (400, 3)), rng.normal(size=(400, 5))
    monkeypatch.setattr(joint_index, "CROWDED_PAIRS", 1)
    crowded = JointIndex(act, obs, offsets, 1.0).search(cells, qa, qo, 1)
    monkeypatch.setattr(joint_index, "CROWDED_PAIRS", 1 << 62)
    scanned = JointIndex(act, obs, offsets, 1.0).search(cells, qa, qo, 1)
    np.testing.assert_array_equal(crowded[0], scanned[0])
    np.testing.assert_allclose(crowded[1], scanned[1], rtol=1e-6, atol=1e-6)
