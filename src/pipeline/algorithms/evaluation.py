"""Comparing methods from the same initial shape (paper, section VI-C and Tables I-II).

Every method runs ``runs`` episodes of T steps; run ``r`` of every method meets the same
simulator noise, so the runs pair up for paired tests (:data:`PAIRING`). The reference line lies
``margin`` above Proposed-GT's mean final shape error. Every mean has a seeded 95 % bootstrap
interval (:mod:`pipeline.algorithms.statistics`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd
from scipy import stats

from pipeline.algorithms.episode import Episode, run_episode
from pipeline.algorithms.policies import Policy
from pipeline.algorithms.statistics import (
    BOOTSTRAP_RESAMPLES,
    CI_LEVEL,
    bootstrap_ci,
    censored_wilcoxon_p,
    ci_rng,
)
from pipeline.constants import OVERCUT_TOLERANCE_MM
from pipeline.sim.simulator import GrindingSimulator

REFERENCE_METHOD = "Proposed-GT"
BASELINE_METHOD = "Proposed"
BAND_PERCENTILES = (10.0, 90.0)
"""The curves' band: this range of the runs at every step (``<method>_p10``, ``<method>_p90``)."""
IDLE_FIRST_STEPS = 10
"""``idle_fraction_first10``: the idle share over the steps t <= this (the start of an episode,
where a planner that does not yet reach the workpiece wastes its steps)."""
PAIRING = (
    "paired by run: run r of every method meets the same simulator-noise seed and starts from the "
    "same initial shape; the methods' models (and so their plans) differ, so a pair shares its "
    "noise, not its cuts"
)
"""What "paired" means in the tests of :func:`summarize` (``metrics["pairing"]``)."""


def run_methods(
    make_sim: Callable[[int], GrindingSimulator],
    policies: Mapping[str, Sequence[Policy]],
    steps: int,
    plan_rng: Callable[[str, int], np.random.Generator],
    on_step: Callable[[str, int, int], None] | None = None,
) -> dict[str, list[Episode]]:
    """Run every method's policies, run ``r`` on ``make_sim(r)``.

    ``policies[method][r]`` is the policy of run r (Proposed's differ by CSDM; the others
    may repeat one policy). ``plan_rng(method, r)`` gives the planner's generator.
    """
    out: dict[str, list[Episode]] = {}
    for method, runs in policies.items():
        out[method] = []
        for r, policy in enumerate(runs):
            cb = None if on_step is None else (lambda t, m=method, i=r: on_step(m, i, t))
            out[method].append(run_episode(make_sim(r), policy, steps, plan_rng(method, r), cb))
    return out


def steps_to_reach(errors: np.ndarray, reference: float) -> int:
    """First step t at which the shape error is at or below ``reference`` (T + 1 if never)."""
    hit = np.flatnonzero(np.asarray(errors)[1:] <= reference)
    return int(hit[0]) + 1 if hit.size else len(errors)


