"""Discretizers: exact cells on tiny data, scikit-learn conformance, plain-file state."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from sklearn.base import clone
from sklearn.exceptions import NotFittedError
from sklearn.utils.estimator_checks import parametrize_with_checks

from rehearsal_data.errors import InputError
from rehearsal_data.sim.discretizers import (
    DISCRETIZERS,
    AutoDiscretizer,
    Discretizer,
    GridDiscretizer,
    KMeansDiscretizer,
    distinct_per_cell,
    make_discretizer,
)

# Four well-separated clumps of three points each, in 2-D.
CLUMPS = np.array(
    [[0.0, 0.0], [0.1, 0.0], [0.0, 0.1]]
    + [[10.0, 0.0], [10.1, 0.0], [10.0, 0.1]]
    + [[0.0, 10.0], [0.1, 10.0], [0.0, 10.1]]
    + [[10.0, 10.0], [10.1, 10.0], [10.0, 10.1]]
)


def _same_partition(cells: np.ndarray, groups: np.ndarray) -> bool:
    pairs = {(int(c), int(g)) for c, g in zip(cells, groups, strict=True)}
    return len(pairs) == len(set(cells.tolist())) == len(set(groups.tolist()))


def _expected_failed_checks(estimator: Discretizer) -> dict[str, str]:
    if isinstance(estimator, KMeansDiscretizer):
        return {
            "check_sample_weight_equivalence_on_dense_data": (
                "FAISS k-means seeds from a random sample; repeated points change that sample"
            ),
            "check_fit2d_1sample": "more cells than samples is refused with rehearsal's own message",
        }
    return {}


@parametrize_with_checks(
    [
        KMeansDiscretizer(n_cells=3),
        GridDiscretizer(min_transitions=2),
        AutoDiscretizer(target_per_cell=3),
    ],
    expected_failed_checks=_expected_failed_checks,
    xfail_strict=True,
)
def test_sklearn_conformance(estimator: Discretizer, check) -> None:  # type: ignore[no-untyped-def]
    check(estimator)


@pytest.mark.parametrize(
    "make",
    [
        lambda: KMeansDiscretizer(n_cells=4, random_state=0),
        lambda: GridDiscretizer(min_transitions=2),
        lambda: AutoDiscretizer(target_per_cell=3),
    ],
)
def test_assign_is_transform_without_the_validation(make) -> None:
    import pickle

    rng = np.random.default_rng(0)
    d = make().fit(CLUMPS)
    queries = rng.uniform(-2, 12, (200, 2))
    np.testing.assert_array_equal(d.assign(queries), d.transform(queries))
    assert d.assign(queries[:1]).dtype == np.int64
    # The k-means index cached by assign neither pickles nor outlives a refit.
    again = pickle.loads(pickle.dumps(d))
    np.testing.assert_array_equal(again.assign(queries), d.transform(queries))
    d.fit(CLUMPS[::-1] + 100.0)
    np.testing.assert_array_equal(d.assign(queries + 100.0), d.transform(queries + 100.0))
    with pytest.raises(InputError, match=r"shape \(n, 2\)"):
        d.assign(queries[:, :1])


def test_kmeans_finds_the_four_clumps() -> None:
    d = KMeansDiscretizer(n_cells=4, random_state=0).fit(CLUMPS)
    cells = d.transform(CLUMPS)
    assert d.n_cells_ == 4 and d.cell_centers_.shape == (4, 2)
    assert _same_partition(cells, np.repeat(np.arange(4), 3))
    # An unseen point goes to the nearest centroid.
    assert d.transform([[9.0, 9.5]])[0] == cells[-1]


def test_kmeans_is_deterministic_for_a_seed() -> None:
    x = np.random.default_rng(0).standard_normal((2000, 4))
    a = KMeansDiscretizer(n_cells=32, random_state=7).fit(x)
    b = KMeansDiscretizer(n_cells=32, random_state=7).fit(x)
    np.testing.assert_array_equal(a.cell_centers_, b.cell_centers_)
    np.testing.assert_array_equal(a.transform(x), b.transform(x))


def test_kmeans_refuses_more_cells_than_samples() -> None:
    with pytest.raises(InputError, match="--cells 13 exceeds the 12 transitions"):
        KMeansDiscretizer(n_cells=13).fit(CLUMPS)


def test_grid_splits_the_widest_dimension_at_the_median() -> None:
    # x spans 0..7, y spans 0..1: the first split is on x, between 3 and 4.
    x = np.array([[float(i), (i % 2) * 1.0] for i in range(8)])
    d = GridDiscretizer(min_transitions=4).fit(x)
    assert d.n_cells_ == 2
    assert d.split_feature_[0] == 0 and d.split_threshold_[0] == 3.5
    np.testing.assert_array_equal(d.transform(x), [0, 0, 0, 0, 1, 1, 1, 1])
    np.testing.assert_array_equal(d.transform([[3.4, 0.0], [3.6, 0.0]]), [0, 1])
    np.testing.assert_allclose(d.cell_centers_, [[1.5, 0.5], [5.5, 0.5]])


def test_grid_every_cell_holds_at_least_min_transitions() -> None:
    x = np.random.default_rng(1).standard_normal((5000, 3)) ** 3  # dense core, sparse tails
    d = GridDiscretizer(min_transitions=10).fit(x)
    counts = np.bincount(d.transform(x), minlength=d.n_cells_)
    assert counts.min() >= 10
    assert counts.max() < 40  # a cell of >= 20 would have been split (median halves)
    assert d.n_cells_ > 5000 / 40


def test_grid_cell_limit_splits_the_most_populated_first() -> None:
    x = np.concatenate(
        [np.zeros((90, 1)) + np.linspace(0, 1, 90)[:, None], 100 + np.arange(10.0)[:, None]]
    )
    d = GridDiscretizer(min_transitions=1, n_cells=3).fit(x)
    counts = np.bincount(d.transform(x), minlength=3)
    assert d.n_cells_ == 3
    # Root (100) splits into 50 | 50; then the left 50 (the dense part) splits, not the right.
    assert sorted(counts.tolist()) == [25, 25, 50]


def test_grid_handles_ties_at_the_median() -> None:
    x = np.array([[0.0]] * 6 + [[1.0]] * 2)
    d = GridDiscretizer(min_transitions=2).fit(x)
    np.testing.assert_array_equal(d.transform(x), [0] * 6 + [1] * 2)


def test_grid_sample_weight_counts_real_transitions() -> None:
    x = np.arange(8.0)[:, None]
    # Each sample stands for 10 transitions: min_transitions=20 allows cells of 2 samples.
    d = GridDiscretizer(min_transitions=20).fit(x, sample_weight=np.full(8, 10.0))
    assert d.n_cells_ == 4


def test_distinct_per_cell_counts_exact_matches() -> None:
    cells = np.array([0, 0, 0, 1, 1, 2])
    actions = np.array([[1.0, 0.0], [1.0, 0.0], [1.0, 1.0], [2.0, 2.0], [2.0, 2.0], [0.0, 0.0]])
    np.testing.assert_array_equal(distinct_per_cell(cells, actions, 4), [2, 1, 1, 0])
    # -0.0 and 0.0 are the same action.
    np.testing.assert_array_equal(
        distinct_per_cell(np.array([0, 0]), np.array([-0.0, 0.0]), 1), [1]
    )


def test_auto_keeps_the_finest_granularity_with_enough_distinct_actions() -> None:
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 1, (4000, 2))
    actions = rng.integers(0, 3, (4000, 1)).astype(float)
    d = AutoDiscretizer(base="grid", target_per_cell=10).fit(x, actions)
    assert d.search_[0]["cells"] == 400 and d.search_[0]["share"] >= 0.5
    assert d.n_cells_ == 400 and len(d.search_) == 1


def test_auto_coarsens_when_cells_hold_one_action() -> None:
    # The action is a deterministic function of x (a policy): small cells hold one action.
    x = np.linspace(0, 1, 4000)[:, None]
    actions = np.floor(x * 100)  # 100 bands of 40 samples, one action each
    d = AutoDiscretizer(base="grid", target_per_cell=10, min_share=0.9).fit(x, actions)
    shares = [s["share"] for s in d.search_]
    assert shares[-1] >= 0.9 > shares[0]
    assert d.n_cells_ < 400
    assert [s["cells"] for s in d.search_] == sorted((s["cells"] for s in d.search_), reverse=True)


def test_auto_without_actions_keeps_the_finest() -> None:
    x = np.random.default_rng(0).uniform(0, 1, (1000, 2))
    assert AutoDiscretizer(target_per_cell=10).fit(x).n_cells_ == 100


def test_auto_kmeans_respects_the_cap() -> None:
    x = np.random.default_rng(0).uniform(0, 1, (1000, 2))
    d = AutoDiscretizer(base="kmeans", max_cells=16).fit(x)
    assert d.n_cells_ == 16
    assert d.search_ == [{"cells": 16, "per_cell": 10.0, "share": None, "capped": True}]


@pytest.mark.parametrize(
    "make",
    [
        lambda: KMeansDiscretizer(n_cells=5, random_state=3),
        lambda: GridDiscretizer(min_transitions=4),
        lambda: AutoDiscretizer(base="kmeans", target_per_cell=20),
    ],
)
def test_state_round_trips_through_json_and_npz_without_pickle(make, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    x = np.random.default_rng(2).standard_normal((300, 3))
    d = make().fit(x, np.random.default_rng(3).integers(0, 2, (300, 1)))
    paths = d.save(tmp_path)
    assert [p.name for p in paths] == ["discretizer.json", "discretizer.npz"]
    state = json.loads(paths[0].read_text())
    assert state["type"] == d.kind and state["params"] == d.get_params(deep=False)
    again = Discretizer.load(tmp_path)
    assert type(again) is type(d) and again.n_cells_ == d.n_cells_
    np.testing.assert_array_equal(again.transform(x), d.transform(x))
    # Saving the same fit again writes the very same bytes (the artifact's checksums rely on it).
    first = paths[1].read_bytes()
    d.save(tmp_path)
    assert paths[1].read_bytes() == first


def test_clone_and_set_params_work() -> None:
    d = clone(KMeansDiscretizer(n_cells=4)).set_params(n_cells=2)
    assert d.n_cells == 2
    with pytest.raises(NotFittedError):
        d.transform(CLUMPS)


def test_make_discretizer_maps_the_compile_options() -> None:
    assert isinstance(make_discretizer("kmeans", 7), KMeansDiscretizer)
    assert make_discretizer("grid", 7).get_params()["n_cells"] == 7
    auto = make_discretizer("kmeans", "auto", min_transitions=5)
    assert isinstance(auto, AutoDiscretizer) and auto.base == "kmeans" and auto.target_per_cell == 5
    assert make_discretizer("auto", "auto").base == "grid"
    assert set(DISCRETIZERS) == {"kmeans", "grid", "auto"}
    with pytest.raises(InputError, match="--discretizer must be one of"):
        make_discretizer("tree", 4)
    with pytest.raises(
        InputError, match="--cells must be a positive integer or 'auto', got 'many'"
    ):
        make_discretizer("grid", "many")
    with pytest.raises(InputError, match="--discretizer auto picks the cells itself"):
        make_discretizer("auto", 8)


def test_load_refuses_unknown_types(tmp_path: Path) -> None:
    d = GridDiscretizer(min_transitions=2).fit(CLUMPS)
    d.save(tmp_path)
    state = json.loads((tmp_path / "discretizer.json").read_text())
    state["type"] = "voronoi"
    (tmp_path / "discretizer.json").write_text(json.dumps(state))
    with pytest.raises(InputError, match="unknown discretizer type 'voronoi'"):
        Discretizer.load(tmp_path)


def _subsample(n: int, m: int, seed: int = 0) -> np.ndarray:
    return np.sort(np.random.default_rng(seed).choice(n, size=m, replace=False))


@pytest.mark.parametrize("discrete", [False, True])
def test_auto_scores_candidates_on_the_full_data_not_the_fit_sample(discrete: bool) -> None:
    # 20,000 transitions, the grid fitted on 2,000 of them (each standing for 10).
    rng = np.random.default_rng(0)
    n, m = 20_000, 2_000
    x = rng.uniform(0, 1, (n, 2))
    actions = rng.integers(0, 3, (n, 1)).astype(float) if discrete else rng.uniform(-1, 1, (n, 1))
    rows = _subsample(n, m)
    weight = np.full(m, n / m)

    def score_cells(candidate: Discretizer) -> np.ndarray:
        return candidate.transform(x)

    d = AutoDiscretizer(base="grid", target_per_cell=10).fit(
        x[rows], sample_weight=weight, score_cells=score_cells, score_y=actions
    )
    # The first candidate, n // 10 cells (one sampled row each, ~10 transitions each), is
    # kept: on the full data most transitions share their cell with other actions.
    assert [s["cells"] for s in d.search_] == [2000] and d.n_cells_ == 2000
    cells = d.transform(x)
    usable = distinct_per_cell(cells, actions, d.n_cells_)[cells] >= 2
    assert d.search_[0]["share"] == pytest.approx(usable.mean()) and usable.mean() > 0.8
    assert 5 <= np.median(np.bincount(cells, minlength=d.n_cells_)) <= 15
    # Scored on the sample alone, each cell shows one action and the candidate is refused.
    sample_only = AutoDiscretizer(base="grid", target_per_cell=10).fit(
        x[rows], actions[rows], sample_weight=weight
    )
    assert sample_only.search_[0]["share"] == 0.0 and sample_only.n_cells_ < 2000


def test_auto_full_data_scoring_still_coarsens_for_a_deterministic_policy() -> None:
    n, m = 20_000, 2_000
    x = np.linspace(0, 1, n)[:, None]
    actions = np.floor(x * 200)  # 200 bands of 100 transitions, one action each
    rows = _subsample(n, m)
    d = AutoDiscretizer(base="grid", target_per_cell=10, min_share=0.9).fit(
        x[rows],
        sample_weight=np.full(m, n / m),
        score_cells=lambda c: c.transform(x),
        score_y=actions,
    )
    shares = [s["share"] for s in d.search_]
    assert shares[0] < 0.9 <= shares[-1]
    assert d.n_cells_ < 2000


def test_auto_score_arguments_go_together() -> None:
    x = np.random.default_rng(0).uniform(0, 1, (100, 2))
    with pytest.raises(ValueError, match="score_cells and score_y go together"):
        AutoDiscretizer().fit(x, score_y=np.zeros(100))
    with pytest.raises(ValueError, match=r"score_cells returned shape \(100,\); expected \(50,\)"):
        AutoDiscretizer().fit(x, score_cells=lambda c: c.transform(x), score_y=np.zeros(50))
