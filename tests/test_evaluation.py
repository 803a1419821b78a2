"""Comparing methods: the reference line, steps to it, paired tests and the t = 1 numbers,
on hand-made episodes whose answers are known."""

from __future__ import annotations

import json
from collections.abc import Sequence

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from pipeline.algorithms.episode import STEP_COLUMNS, Episode
from pipeline.algorithms.evaluation import ci_key, idle_numbers, idle_per_run, steps_to_reach, summarize


def _episode(errors: list[float], predicted_first: float, dz_first: float) -> Episode:
    """An episode with the given shape errors at t = 0..T and a first step's prediction."""
    steps = pd.DataFrame(0.0, index=range(len(errors) - 1), columns=list(STEP_COLUMNS))
    steps["t"] = np.arange(1, len(errors))
    steps["shape_error"] = errors[1:]
    steps["predicted_shape_error"] = np.nan
    steps.loc[0, "predicted_shape_error"] = predicted_first
    steps.loc[0, "dz"] = dz_first
    if "idle_candidates" in steps:
        steps["idle_candidates"] = np.nan  # as Random's: no planner candidates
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


# --- statistics beside the means ------------------------------------------------------------


def test_summary_has_intervals_counts_and_the_censored_steps_test():
    metrics, _, _ = summarize(_runs(), margin=0.15, data_steps={}, seed=7)
    json.dumps(metrics, allow_nan=False)  # JSON as it is written: lists, no NaN
    prop, geo, gt = metrics["Proposed"], metrics["Geometric"], metrics["Proposed-GT"]
    for entry in (prop, geo, gt):
        for key in [k for k in entry if k.endswith("_mean")] + ["idle_fraction", "idle_fraction_first10"]:
            assert ci_key(key) in entry, key
    lo, hi = geo["final_shape_error_ci95"]
    assert isinstance(geo["final_shape_error_ci95"], list)
    assert min(GEOMETRIC) <= lo < np.mean(GEOMETRIC) < hi <= max(GEOMETRIC)
    assert prop["overcuts_ci95"] == [0.0, 0.0]  # no over-cut in any run
    assert prop["idle_candidate_fraction"] is None and prop["idle_candidate_fraction_ci95"] is None
    # Counts: Geometric never reaches the line (all censored at T + 1), Proposed always does.
    assert geo["reached_reference"] == 0 and geo["runs_censored"] == 6
    assert prop["reached_reference"] == 6 and prop["runs_censored"] == 0
    # Proposed-GT one step faster in every pair: the paper's t-test calls it infinite (p = 0),
    # the censored Wilcoxon gives the exact 2 / 2^6 of six pairs one way.
    assert gt["p_value_steps_vs_proposed"] == 0.0
    assert gt["p_value_steps_wilcoxon_vs_proposed"] == pytest.approx(2 / 2**6)
    assert geo["p_value_steps_wilcoxon_vs_proposed"] == pytest.approx(2 / 2**6)
    assert prop["p_value_steps_wilcoxon_vs_proposed"] is None
    assert "seed" in metrics["pairing"] and metrics["ci_seed"] == 7 and metrics["ci_level"] == 0.95


def test_intervals_are_fixed_by_the_seed_whatever_the_methods_order():
    runs = _runs()
    a, _, _ = summarize(runs, margin=0.15, data_steps={}, seed=1)
    b, _, _ = summarize(runs, margin=0.15, data_steps={}, seed=1)
    reversed_runs = dict(reversed(list(runs.items())))
    c, _, _ = summarize(reversed_runs, margin=0.15, data_steps={}, seed=1)
    d, _, _ = summarize(runs, margin=0.15, data_steps={}, seed=2)
    assert a == b
    assert all(a[m] == c[m] for m in runs)
    assert a["Geometric"]["final_shape_error_ci95"] != d["Geometric"]["final_shape_error_ci95"]
    assert a["Geometric"]["final_shape_error_mean"] == d["Geometric"]["final_shape_error_mean"]


# --- idle steps -----------------------------------------------------------------------------


