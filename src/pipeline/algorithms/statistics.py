"""The statistics the evaluation reports beside its means: bootstrap confidence intervals and a
censoring-aware paired test of the steps to the reference line.

Pure functions of arrays; randomness comes in as a generator (:func:`ci_rng` derives one per
method and metric from a seed, so a confidence interval does not depend on which other methods
or metrics were summarised before it).
"""

from __future__ import annotations

import zlib

import numpy as np
from scipy import stats

CI_LEVEL = 0.95
"""Confidence level of every interval the metrics report (``<x>_ci95``)."""
BOOTSTRAP_RESAMPLES = 2000
"""Bootstrap resamples per interval: the percentile interval's end points then move by about
1 % of its width between seeds, far below the rounding the report shows."""
WILCOXON_ZERO_METHOD = "zsplit"
"""How the censored Wilcoxon test treats zero differences (:func:`censored_wilcoxon_p`)."""


def ci_rng(seed: int, *names: str) -> np.random.Generator:
    """A generator for one interval, from ``seed`` and stable names (method, metric key).

    ``zlib.crc32`` of each name, not Python's ``hash`` (salted per process), so the same
    seed and names give the same stream in every run and whatever the order of the calls.
    """
    return np.random.default_rng([int(seed), *(zlib.crc32(n.encode("utf-8")) for n in names)])


def bootstrap_ci(
    values: np.ndarray,
    rng: np.random.Generator,
    n_resamples: int = BOOTSTRAP_RESAMPLES,
    level: float = CI_LEVEL,
) -> tuple[float, float] | None:
    """Percentile bootstrap interval of the mean of the finite ``values``.

    values : (n,) float
        One number per run; NaN and inf are left out (a run without the number).
    Returns ``(lo, hi)``, the ``(1 - level) / 2`` and ``(1 + level) / 2`` quantiles of the means
    of ``n_resamples`` resamples drawn with replacement; None for fewer than 2 finite values.

    Written with numpy rather than :func:`scipy.stats.bootstrap`: the resampling is one
    ``rng.integers`` call whose stream numpy keeps stable, whereas scipy has renamed its
    generator argument (``random_state`` -> ``rng``) and may change its draws between versions.
    The percentile interval (not BCa) because BCa's jackknife fails on the constant samples
    that counts of rare events give (0 over-cuts in every run): there it returns ``(v, v)``.
    """
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must lie in (0, 1), got {level}")
    if n_resamples < 1:
        raise ValueError(f"n_resamples must be >= 1, got {n_resamples}")
    x = np.asarray(values, dtype=np.float64).ravel()
    x = x[np.isfinite(x)]
    if x.size < 2:
        return None
    means = x[rng.integers(0, x.size, size=(n_resamples, x.size))].mean(axis=1)
    lo, hi = np.quantile(means, [(1.0 - level) / 2.0, (1.0 + level) / 2.0])
    return float(lo), float(hi)


def censored_wilcoxon_p(a: np.ndarray, b: np.ndarray) -> float | None:
    """Two-sided Wilcoxon signed-rank p-value of paired steps-to-reference, censored at T + 1.

    a, b : (n,) float
        Steps to the reference line of run r of two methods; a run that never reached it holds
        T + 1, the censoring value. Pairs with a value that is not finite are left out.
    Returns None with fewer than 2 pairs or when every pair is equal (nothing to test).

    Why a rank test on censored values is valid here: the censoring value T + 1 is larger
    than every observed value (a reached run has t <= T) and the same for both methods, so
    ``min(steps, T + 1)`` is a monotone map of the true steps. Under the null hypothesis that
    the two runs of a pair are exchangeable, their censored values are exchangeable too, the
    paired differences are symmetric about 0, and the signed-rank test holds its level. Each
    pair's sign is right (a censored run is slower than a reached one); a difference with a
    censored member is a lower bound of the true one, which only costs power. Two censored
    runs tie at T + 1: a zero difference, no evidence either way.

    Zero differences (such ties, or equal steps) use ``zero_method="zsplit"``: their ranks are
    split evenly between the positive and negative sums, so they stay in the test and pull it
    towards "no difference" instead of being dropped ("wilcox"), which would test only the
    pairs that differ and overstate the evidence when many runs of both methods never reach
    the line. With zeros or ties and n <= 13, scipy computes the p-value by enumerating all
    2^n sign flips (exact given the ranks); above that, the normal approximation with its tie
    correction (no continuity correction); without zeros or ties, the exact distribution.
    The paper's paired t-test on the same numbers treats T + 1 as an observed value and
    assumes normal differences; it is kept beside this one, labelled as the paper's.
    """
    x, y = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if x.shape != y.shape:
        raise ValueError(f"paired samples need the same shape, got {x.shape} and {y.shape}")
    ok = np.isfinite(x) & np.isfinite(y)
    d = x[ok] - y[ok]
    if d.size < 2 or np.all(d == 0.0):
        return None
    p = float(stats.wilcoxon(d, zero_method=WILCOXON_ZERO_METHOD).pvalue)
    return p if np.isfinite(p) else None
