"""Honest summaries of noisy RL results: bootstrap confidence intervals and the IQM.

RL returns vary wildly between seeds (see ``docs/benchmarks.md``), so every claim about
returns is made over several seeds with its spread. Following Agarwal et al. (2021,
"Deep RL at the edge of the statistical precipice", the rliable library), we report
the mean and the interquartile mean (IQM, the mean of the middle 50% of runs), each with
a 95% percentile-bootstrap confidence interval over seeds, and, for tasks with a known
plateau (Hopper's ~1000 for standing still), the share of seeds that clear it.

Example:
    >>> summary = summarize([990.0, 1003.0, 13.0, 1005.0, 1001.0], seed=0)
    >>> round(summary.mean), summary.n
    (802, 5)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

__all__ = ["Summary", "bootstrap_ci", "iqm", "summarize"]


def iqm(values: Sequence[float] | np.ndarray) -> float:
    """Interquartile mean: the mean of the values between the 25th and 75th percentiles.

    Uses the trimmed mean with 25% cut from each end (as rliable does), so for fewer than
    four values it is the plain mean of what remains after trimming
    ``floor(n / 4)`` from each end.
    """
    x = np.sort(np.asarray(values, dtype=np.float64))
    if x.size == 0:
        return float("nan")
    cut = int(np.floor(0.25 * x.size))
    return float(x[cut : x.size - cut].mean())


def bootstrap_ci(
    values: Sequence[float] | np.ndarray,
    statistic: Any = np.mean,
    *,
    confidence: float = 0.95,
    resamples: int = 10_000,
    seed: int = 0,
) -> tuple[float, float]:
    """Percentile-bootstrap confidence interval of ``statistic`` over ``values``.

    Args:
        values: one number per seed.
        statistic: a function of a 1-D array (``np.mean``, :func:`iqm`, ...).
        confidence: the interval's coverage.
        resamples: bootstrap resamples.
        seed: the resampling RNG's seed (same inputs and seed → same interval).

    Returns:
        (low, high); (nan, nan) for no values, (x, x) for a single value.
    """
    x = np.asarray(values, dtype=np.float64)
    if x.size == 0:
        return float("nan"), float("nan")
    if x.size == 1:
        return float(x[0]), float(x[0])
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, x.size, size=(resamples, x.size))
    samples = x[idx]
    if statistic is np.mean:
        stats = samples.mean(axis=1)
    elif statistic is iqm:
        cut = int(np.floor(0.25 * x.size))
        stats = np.sort(samples, axis=1)[:, cut : x.size - cut].mean(axis=1)
    else:
        stats = np.array([statistic(row) for row in samples])
    alpha = (1.0 - confidence) / 2.0
    low, high = np.quantile(stats, [alpha, 1.0 - alpha])
    return float(low), float(high)


@dataclass(frozen=True)
class Summary:
    """Across-seed summary of one figure (e.g. the return at 100k real steps)."""

    n: int
    mean: float
    mean_low: float
    mean_high: float
    iqm: float
    iqm_low: float
    iqm_high: float
    std: float
    min: float
    max: float
    share_above: float | None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def summarize(
    values: Sequence[float] | np.ndarray,
    *,
    threshold: float | None = None,
    seed: int = 0,
    resamples: int = 10_000,
) -> Summary:
    """Mean and IQM with 95% bootstrap CIs, spread, and the share of values above ``threshold``."""
    x = np.asarray(values, dtype=np.float64)
    if x.size == 0:
        nan = float("nan")
        return Summary(0, nan, nan, nan, nan, nan, nan, nan, nan, nan, None)
    m_lo, m_hi = bootstrap_ci(x, np.mean, seed=seed, resamples=resamples)
    i_lo, i_hi = bootstrap_ci(x, iqm, seed=seed, resamples=resamples)
    return Summary(
        n=int(x.size),
        mean=float(x.mean()),
        mean_low=m_lo,
        mean_high=m_hi,
        iqm=iqm(x),
        iqm_low=i_lo,
        iqm_high=i_hi,
        std=float(x.std(ddof=1)) if x.size > 1 else 0.0,
        min=float(x.min()),
        max=float(x.max()),
        share_above=None if threshold is None else float(np.mean(x > threshold)),
    )
