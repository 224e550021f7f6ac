"""NearestPoints: the float64 nearest point, lowest index on ties, in bounded blocks."""

from __future__ import annotations

import numpy as np
import pytest

from rehearsal_data.sim import nearest
from rehearsal_data.sim.nearest import NearestPoints


def reference(points: np.ndarray, queries: np.ndarray) -> np.ndarray:
    """One query at a time, float64, ``argmin`` (the first of equal distances)."""
    return np.array([((points - q) ** 2).sum(axis=1).argmin() for q in queries], dtype=np.int64)


@pytest.mark.parametrize(
    ("n", "dim", "offset"),
    [(4096, 11, 0.0), (3000, 14, 0.0), (500, 3, 1e3), (7, 1, 0.0), (1, 5, 0.0)],
)
def test_the_float64_nearest_on_random_batches(n: int, dim: int, offset: float) -> None:
    # float32 values, as the simulator's scaled observations are; an offset far from 0
    # is what centring on the points' mean is for.
    rng = np.random.default_rng(n + dim)
    points = (rng.normal(size=(n, dim)) + offset).astype(np.float32)
    queries = (rng.normal(size=(700, dim)) * 1.5 + offset).astype(np.float32)
    got = NearestPoints(points)(queries)
    assert got.dtype == np.int64
    np.testing.assert_array_equal(got, reference(points.astype(np.float64), queries))


@pytest.mark.parametrize("path", ["products", "scan", "one query at a time"])
def test_every_path_gives_the_float64_nearest(path: str, monkeypatch: pytest.MonkeyPatch) -> None:
    # Batches of a few queries take FAISS's flat scan (top two, then the same check), and
    # a lone query its own short cut; all answer as the products do.
    monkeypatch.setattr(nearest, "SCAN_PAIRS", 1 if path == "products" else 1 << 40)
    rng = np.random.default_rng(3)
    points = rng.normal(size=(600, 6)).astype(np.float32)
    queries = np.concatenate([rng.normal(size=(200, 6)), points[:20]]).astype(np.float32)
    near = NearestPoints(points)
    if path == "one query at a time":
        got = np.concatenate([near(q[None]) for q in queries])
    else:
        got = near(queries)
    np.testing.assert_array_equal(got, reference(points.astype(np.float64), queries))
    # Near-ties beyond float32's resolution, decided in float64 on every path.
    close = NearestPoints(np.array([[1.0, 0.0], [-1.0 + 1e-9, 0.0], [5.0, 5.0]]))
    ties = np.array([[0.0, 0.0], [1e-8, 0.0]])
    singly = [int(close(t[None])[0]) for t in ties]
    assert close(ties).tolist() == singly == [1, 0]


def test_exact_ties_go_to_the_lowest_index() -> None:
    rng = np.random.default_rng(0)
    points = np.repeat(rng.normal(size=(40, 3)), 3, axis=0)  # each point three times
    queries = np.concatenate([points[::5], points[::7] + 1e-3])
    got = NearestPoints(points)(queries)
    np.testing.assert_array_equal(got, reference(points, queries))
    assert (got % 3 == 0).all()
    # A query halfway between two points: both at exactly the same distance.
    line = NearestPoints(np.array([[0.0], [1.0], [2.0]]))
    assert line(np.array([[0.5], [1.5], [1.0]])).tolist() == [0, 1, 1]


def test_near_ties_within_float32_rounding_are_decided_in_float64() -> None:
    # Two points whose distances to the query differ by far less than float32 resolves.
    points = np.array([[1.0, 0.0], [-1.0 + 1e-9, 0.0], [5.0, 5.0]])
    queries = np.array([[0.0, 0.0], [1e-8, 0.0]])
    assert NearestPoints(points)(queries).tolist() == [1, 0]
    np.testing.assert_array_equal(reference(points, queries), [1, 0])


def test_blocks_of_any_size_give_the_same_answer(monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(1)
    points, queries = rng.normal(size=(300, 4)), rng.normal(size=(50, 4))
    whole = NearestPoints(points)(queries)
    monkeypatch.setattr(nearest, "BLOCK_SCORES", 37)  # several point blocks per query block
    monkeypatch.setattr(nearest, "QUERY_BLOCK", 8)
    np.testing.assert_array_equal(NearestPoints(points)(queries), whole)
    np.testing.assert_array_equal(whole, reference(points, queries))


def test_no_queries() -> None:
    out = NearestPoints(np.eye(3))(np.zeros((0, 3)))
    assert out.shape == (0,) and out.dtype == np.int64