def _idle_episode(
    v_geom: Sequence[float], finished: list[bool] | None = None, idle_candidates: list[float] | None = None
) -> Episode:
    """An episode of len(v_geom) steps with the given V_geom (and, if given, the new columns)."""
    n = len(v_geom)
    steps = pd.DataFrame(0.0, index=range(n), columns=list(STEP_COLUMNS))
    steps["t"] = np.arange(1, n + 1)
    steps["V_geom"] = v_geom
    steps["shape_error"] = np.linspace(9.0, 1.0, n)
    steps["predicted_shape_error"] = np.nan
    steps.loc[0, "predicted_shape_error"] = 9.0
    # Without them, the table is an older one (or a robot one): no such columns.
    steps = steps.drop(columns=[c for c in ("finished", "idle_candidates") if c in steps])
    if finished is not None:
        steps["finished"] = finished
    if idle_candidates is not None:
        steps["idle_candidates"] = idle_candidates
    return Episode(steps, np.r_[10.0, steps["shape_error"].to_numpy()], np.zeros((1, 3)))


def test_idle_numbers_count_idle_steps_not_finished_ones():
    # Run 1: idle at t = 1, 2 and 11 of 12 steps; half the candidates touch nothing.
    first = _idle_episode([0, 0, 1, 1, 1, 1, 1, 1, 1, 1, 0, 1], [False] * 12, [0.5] * 12)
    # Run 2: cuts for 8 steps, then the planner declares the part finished (V_geom 0, not idle).
    second = _idle_episode([1] * 8 + [0] * 4, [False] * 8 + [True] * 4, [0.1] * 8 + [np.nan] * 4)
    out = idle_numbers([first, second], seed=0, method="Proposed")
    assert out["idle_fraction"] == pytest.approx((3 / 12 + 0) / 2)
    assert out["idle_fraction_first10"] == pytest.approx((2 / 10 + 0) / 2)
    assert out["finished_steps_mean"] == pytest.approx(2.0)
    assert out["idle_candidate_fraction"] == pytest.approx((0.5 + 0.1) / 2)
    lo, hi = out["idle_fraction_ci95"]
    assert 0.0 <= lo <= out["idle_fraction"] <= hi <= 0.25
    assert idle_numbers([first, second], seed=0, method="Proposed") == out


def test_idle_numbers_of_random_and_older_or_robot_tables():
    # Random: no candidates (NaN column); an older table: no `finished`, no `idle_candidates`.
    random = idle_numbers([_idle_episode([0, 1, 1, 1], [False] * 4, [np.nan] * 4)] * 2)
    older = idle_numbers([_idle_episode([0, 1, 1, 1]), _idle_episode([0, 0, 1, 1])])
    assert random["idle_candidate_fraction"] is None and random["idle_candidate_fraction_ci95"] is None
    assert random["idle_fraction"] == pytest.approx(0.25)
    assert older["idle_fraction"] == pytest.approx((1 / 4 + 2 / 4) / 2)
    assert older["finished_steps_mean"] == 0.0 and older["idle_candidate_fraction"] is None
    # A robot step whose scans were unusable (V_geom NaN) counts neither way.
    robot = idle_per_run(_idle_episode([0, np.nan, 1, 1]).steps)
    assert robot["idle"] == pytest.approx(1 / 3) and robot["idle_first"] == pytest.approx(1 / 3)
    # One run: a mean, no interval.
    single = idle_numbers([_idle_episode([0, 1])])
    assert single["idle_fraction"] == 0.5 and single["idle_fraction_ci95"] is None


def test_summarize_reports_the_idle_numbers_per_method():
    runs = {
        "Random": [_idle_episode([0, 1, 1, 1], [False] * 4, [np.nan] * 4) for _ in range(3)],
        "Proposed": [_idle_episode([1, 1, 0, 0], [False, False, False, True], [0.2] * 4) for _ in range(3)],
    }
    metrics, _, table = summarize(runs, margin=0.15, data_steps={}, reference_line=5.0)
    assert metrics["Random"]["idle_fraction"] == pytest.approx(0.25)
    assert metrics["Random"]["idle_candidate_fraction"] is None
    assert metrics["Proposed"]["idle_fraction"] == pytest.approx(0.25)
    assert metrics["Proposed"]["finished_steps_mean"] == 1.0
    assert metrics["Proposed"]["idle_candidate_fraction"] == pytest.approx(0.2)
    assert metrics["Proposed"]["idle_fraction_ci95"] == [0.25, 0.25]
    assert {"finished", "idle_candidates"} <= set(table.columns)
