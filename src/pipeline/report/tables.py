"""The report's result tables: pure functions from loaded metrics to pandas DataFrames of text.

Every table holds formatted strings (:mod:`pipeline.report.cells`), so the HTML and the Markdown
show the same thing; a metrics file written before the intervals shows its means without them.
The generic tables and the markup (:func:`to_html`, :func:`to_markdown`) are in
:mod:`pipeline.report.markup`; both stay importable from here.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import pandas as pd

from pipeline.constants import OVERCUT_TOLERANCE_MM
from pipeline.report import paper
from pipeline.report.cells import (
    DASH,
    DEFAULT_PAIRING,
    FAILS,
    HOLDS,
    REACHED_LABEL,
    SIGNIFICANCE,
    STEPS_T_LABEL,
    STEPS_WILCOXON_LABEL,
    UNKNOWN,
    Metrics,
    _and,
    _ci_of,
    _get,
    _interval,
    _num,
    _percent_cell,
    fmt,
    fmt_ci,
    fmt_ci_suffix,
    fmt_p,
    fmt_pm,
    mean_cell,
    methods_of,
    pairing_note,
    runs_caption,
)
from pipeline.report.figures import order_methods
from pipeline.report.markup import key_value_table, settings_table, timings_table, to_html, to_markdown

__all__ = [
    "DASH",
    "DEFAULT_PAIRING",
    "FAILS",
    "HOLDS",
    "REACHED_LABEL",
    "SIGNIFICANCE",
    "STEPS_T_LABEL",
    "STEPS_WILCOXON_LABEL",
    "UNKNOWN",
    "Metrics",
    "_and",
    "_ci_of",
    "_get",
    "_interval",
    "_num",
    "_percent_cell",
    "fmt",
    "fmt_ci",
    "fmt_ci_suffix",
    "fmt_p",
    "fmt_pm",
    "key_value_table",
    "mean_cell",
    "methods_of",
    "pairing_note",
    "runs_caption",
    "settings_table",
    "timings_table",
    "to_html",
    "to_markdown",
]
"""The cells' helpers stay importable from here."""


# --- the result tables ----------------------------------------------------------------------


def learning_table(curves: pd.DataFrame) -> pd.DataFrame:
    """First and final episode's shape error per alpha, mean ± std over seeds.

    ``curves``: long table ``alpha, seed, episode, shape_error, protective_stops``.
    """
    rows = []
    for alpha, sub in curves.groupby("alpha", sort=True):
        first, last = sub["episode"].min(), sub["episode"].max()
        a = sub[sub["episode"] == first]["shape_error"]
        b = sub[sub["episode"] == last]["shape_error"]
        stops = sub.groupby("seed")["protective_stops"].sum()
        rows.append(
            {
                "alpha": f"{float(alpha):g}",  # type: ignore[arg-type]
                "seeds": str(sub["seed"].nunique()),
                "episodes": f"{int(first)}–{int(last)}",
                "first episode [mm²]": fmt_pm(a.mean(), a.std(ddof=1)),
                "final episode [mm²]": fmt_pm(b.mean(), b.std(ddof=1)),
                "protective stops per seed": fmt_pm(stops.mean(), stops.std(ddof=1)),
            }
        )
    return pd.DataFrame(rows)


def _run_counts(runs: pd.DataFrame | None, method: str, column: str) -> str:
    if runs is None or column not in runs or "method" not in runs:
        return DASH
    sub = runs[runs["method"] == method]
    if sub.empty:
        return DASH
    per_run = sub.groupby("run")[column].sum() if "run" in sub else sub[column]
    return fmt_pm(per_run.mean(), per_run.std(ddof=1) if len(per_run) > 1 else None, 2)


def _stops_cell(m: Metrics, runs: pd.DataFrame | None, method: str) -> str:
    """Protective stops per run: mean ± std counted from the runs table (else the metrics'
    ``protective_stops_mean``), with the metrics' interval ``protective_stops_ci95`` where they have it."""
    text = _run_counts(runs, method, "protective_stop")
    if text == DASH:
        text = fmt(_get(m, method, "protective_stops_mean"), 2)
    return fmt_ci_suffix(text, _ci_of(m, method, "protective_stops_mean"), 2)


