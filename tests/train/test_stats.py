from __future__ import annotations

import numpy as np
import pytest

from rehearsal_data.train.stats import bootstrap_ci, iqm, summarize


def test_iqm_trims_a_quarter_each_side() -> None:
    assert iqm([1, 2, 3, 4, 100, 200, 300, 1000]) == pytest.approx(np.mean([3, 4, 100, 200]))
    assert iqm([5.0]) == 5.0
    assert iqm([1.0, 2.0, 3.0]) == 2.0  # floor(3/4) = 0 cut: plain mean


def test_bootstrap_ci_brackets_the_mean_and_is_seeded() -> None:
    x = np.random.default_rng(1).normal(10.0, 2.0, 50)
    low, high = bootstrap_ci(x, seed=3)
    assert low < x.mean() < high
    assert (low, high) == bootstrap_ci(x, seed=3)
    assert bootstrap_ci(x, seed=4) != (low, high)
    # ~ mean ± 1.96 σ/√n for a normal sample
    half = 1.96 * x.std(ddof=1) / np.sqrt(x.size)
    assert high - low == pytest.approx(2 * half, rel=0.2)


def test_bootstrap_ci_of_iqm_matches_generic_path() -> None:
    x = np.arange(12.0) ** 2
    fast = bootstrap_ci(x, iqm, seed=0, resamples=500)
    slow = bootstrap_ci(x, lambda v: iqm(v), seed=0, resamples=500)
    assert fast == pytest.approx(slow)


def test_degenerate_inputs() -> None:
    assert np.isnan(bootstrap_ci([])[0])
    assert bootstrap_ci([7.0]) == (7.0, 7.0)
    assert summarize([]).n == 0


def test_summarize_hopper_like_seeds() -> None:
    s = summarize([13, 992, 13, 1005, 1001], threshold=1100, seed=0)
    assert s.n == 5 and s.max == 1005 and s.min == 13
    assert s.share_above == 0.0
    assert s.mean_low <= s.mean <= s.mean_high
    assert summarize([1200, 900], threshold=1100).share_above == 0.5
