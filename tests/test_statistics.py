"""Bootstrap intervals and the censored Wilcoxon test of steps to the reference line, against
answers computed by hand (tier 1) and for determinism (tier 4)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy import stats

from pipeline.algorithms.evaluation import _paired_p
from pipeline.algorithms.statistics import bootstrap_ci, censored_wilcoxon_p, ci_rng

# --- bootstrap intervals --------------------------------------------------------------------


def test_bootstrap_interval_holds_the_mean_and_shrinks_with_n() -> None:
    sample = np.random.default_rng(0).normal(1.0, 0.5, size=400)
    small = bootstrap_ci(sample[:10], np.random.default_rng(1))
    large = bootstrap_ci(sample, np.random.default_rng(1))
    assert small is not None and large is not None
    assert small[0] < sample[:10].mean() < small[1]
    assert large[0] < sample.mean() < large[1]
    # The width of a mean's interval falls as 1 / sqrt(n): 40 times the runs, about 1/6 the width.
    assert (large[1] - large[0]) < 0.3 * (small[1] - small[0])
    # About 2 x 1.96 standard errors wide.
    se = sample.std(ddof=1) / np.sqrt(sample.size)
    assert large[1] - large[0] == pytest.approx(2 * 1.96 * se, rel=0.15)


def test_bootstrap_interval_is_fixed_by_the_seed() -> None:
    x = np.array([0.9, 1.1, 0.95, 1.3, 0.85, 1.0])
    a = bootstrap_ci(x, ci_rng(3, "Proposed", "final_shape_error_mean"))
    b = bootstrap_ci(x, ci_rng(3, "Proposed", "final_shape_error_mean"))
    c = bootstrap_ci(x, ci_rng(3, "Geometric", "final_shape_error_mean"))
    assert a == b and a != c
    assert bootstrap_ci(x, ci_rng(4, "Proposed", "final_shape_error_mean")) != a


def test_bootstrap_interval_needs_two_finite_values() -> None:
    rng = np.random.default_rng(0)
    assert bootstrap_ci(np.array([]), rng) is None
    assert bootstrap_ci(np.array([1.0]), rng) is None
    assert bootstrap_ci(np.array([1.0, np.nan, np.inf]), rng) is None
    assert bootstrap_ci(np.array([2.0, 2.0, 2.0]), rng) == (2.0, 2.0)  # a constant: no spread
    ci = bootstrap_ci(np.array([1.0, np.nan, 3.0]), rng)
    assert ci is not None and 1.0 <= ci[0] <= ci[1] <= 3.0
    with pytest.raises(ValueError, match="level"):
        bootstrap_ci(np.array([1.0, 2.0]), rng, level=95)


# --- the censored Wilcoxon test -------------------------------------------------------------


def _by_hand(a: list[float], b: list[float]) -> float:
    """Two-sided signed-rank p by enumerating all 2^n sign flips; zeros ("zsplit") give half their
    rank to each sign, ranks of |d| are averaged over ties."""
    d = np.asarray(a) - np.asarray(b)
    ranks = stats.rankdata(np.abs(d))

    def r_plus(signs: np.ndarray) -> float:
        e = d * signs
        return float(ranks[e > 0].sum() + 0.5 * ranks[e == 0].sum())

    observed = r_plus(np.ones(d.size))
    null = np.array([r_plus(np.array(s)) for s in itertools.product((1.0, -1.0), repeat=d.size)])
    return min(1.0, 2.0 * float(min(np.mean(null >= observed), np.mean(null <= observed))))


T = 40
NEVER = T + 1
CASES: dict[str, tuple[list[float], list[float]]] = {
    # Geometric one step slower in five pairs and never reaching the line in one: all signs one way.
    "one-sided": ([11.0, 12, 11, 13, 12, NEVER], [10.0, 11, 10, 12, 11, 20]),
    # Both censored in two pairs (ties at T + 1: zero differences), mixed signs elsewhere.
    "ties at the censor": ([NEVER, NEVER, 15, 18, 12, 30, 22], [NEVER, NEVER, 14, 20, 10, 25, 21]),
    # No zeros, no ties: scipy's exact distribution.
    "exact": ([5.0, 9, 14, 20, 3, 8], [4.0, 11, 10, 12, 6, 1]),
}


@pytest.mark.parametrize("case", list(CASES))
def test_censored_wilcoxon_matches_the_sign_flips_by_hand(case: str) -> None:
    a, b = CASES[case]
    p = censored_wilcoxon_p(np.array(a), np.array(b))
    assert p == pytest.approx(_by_hand(a, b))
    assert p == pytest.approx(stats.wilcoxon(np.subtract(a, b), zero_method="zsplit").pvalue)


def test_censored_wilcoxon_without_a_test() -> None:
    assert censored_wilcoxon_p(np.array([NEVER, NEVER, 3.0]), np.array([NEVER, NEVER, 3.0])) is None
    assert censored_wilcoxon_p(np.array([1.0]), np.array([2.0])) is None
    assert censored_wilcoxon_p(np.array([1.0, np.nan, 4.0]), np.array([2.0, 3.0, np.nan])) is None
    with pytest.raises(ValueError, match="shape"):
        censored_wilcoxon_p(np.array([1.0, 2.0]), np.array([1.0]))


def test_the_censoring_value_moves_the_t_test_but_not_the_ranks() -> None:
    """Where they disagree, and why the report shows both: one run that never reaches the line
    counts T + 1, an arbitrary number. The paired t-test reads it as a 30-step difference, whose
    spread swamps five consistent one-step differences (p > 0.05), and its p-value changes with
    T; the signed-rank test sees six pairs one way (p = 2 / 2^6) for any censoring value above
    every observed one."""
    a, b = CASES["one-sided"]
    later = [100.0 if x == NEVER else x for x in a]  # the same runs, censored at T + 1 = 100
    w, w_later = (
        censored_wilcoxon_p(np.array(a), np.array(b)),
        censored_wilcoxon_p(np.array(later), np.array(b)),
    )
    t, t_later = _paired_p(np.array(a), np.array(b)), _paired_p(np.array(later), np.array(b))
    assert w == w_later == pytest.approx(2 / 2**6)
    assert t is not None and t_later is not None
    assert t > 0.05 and t_later > t
    assert t == pytest.approx(stats.ttest_rel(a, b).pvalue)