def overcut_tolerance(m: Metrics, params: Mapping[str, Any] | None = None) -> float:
    """The tolerance a metrics file's over-cuts were counted with (``overcut_tolerance_mm``);
    for an older file, params.yaml's ``evaluate.overcut_tolerance_mm``, else the default."""
    given = _num(m.get("overcut_tolerance_mm"))
    if given is not None:
        return given
    section = (params or {}).get("evaluate")
    value = _num(section.get("overcut_tolerance_mm")) if isinstance(section, dict) else None
    return OVERCUT_TOLERANCE_MM if value is None else value


def _per_run(sub: pd.DataFrame, flags: pd.Series) -> str:
    """``mean ± std`` over runs of how many of a method's steps are flagged."""
    counts = flags.groupby(sub["run"]).sum()
    return fmt_pm(counts.mean(), counts.std(ddof=1) if len(counts) > 1 else None, 2)


def overcut_cells(m: Metrics, runs: pd.DataFrame | None, method: str, tolerance: float) -> dict[str, str]:
    """A method's over-cuts as table cells: every over-cut per run, the median and largest depth
    (mm into the target), and the ruining ones per run (deeper than ``tolerance``).

    From the runs table (counts as mean ± std over runs) where it has ``overcut_depth_mm``; else
    the metrics' ``overcuts_mean``, ``overcut_depth_median_mm``, ``overcut_depth_max_mm`` and
    ``overcuts_ruining_mean`` (a runs table without depths still gives the count of all).
    """
    sub = (
        pd.DataFrame()
        if runs is None or not {"method", "run"} <= set(runs)
        else runs[runs["method"] == method]
    )
    median: float | None
    deepest: float | None
    if not sub.empty and "overcut_depth_mm" in sub:
        depth = sub["overcut_depth_mm"].astype("float64")
        cut = depth[depth > 0.0]
        every, ruining = _per_run(sub, depth > 0.0), _per_run(sub, depth > tolerance)
        median, deepest = (float(cut.median()), float(cut.max())) if len(cut) else (None, 0.0)
    else:
        every = (
            _per_run(sub, sub["overcut"].astype(bool))
            if not sub.empty and "overcut" in sub
            else fmt(_get(m, method, "overcuts_mean"))
        )
        ruining = fmt(_get(m, method, "overcuts_ruining_mean"))
        median, deepest = _get(m, method, "overcut_depth_median_mm"), _get(m, method, "overcut_depth_max_mm")
    return {
        "over-cuts per run (all)": every,
        "over-cut depth median / max [mm]": DASH
        if deepest is None
        else f"{fmt(median, 2)} / {fmt(deepest, 2)}",
        "ruining over-cuts per run": ruining,
    }


def overcut_sentence(metrics: Mapping[str, Metrics], params: Mapping[str, Any] | None = None) -> str:
    """What an over-cut is, the tolerance of each object's run, and which count as ruining the part."""
    tolerances: dict[float, list[str]] = {}
    for obj, m in metrics.items():
        tolerances.setdefault(overcut_tolerance(m, params), []).append(obj)
    if not tolerances:
        tolerances[overcut_tolerance({}, params)] = []
    if len(tolerances) == 1:
        said = f"{fmt(next(iter(tolerances)))} mm"
    else:
        said = ", ".join(f"{fmt(t)} mm on {', '.join(objs)}" for t, objs in tolerances.items())
    return (
        "An over-cut is a step whose executed plane (commanded plus deviation) reaches into the target; "
        "its depth is how far: max over the target points of n·t − z, in mm. The tables show every "
        "over-cut, with the median and the largest depth. A cut at most as deep as the tolerance "
        f"({said}; params evaluate.overcut_tolerance_mm and generalize.overcut_tolerance_mm) lies within "
        "one layer of a 3D-printed part and is sanded away; only deeper cuts count as ruining the part."
    )


