"""Comparing methods: the reference line, steps to it, paired tests and the t = 1 numbers,
on hand-made episodes whose answers are known."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from pipeline.algorithms.episode import STEP_COLUMNS, Episode
from pipeline.algorithms.evaluation import steps_to_reach, summarize


def _episode(errors: list[float], predicted_first: float, dz_first: float) -> Episode:
    """An episode with the given shape errors at t = 0..T and a first step's prediction."""
    steps = pd.DataFrame(0.0, index=range(len(errors) - 1), columns=list(STEP_COLUMNS))
    steps["t"] = np.arange(1, len(errors))
    steps["shape_error"] = errors[1:]
    steps["predicted_shape_error"] = np.nan
    steps.loc[0, "predicted_shape_error"] = predicted_first
    steps.loc[0, "dz"] = dz_first
    return Episode(steps, np.asarray(errors, dtype=np.float64), np.zeros((1, 3)))


# Six paired runs, T = 3. Geometric is worse than Proposed in every pair, but two of its runs
# are stuck near the start: a bimodal outcome the paired t-test cannot call significant.
PROPOSED = [1.00, 1.02, 0.98, 1.01, 0.99, 1.00]
GEOMETRIC = [9.5, 9.6, 1.10, 1.05, 1.08, 1.12]
GT = [0.90, 0.91, 0.89, 0.90, 0.90, 0.90]


def _runs() -> dict[str, list[Episode]]:
    def curve(final: float) -> list[float]:
        return [10.0, 5.0, max(final, 1.2) if final < 2 else final, final]

    return {
        "Proposed": [
            _episode(curve(f), 5.0 * (1.01 + 0.001 * (i - 2.5)), -1.5) for i, f in enumerate(PROPOSED)
        ],
        "Geometric": [
            _episode(curve(f), 5.0 * (0.5 + 0.01 * i), 6.0 + 0.1 * i) for i, f in enumerate(GEOMETRIC)
        ],
        "Proposed-GT": [_episode([10.0, 4.0, 1.0, f], 4.0 * (1 + 0.001 * i), 2.0) for i, f in enumerate(GT)],
    }


def test_steps_to_reach_counts_the_first_step_at_or_below_the_line():
    assert steps_to_reach(np.array([5.0, 3.0, 2.0, 1.0]), 2.0) == 2
    assert steps_to_reach(np.array([5.0, 3.0, 2.0, 1.0]), 1.0) == 3
    assert steps_to_reach(np.array([1.0, 3.0, 2.0, 1.5]), 1.0) == 4  # t = 0 does not count; never: T + 1


def test_summary_numbers_are_the_known_answers():
    metrics, curves, table = summarize(_runs(), margin=0.15, data_steps={"Proposed": 494})
    reference = 1.15 * np.mean(GT)
    assert metrics["reference_line"] == pytest.approx(reference)
    prop, geo, gt = metrics["Proposed"], metrics["Geometric"], metrics["Proposed-GT"]
    assert prop["final_shape_error_mean"] == pytest.approx(np.mean(PROPOSED))
    assert geo["final_shape_error_std"] == pytest.approx(np.std(GEOMETRIC, ddof=1))
    assert prop["steps_to_reference_mean"] == 3.0 and gt["steps_to_reference_mean"] == 2.0
    assert geo["steps_to_reference_mean"] == 4.0 and geo["reached_reference"] == 0
    assert prop["data_steps"] == 494 and geo["data_steps"] == 0
    # t = 1: |predicted - actual| / actual, and |dz|.
    assert prop["t1_prediction_error_rate_pct_mean"] == pytest.approx(1.0)
    assert geo["t1_prediction_error_rate_pct_mean"] == pytest.approx(100 * (0.5 - 0.025))
    assert geo["t1_deviation_mm_mean"] == pytest.approx(6.25)
    # The paired tests, against scipy on the same pairs.
    assert prop["p_value_vs_proposed"] is None
    assert geo["p_value_vs_proposed"] == pytest.approx(stats.ttest_rel(GEOMETRIC, PROPOSED).pvalue)
    assert geo["p_value_vs_proposed"] > 0.05  # the stuck runs' spread swamps the t-test
    assert geo["p_value_wilcoxon_vs_proposed"] == pytest.approx(2 / 2**6)  # all six pairs one way
    assert gt["p_value_wilcoxon_vs_proposed"] == pytest.approx(2 / 2**6)
    assert gt["p_value_steps_vs_proposed"] == 0.0  # one step fewer in every pair
    assert list(curves.columns[:4]) == ["step", "Proposed", "Geometric", "Proposed-GT"]
    np.testing.assert_allclose(curves["reference_line"], reference)
    assert len(table) == 3 * 6 * 3 and set(table["method"]) == {"Proposed", "Geometric", "Proposed-GT"}


def test_identical_pairs_give_no_p_value():
    runs = _runs()
    runs["Copy"] = runs["Proposed"]
    metrics, _, _ = summarize(runs, margin=0.15, data_steps={})
    assert metrics["Copy"]["p_value_vs_proposed"] is None
    assert metrics["Copy"]["p_value_wilcoxon_vs_proposed"] is None


def test_reference_needs_proposed_gt():
    runs = _runs()
    del runs["Proposed-GT"]
    with pytest.raises(ValueError, match="Proposed-GT"):
        summarize(runs, margin=0.15, data_steps={})
    metrics, _, _ = summarize(runs, margin=0.15, data_steps={}, reference_line=1.5)
    assert metrics["reference_line"] == 1.5