def _pairs(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The finite pairs of two paired samples; None if fewer than 2 or all equal (no test)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    ok = np.isfinite(a) & np.isfinite(b)
    if ok.sum() < 2 or np.allclose(a[ok], b[ok]):
        return None
    return a[ok], b[ok]


def _paired_p(a: np.ndarray, b: np.ndarray) -> float | None:
    """Two-sided paired t-test p-value."""
    pairs = _pairs(a, b)
    if pairs is None:
        return None
    d = pairs[0] - pairs[1]
    if np.ptp(d) <= 1e-12 * np.abs(d).max():
        return 0.0  # one constant, non-zero difference: t is infinite
    p = float(stats.ttest_rel(*pairs).pvalue)
    return p if np.isfinite(p) else None


def _wilcoxon_p(a: np.ndarray, b: np.ndarray) -> float | None:
    """Two-sided Wilcoxon signed-rank p-value of paired samples (exact for small n): robust
    where the paired t-test is not, e.g. when some runs of a method are stuck and others not."""
    pairs = _pairs(a, b)
    if pairs is None:
        return None
    p = float(stats.wilcoxon(*pairs).pvalue)
    return p if np.isfinite(p) else None


def ci_key(key: str) -> str:
    """The key of the interval of a mean's key: ``final_shape_error_mean`` -> ``final_shape_error_ci95``;
    a mean named without ``_mean`` (``idle_fraction``) gets ``_ci95`` appended."""
    return f"{key.removesuffix('_mean')}_ci95"


def _ci(x: np.ndarray, seed: int, method: str, key: str) -> list[float] | None:
    """``[lo, hi]`` of :func:`bootstrap_ci` (a list, for JSON), its generator from the seed and names."""
    ci = bootstrap_ci(x, ci_rng(seed, method, key))
    return None if ci is None else [ci[0], ci[1]]


def _with_ci(key: str, x: np.ndarray, seed: int, method: str) -> dict[str, Any]:
    """``{key: mean, ci_key(key): [lo, hi]}`` of one number per run."""
    return {key: _mean(x), ci_key(key): _ci(x, seed, method, key)}


def _mean(x: np.ndarray) -> float | None:
    x = np.asarray(x, dtype=np.float64)
    x = x[np.isfinite(x)]
    return float(x.mean()) if x.size else None


def _std(x: np.ndarray) -> float | None:
    x = np.asarray(x, dtype=np.float64)
    x = x[np.isfinite(x)]
    return float(x.std(ddof=1)) if x.size > 1 else None


def t1_numbers(episode: Episode) -> tuple[float, float]:
    """Shape-prediction error rate (%) and |deviation| (mm) of the first step."""
    first = episode.steps.iloc[0]
    actual = float(first["shape_error"])
    rate = abs(float(first["predicted_shape_error"]) - actual) / actual * 100.0
    return rate, abs(float(first["dz"]))


def overcut_numbers(
    episodes: Sequence[Episode], tolerance_mm: float, *, seed: int = 0, method: str = ""
) -> dict[str, Any]:
    """Over-cuts of one method's runs, from each step's ``overcut_depth_mm``.

    Returns ``overcuts_mean`` (over-cutting steps per run, every depth), ``overcuts_ruining_mean``
    (steps per run deeper than ``tolerance_mm``), each with its ``_ci95`` (bootstrap over runs,
    generator from ``seed`` and ``method``), ``overcut_depth_max_mm`` (over all runs and steps, 0
    without an over-cut) and ``overcut_depth_median_mm`` (over the over-cutting steps, None
    without one).
    """
    depths = [e.steps["overcut_depth_mm"].to_numpy(dtype=np.float64) for e in episodes]
    cut = np.concatenate([d[d > 0.0] for d in depths]) if depths else np.zeros(0)
    every = np.array([(d > 0.0).sum() for d in depths], dtype=np.float64)
    ruining = np.array([(d > tolerance_mm).sum() for d in depths], dtype=np.float64)
    return {
        **_with_ci("overcuts_mean", every, seed, method),
        **_with_ci("overcuts_ruining_mean", ruining, seed, method),
        "overcut_depth_max_mm": float(cut.max()) if cut.size else 0.0,
        "overcut_depth_median_mm": float(np.median(cut)) if cut.size else None,
    }


def _bool_column(steps: pd.DataFrame, name: str) -> np.ndarray:
    """``(T,)`` bool of a flag column, a missing value False; all False where the table has no such
    column (older tables)."""
    if name not in steps:
        return np.zeros(len(steps), dtype=bool)
    known = steps[name].notna().to_numpy()
    out = np.zeros(len(steps), dtype=bool)
    out[known] = steps[name][known].to_numpy(dtype=object).astype(bool)
    return out


def idle_per_run(steps: pd.DataFrame, first: int = IDLE_FIRST_STEPS) -> dict[str, float]:
    """One run's idle numbers from its step table.

    An idle step is an executed step whose commanded plane removes nothing from the state before
    it (``V_geom == 0``) and that is not ``finished`` (the planner declared the part done and cut
    nothing: V_geom is 0 there too, but no step was wasted). Steps whose V_geom is unknown (NaN:
    a robot step whose scans could not be used) count neither way. Returns ``idle`` (idle steps
    over the known steps, finished ones included), ``idle_first`` (the same over t <= ``first``),
    ``finished`` (the number of finished steps) and ``idle_candidates`` (the mean over steps of
    the share of the planner's candidates whose first plane touches nothing; NaN without
    candidates: Random, robot and older tables). Each is NaN where it has no step to count.
    """
    v = steps["V_geom"].to_numpy(dtype=np.float64) if "V_geom" in steps else np.full(len(steps), np.nan)
    finished = _bool_column(steps, "finished")
    known = np.isfinite(v) | finished
    idle = known & ~finished & (np.nan_to_num(v, nan=1.0) <= 0.0)
    t = steps["t"].to_numpy(dtype=np.float64) if "t" in steps else np.arange(1, len(steps) + 1.0)
    early = known & (t <= first)
    cand = (
        steps["idle_candidates"].to_numpy(dtype=np.float64)
        if "idle_candidates" in steps
        else np.full(len(steps), np.nan)
    )
    cand = cand[np.isfinite(cand)]
    return {
        "idle": float(idle.sum() / known.sum()) if known.any() else np.nan,
        "idle_first": float((idle & early).sum() / early.sum()) if early.any() else np.nan,
        "finished": float(finished.sum()),
        "idle_candidates": float(cand.mean()) if cand.size else np.nan,
    }


def idle_numbers(
    episodes: Sequence[Episode], first: int = IDLE_FIRST_STEPS, *, seed: int = 0, method: str = ""
) -> dict[str, Any]:
    """Idle steps of one method's runs (:func:`idle_per_run`), each a mean over runs with its
    ``_ci95`` (bootstrap over runs, generator from ``seed`` and ``method``).

    Returns ``idle_fraction``, ``idle_fraction_first<first>`` (``idle_fraction_first10`` by
    default), ``finished_steps_mean`` (finished steps per run) and ``idle_candidate_fraction``
    (None where no run has candidates), with ``idle_fraction_ci95``,
    ``idle_fraction_first10_ci95``, ``finished_steps_ci95`` and ``idle_candidate_fraction_ci95``.
    """
    per = [idle_per_run(e.steps, first) for e in episodes]

    def column(name: str) -> np.ndarray:
        return np.array([r[name] for r in per], dtype=np.float64)

    return {
        **_with_ci("idle_fraction", column("idle"), seed, method),
        **_with_ci(f"idle_fraction_first{first}", column("idle_first"), seed, method),
        **_with_ci("finished_steps_mean", column("finished"), seed, method),
        **_with_ci("idle_candidate_fraction", column("idle_candidates"), seed, method),
    }


def summarize(
    runs: Mapping[str, Sequence[Episode]],
    margin: float,
    data_steps: Mapping[str, int],
    reference_line: float | None = None,
    *,
    overcut_tolerance_mm: float = OVERCUT_TOLERANCE_MM,
    seed: int = 0,
) -> tuple[dict[str, Any], pd.DataFrame, pd.DataFrame]:
    """Metrics per method, curves, and the table of every step of every run.

    Returns ``(metrics, curves, steps)``. ``metrics[method]`` holds
    ``final_shape_error_mean/std``, ``steps_to_reference_mean/std`` (T + 1 counts a run that
    never reached the line), ``reached_reference`` and ``runs_censored`` (runs that did and did
    not), ``p_value_vs_proposed`` (final shape error, paired t-test), ``p_value_wilcoxon_vs_proposed``
    (the same pairs, signed-rank), ``p_value_steps_vs_proposed`` (the paper's paired t-test on
    the steps, T + 1 taken as observed), ``p_value_steps_wilcoxon_vs_proposed`` (signed-rank on
    the steps censored at T + 1, :func:`~pipeline.algorithms.statistics.censored_wilcoxon_p`),
    ``t1_prediction_error_rate_pct_mean/std``, ``t1_deviation_mm_mean/std`` with their paired
    p-values, ``data_steps``, ``runs``, ``protective_stops_mean`` (per run), the over-cuts of
    :func:`overcut_numbers` (those deeper than ``overcut_tolerance_mm`` ruin the part) and the
    idle steps of :func:`idle_numbers`.
    Every mean ``<x>_mean`` (or ``idle_fraction``...) has ``<x>_ci95: [lo, hi]``, a 95 %
    percentile-bootstrap interval over the runs (None under 2 runs), its generator derived from
    ``seed``, the method's name and the key (:func:`~pipeline.algorithms.statistics.ci_rng`), so
    the same seed gives the same intervals whatever the methods' order. ``metrics`` also records
    ``reference_line``, ``overcut_tolerance_mm``, ``pairing`` (:data:`PAIRING`), ``ci_level``,
    ``ci_resamples`` and ``ci_seed``.
    ``reference_line`` defaults to ``(1 + margin)`` times Proposed-GT's mean final error.

    ``curves`` has columns ``step``, ``<method>`` (mean over runs), ``<method>_std``, then
    ``<method>_p10`` and ``<method>_p90`` (:data:`BAND_PERCENTILES` of the runs), and
    ``reference_line`` last.
    """
    if not (np.isfinite(overcut_tolerance_mm) and overcut_tolerance_mm >= 0.0):
        raise ValueError(f"overcut_tolerance_mm must be a number >= 0, got {overcut_tolerance_mm}")
    errors = {m: np.stack([e.errors for e in eps]) for m, eps in runs.items()}
    if reference_line is None:
        if REFERENCE_METHOD not in errors:
            raise ValueError(f"the reference line needs {REFERENCE_METHOD} among the methods")
        reference_line = (1.0 + margin) * float(errors[REFERENCE_METHOD][:, -1].mean())
    per: dict[str, dict[str, np.ndarray]] = {}
    for m, eps in runs.items():
        t1 = np.array([t1_numbers(e) for e in eps])
        per[m] = {
            "final": errors[m][:, -1],
            "steps": np.array([steps_to_reach(e.errors, reference_line) for e in eps], dtype=np.float64),
            "t1_rate": t1[:, 0],
            "t1_dev": t1[:, 1],
            "stops": np.array(
                [_bool_column(e.steps, "protective_stop").sum() for e in eps], dtype=np.float64
            ),
        }
    base = per.get(BASELINE_METHOD)
    metrics: dict[str, Any] = {}
    for m, v in per.items():
        against = None if base is None or m == BASELINE_METHOD else base
        reached = int((v["steps"] <= errors[m].shape[1] - 1).sum())
        metrics[m] = {
            **_with_ci("final_shape_error_mean", v["final"], seed, m),
            "final_shape_error_std": _std(v["final"]),
            **_with_ci("steps_to_reference_mean", v["steps"], seed, m),
            "steps_to_reference_std": _std(v["steps"]),
            "reached_reference": reached,
            "runs_censored": int(errors[m].shape[0]) - reached,
            "p_value_vs_proposed": None if against is None else _paired_p(v["final"], against["final"]),
            "p_value_wilcoxon_vs_proposed": None
            if against is None
            else _wilcoxon_p(v["final"], against["final"]),
            "p_value_steps_vs_proposed": None if against is None else _paired_p(v["steps"], against["steps"]),
            "p_value_steps_wilcoxon_vs_proposed": None
            if against is None
            else censored_wilcoxon_p(v["steps"], against["steps"]),
            **_with_ci("t1_prediction_error_rate_pct_mean", v["t1_rate"], seed, m),
            "t1_prediction_error_rate_pct_std": _std(v["t1_rate"]),
            "p_value_t1_rate_vs_proposed": None
            if against is None
            else _paired_p(v["t1_rate"], against["t1_rate"]),
            **_with_ci("t1_deviation_mm_mean", v["t1_dev"], seed, m),
            "t1_deviation_mm_std": _std(v["t1_dev"]),
            "p_value_t1_deviation_vs_proposed": None
            if against is None
            else _paired_p(v["t1_dev"], against["t1_dev"]),
            "data_steps": int(data_steps.get(m, 0)),
            "runs": int(errors[m].shape[0]),
            **_with_ci("protective_stops_mean", v["stops"], seed, m),
            **overcut_numbers(runs[m], overcut_tolerance_mm, seed=seed, method=m),
            **idle_numbers(runs[m], seed=seed, method=m),
        }
    metrics["reference_line"] = reference_line
    metrics["overcut_tolerance_mm"] = float(overcut_tolerance_mm)
    metrics["pairing"] = PAIRING
    metrics["ci_level"] = CI_LEVEL
    metrics["ci_resamples"] = BOOTSTRAP_RESAMPLES
    metrics["ci_seed"] = int(seed)
    n_steps = next(iter(errors.values())).shape[1]
    curves = pd.DataFrame({"step": np.arange(n_steps)})
    for m, e in errors.items():
        curves[m] = e.mean(axis=0)
    for m, e in errors.items():
        curves[f"{m}_std"] = e.std(axis=0, ddof=1) if e.shape[0] > 1 else 0.0
    low, high = BAND_PERCENTILES
    for m, e in errors.items():
        curves[f"{m}_p{low:g}"] = np.percentile(e, low, axis=0)
    for m, e in errors.items():
        curves[f"{m}_p{high:g}"] = np.percentile(e, high, axis=0)
    curves["reference_line"] = reference_line  # last: dvc plots' default y
    tables = []
    for m, eps in runs.items():
        for r, episode in enumerate(eps):
            t = episode.steps.copy()
            t.insert(0, "run", r)
            t.insert(0, "method", m)
            tables.append(t)
    return metrics, curves, pd.concat(tables, ignore_index=True)