def final_error_table(
    metrics: Mapping[str, Metrics], runs: Mapping[str, pd.DataFrame], params: Mapping[str, Any] | None = None
) -> pd.DataFrame:
    """Final shape error per object and method, with the paper's plot readings beside it, and
    the over-cuts (:func:`overcut_cells`, with the tolerance of :func:`overcut_tolerance`)."""
    rows = []
    for obj, m in metrics.items():
        readout = paper.SIM_TASK.get(obj)
        tolerance = overcut_tolerance(m, params)
        for method in methods_of(m):
            reading = None if readout is None else readout.final.get(method)
            note = None if readout is None else readout.notes.get(method)
            rows.append(
                {
                    "object": obj,
                    "method": method,
                    "runs": fmt(_get(m, method, "runs")),
                    "final shape error [mm²]": mean_cell(m, method, "final_shape_error_mean"),
                    "p vs Proposed (paired)": fmt_p(_get(m, method, "p_value_vs_proposed")),
                    "Wilcoxon p": fmt_p(_get(m, method, "p_value_wilcoxon_vs_proposed")),
                    "protective stops per run": _stops_cell(m, runs.get(obj), method),
                    **overcut_cells(m, runs.get(obj), method, tolerance),
                    "training steps": fmt(_get(m, method, "data_steps")),
                    "paper (sim, plot)": reading.text() if reading else (note or DASH),
                }
            )
    return pd.DataFrame(rows)


def lines_table(metrics: Mapping[str, Metrics]) -> pd.DataFrame:
    """Start and reference line per object, ours beside the paper's."""
    rows = []
    for obj, m in metrics.items():
        readout = paper.SIM_TASK.get(obj)
        start, ref = _num(m.get("initial_shape_error")), _num(m.get("reference_line"))
        rows.append(
            {
                "object": obj,
                "start [mm²]": fmt(start),
                "reference line [mm²]": fmt(ref),
                "reference / start": fmt(None if start is None or ref is None or start == 0 else ref / start),
                "paper start": readout.start.text() if readout else DASH,
                "paper reference": readout.reference.text() if readout else DASH,
                "paper reference / start": fmt(readout.reference.mid / readout.start.mid)
                if readout
                else DASH,
            }
        )
    return pd.DataFrame(rows)


def steps_table(metrics: Mapping[str, Metrics]) -> pd.DataFrame:
    """Steps to the reference line per object and method: the mean (T + 1 for a run that never
    reaches the line) with its interval, how many runs reached it, and two paired tests against
    Proposed: the paper's paired t-test and a Wilcoxon signed-rank test of the steps censored at
    T + 1 (:func:`pairing_note` says what they pair)."""
    rows = []
    for obj, m in metrics.items():
        real = paper.REAL_STEPS_TO_REFERENCE.get(obj, {})
        readout = paper.SIM_TASK.get(obj)
        for method in methods_of(m):
            reading = real.get(method)
            paper_text = f"{reading.text()} (real robot)" if reading else DASH
            if method == "Proposed-GT" and readout is not None and readout.gt_steps_to_reference is not None:
                paper_text = f"{readout.gt_steps_to_reference.text()} (sim, plot)"
            rows.append(
                {
                    "object": obj,
                    "method": method,
                    "runs": fmt(_get(m, method, "runs")),
                    "steps to reference": mean_cell(m, method, "steps_to_reference_mean"),
                    REACHED_LABEL: reached_cell(m, method),
                    STEPS_T_LABEL: fmt_p(_get(m, method, "p_value_steps_vs_proposed")),
                    STEPS_WILCOXON_LABEL: fmt_p(_get(m, method, "p_value_steps_wilcoxon_vs_proposed")),
                    "paper": paper_text,
                }
            )
    return pd.DataFrame(rows)


def reached_cell(m: Metrics, method: str) -> str:
    """``k / n``: how many of a method's runs reached the reference line."""
    reached = _get(m, method, "reached_reference")
    return DASH if reached is None else f"{reached:.0f} / {fmt(_get(m, method, 'runs'))}"


def idle_table(metrics: Mapping[str, Metrics]) -> pd.DataFrame:
    """Idle steps per object and method, in per cent with their intervals: the share of steps whose
    commanded plane removes nothing (not counting the steps the planner declared the part
    finished), overall and over the first 10 steps; the share of the planner's candidates whose
    first plane touches nothing (— for Random, which has none, and for older metrics); finished
    steps per run."""
    rows = []
    for obj, m in metrics.items():
        for method in methods_of(m):
            rows.append(
                {
                    "object": obj,
                    "method": method,
                    "runs": fmt(_get(m, method, "runs")),
                    "idle steps [%]": _percent_cell(m, method, "idle_fraction"),
                    "idle steps, t ≤ 10 [%]": _percent_cell(m, method, "idle_fraction_first10"),
                    "candidates touching nothing [%]": _percent_cell(m, method, "idle_candidate_fraction"),
                    "finished steps per run": fmt_ci(
                        _get(m, method, "finished_steps_mean"),
                        None,
                        _ci_of(m, method, "finished_steps_mean"),
                        2,
                    ),
                }
            )
    return pd.DataFrame(rows)


def t1_cells(m: Metrics, method: str) -> dict[str, str]:
    """One method's t = 1 columns: runs, prediction error rate and |dz| with their paired p."""
    return {
        "runs": fmt(_get(m, method, "runs")),
        "prediction error rate [%]": mean_cell(m, method, "t1_prediction_error_rate_pct_mean"),
        "p (rate)": fmt_p(_get(m, method, "p_value_t1_rate_vs_proposed")),
        "deviation |dz| [mm]": mean_cell(m, method, "t1_deviation_mm_mean"),
        "p (deviation)": fmt_p(_get(m, method, "p_value_t1_deviation_vs_proposed")),
    }


def t1_table(metrics: Mapping[str, Metrics]) -> pd.DataFrame:
    """The t = 1 table: prediction error rate and deviation per object and method, paired t-tests.

    The paper's Table I (simulation, Object A) stands beside the rows of object A; its
    DirectReg rows, which we do not run, are listed with ours empty.
    """
    rows = []
    for obj, m in metrics.items():
        names = methods_of(m)
        if obj == "A":
            names = order_methods([*names, *paper.SIM_T1_RATE_PCT])
        for method in names:
            rate = paper.SIM_T1_RATE_PCT.get(method) if obj == "A" else None
            dev = paper.SIM_T1_DEVIATION_MM.get(method) if obj == "A" else None
            ran = isinstance(m.get(method), dict)
            rows.append(
                {
                    "object": obj,
                    "method": method if ran else f"{method} (not run)",
                    **t1_cells(m, method),
                    "paper rate [%]": rate.text() if rate else DASH,
                    "paper deviation [mm]": dev.text() if dev else DASH,
                }
            )
    return pd.DataFrame(rows)


def first_actions_table(actions: Mapping[str, pd.DataFrame]) -> pd.DataFrame:
    """Mean ± std of the first chosen plane per object and method."""
    rows = []
    for obj, frame in actions.items():
        for method in order_methods(frame["method"].unique()):
            sub = frame[frame["method"] == method]
            rows.append(
                {
                    "object": obj,
                    "method": method,
                    "plannings": str(len(sub)),
                    "z [mm]": fmt_pm(sub["z"].mean(), sub["z"].std(ddof=1), 4),
                    "roll [deg]": fmt_pm(sub["roll"].mean(), sub["roll"].std(ddof=1)),
                    "pitch [deg]": fmt_pm(sub["pitch"].mean(), sub["pitch"].std(ddof=1)),
                    "|roll| [deg]": fmt(sub["roll"].abs().mean()),
                    "|pitch| [deg]": fmt(sub["pitch"].abs().mean()),
                }
            )
    return pd.DataFrame(rows)
