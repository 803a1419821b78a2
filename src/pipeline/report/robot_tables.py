"""The robot experiment's tables and sentences: pure functions of the robot metrics and runs.

``metrics`` maps object -> ``reports/metrics/robot-<obj>.json`` (method -> numbers, plus
``reference_line`` and ``initial_shape_error``); ``runs`` maps object -> its step table
(``method, run, t, shape_error, ...``). Cells are text, formatted as the simulation's tables
are (:mod:`pipeline.report.tables`); every ordering a sentence states is computed here, never
written in.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from typing import Any

import pandas as pd

from pipeline.algorithms.statistics import censored_wilcoxon_p
from pipeline.report import paper
from pipeline.report.cells import _num
from pipeline.report.figures import order_methods
from pipeline.report.tables import (
    DASH,
    FAILS,
    HOLDS,
    REACHED_LABEL,
    SIGNIFICANCE,
    STEPS_T_LABEL,
    STEPS_WILCOXON_LABEL,
    UNKNOWN,
    fmt,
    fmt_ci,
    fmt_p,
    fmt_pm,
    mean_cell,
    reached_cell,
    t1_cells,
)

Metrics = Mapping[str, Any]
PAPER_ORDER = ("Proposed", "Geometric", "Random")
"""The real robot's order of final shape error, lowest first (project page, Object A)."""
LEARNED, TWO_INPUTS = "Proposed", "Proposed-2in"
COMPARISONS = (
    ("final shape error", "final_shape_error_mean", "p_value_vs_proposed", ""),
    ("steps to the reference line", "steps_to_reference_mean", "p_value_steps_vs_proposed", ""),
    ("t = 1 prediction error rate", "t1_prediction_error_rate_pct_mean", "p_value_t1_rate_vs_proposed", " %"),
)
"""What Proposed and Proposed-2in are compared on: label, mean key, p-value key, unit."""


def _get(m: Metrics, method: str, key: str) -> float | None:
    entry = m.get(method)
    return _num(entry.get(key)) if isinstance(entry, dict) else None


def methods_of(m: Metrics) -> list[str]:
    return order_methods(k for k, v in m.items() if isinstance(v, dict))


def steps_per_run(runs: pd.DataFrame, method: str, reference: float) -> pd.Series:
    """Steps each run of ``method`` needs to reach ``reference``: the first ``t`` whose shape error
    is at or below it, T + 1 (T: the table's last step) for a run that never does. Index: run."""
    last = int(runs["t"].max())
    sub = runs[runs["method"] == method].sort_values("t")
    hits = sub[sub["shape_error"] <= reference].groupby("run")["t"].min()
    return hits.reindex(sorted(sub["run"].unique()), fill_value=last + 1).astype("float64")


def steps_wilcoxon(runs: pd.DataFrame | None, method: str, reference: float | None) -> float | None:
    """Wilcoxon p of ``method``'s steps to the reference line against Proposed's, paired by run and
    censored at T + 1 (:func:`pipeline.algorithms.statistics.censored_wilcoxon_p`): for metrics
    written before they held ``p_value_steps_wilcoxon_vs_proposed``."""
    if runs is None or reference is None or method == LEARNED or not {"t", "run"} <= set(runs):
        return None
    a, b = steps_per_run(runs, method, reference), steps_per_run(runs, LEARNED, reference)
    both = a.index.intersection(b.index)
    return censored_wilcoxon_p(a[both].to_numpy(), b[both].to_numpy()) if len(both) else None


def _steps_wilcoxon_p(m: Metrics, runs: pd.DataFrame | None, method: str) -> float | None:
    """The metrics' censored Wilcoxon p of the steps, else the same test on the runs table."""
    entry = m.get(method)
    if isinstance(entry, dict) and "p_value_steps_wilcoxon_vs_proposed" in entry:
        return _num(entry["p_value_steps_wilcoxon_vs_proposed"])
    return steps_wilcoxon(runs, method, _num(m.get("reference_line")))


def _ci(m: Metrics, method: str, key: str) -> Any:
    entry = m.get(method)
    return entry.get(f"{key.removesuffix('_mean')}_ci95") if isinstance(entry, dict) else None


def _stops(m: Metrics, runs: pd.DataFrame | None, method: str) -> str:
    mean = _get(m, method, "protective_stops_mean")
    if mean is not None:
        return fmt_ci(mean, None, _ci(m, method, "protective_stops_mean"))
    if runs is None or "protective_stop" not in runs:
        return DASH
    sub = runs[runs["method"] == method]
    per_run = sub.groupby("run")["protective_stop"].sum()
    return (
        DASH if per_run.empty else fmt_pm(per_run.mean(), per_run.std(ddof=1) if len(per_run) > 1 else None)
    )


# --- tables ---------------------------------------------------------------------------------


def steps_table(metrics: Mapping[str, Metrics], runs: Mapping[str, pd.DataFrame]) -> pd.DataFrame:
    """Table II beside ours: steps to the reference line per object and method, with its interval,
    the runs that reached the line, the paper's paired t-test and the Wilcoxon test censored at
    T + 1 (from the runs table where the metrics are older than it)."""
    rows = []
    for obj, m in metrics.items():
        real = paper.REAL_STEPS_TO_REFERENCE.get(obj, {})
        for method in methods_of(m):
            rows.append(
                {
                    "object": obj,
                    "method": method,
                    "runs": fmt(_get(m, method, "runs")),
                    "steps to reference": mean_cell(m, method, "steps_to_reference_mean"),
                    REACHED_LABEL: reached_cell(m, method),
                    STEPS_T_LABEL: fmt_p(_get(m, method, "p_value_steps_vs_proposed")),
                    STEPS_WILCOXON_LABEL: fmt_p(_steps_wilcoxon_p(m, runs.get(obj), method)),
                    "paper (Table II, real robot)": real[method].text() if method in real else DASH,
                }
            )
    return pd.DataFrame(rows)


def t1_table(m: Metrics) -> pd.DataFrame:
    """Table III beside ours: prediction error rate and |dz| at t = 1 per method."""
    rows = []
    for method in methods_of(m):
        rate, dev = paper.REAL_T1_RATE_PCT.get(method), paper.REAL_T1_DEVIATION_MM.get(method)
        rows.append(
            {
                "method": method,
                **t1_cells(m, method),
                "paper rate [%] (Table III)": rate.text() if rate else DASH,
                "paper deviation [mm] (Table III)": dev.text() if dev else DASH,
            }
        )
    return pd.DataFrame(rows)


def lines_table(metrics: Mapping[str, Metrics]) -> pd.DataFrame:
    """Start and reference line per object, the real robot's (project page) beside."""
    rows = []
    for obj, m in metrics.items():
        real = paper.REAL_TASK.get(obj)
        start, ref = _num(m.get("initial_shape_error")), _num(m.get("reference_line"))
        rows.append(
            {
                "object": obj,
                "start [mm²]": fmt(start),
                "reference line [mm²]": fmt(ref),
                "reference / start": fmt(None if start is None or ref is None or start == 0 else ref / start),
                "set by": str(m.get("reference_method") or DASH),
                "real robot start": real.start.text() if real else DASH,
                "real robot reference": real.reference.text() if real else DASH,
                "real robot reference / start": fmt(real.reference.mid / real.start.mid) if real else DASH,
            }
        )
    return pd.DataFrame(rows)


def final_table(metrics: Mapping[str, Metrics], runs: Mapping[str, pd.DataFrame]) -> pd.DataFrame:
    """Final shape error per object and method (sensor's, and the cell's truth), the real robot's beside."""
    rows = []
    for obj, m in metrics.items():
        real = paper.REAL_TASK.get(obj)
        for method in methods_of(m):
            reading = real.final.get(method) if real else None
            rows.append(
                {
                    "object": obj,
                    "method": method,
                    "runs": fmt(_get(m, method, "runs")),
                    "final shape error [mm²]": mean_cell(m, method, "final_shape_error_mean"),
                    "p vs Proposed (paired t)": fmt_p(_get(m, method, "p_value_vs_proposed")),
                    "Wilcoxon p": fmt_p(_get(m, method, "p_value_wilcoxon_vs_proposed")),
                    "true final error (cell) [mm²]": fmt_ci(
                        _get(m, method, "true_final_shape_error_mean"),
                        None,
                        _ci(m, method, "true_final_shape_error_mean"),
                    ),
                    "protective stops per run": _stops(m, runs.get(obj), method),
                    "training steps": fmt(_get(m, method, "data_steps")),
                    "real robot (project page)": reading.text() if reading else DASH,
                }
            )
    return pd.DataFrame(rows)


def inputs_table(metrics: Mapping[str, Metrics]) -> pd.DataFrame:
    """Proposed against Proposed-2in per object: each comparison's two means and its p-value."""
    rows = []
    for obj, m in metrics.items():
        row = {"object": obj}
        specs = (
            *COMPARISONS,
            ("t = 1 deviation |dz|", "t1_deviation_mm_mean", "p_value_t1_deviation_vs_proposed", " mm"),
        )
        for label, key, p_key, unit in specs:
            a, b = _get(m, LEARNED, key), _get(m, TWO_INPUTS, key)
            row[f"{label}: 6in / 2in"] = f"{fmt(a)} / {fmt(b)}{unit}"
            row[f"p ({label})"] = fmt_p(_get(m, TWO_INPUTS, p_key))
        rows.append(row)
    return pd.DataFrame(rows)


def learning_table(learning: pd.DataFrame) -> pd.DataFrame:
    """First and final episode of robot MBRL per input set, mean ± std over seeds."""
    rows = []
    for name, sub in learning.groupby("inputs", sort=False):
        first, last = sub["episode"].min(), sub["episode"].max()
        a, b = sub[sub["episode"] == first], sub[sub["episode"] == last]
        stops = sub.groupby("seed")["protective_stops"].sum(min_count=1)
        rows.append(
            {
                "inputs": str(name),
                "seeds": str(sub["seed"].nunique()),
                "episodes": f"{int(first)}–{int(last)}",
                "first episode [mm²]": fmt_pm(a["shape_error"].mean(), a["shape_error"].std(ddof=1)),
                "final episode [mm²]": fmt_pm(b["shape_error"].mean(), b["shape_error"].std(ddof=1)),
                "final episode, true [mm²]": fmt_pm(
                    b["true_shape_error"].mean(), b["true_shape_error"].std(ddof=1)
                ),
                "protective stops per seed": fmt_pm(stops.mean(), stops.std(ddof=1)),
                "data steps at the end": fmt(b["data_steps"].mean()),
            }
        )
    return pd.DataFrame(rows)


# --- orderings ------------------------------------------------------------------------------


def _chain(values: Mapping[str, float | None]) -> str:
    """``Proposed 1.2 < Geometric 1.45 < Random 2.1``: the methods that have a value, lowest first."""
    known = sorted(((v, k) for k, v in values.items() if v is not None), key=lambda t: t[0])
    out = ""
    for i, (v, k) in enumerate(known):
        if i:
            out += " = " if v == known[i - 1][0] else " < "
        out += f"{k} {fmt(v)}"
    return out or DASH


def _in_order(values: Mapping[str, float | None], order: Sequence[str]) -> bool | None:
    """Whether ``values`` rise strictly along ``order``; None when one of them is missing."""
    seq = [v for v in (values.get(k) for k in order) if v is not None]
    if len(seq) < len(order):
        return None
    return all(a < b for a, b in itertools.pairwise(seq))


def _word(ok: bool | None) -> str:
    return UNKNOWN if ok is None else (HOLDS if ok else FAILS)


def _final_values(m: Metrics, key: str = "final_shape_error_mean") -> dict[str, float | None]:
    return {k: _get(m, k, key) for k in methods_of(m)}


def robot_claims(metrics: Mapping[str, Metrics], training_object: str) -> pd.DataFrame:
    """Each ordering of the paper's robot experiment, the cell's numbers beside, and whether it holds.

    Columns ``section, claim, paper, ours, verdict`` (as :func:`pipeline.report.claims.paper_comparison`).
    """
    rows = []
    order = " < ".join(PAPER_ORDER)
    for obj, m in metrics.items():
        real, steps_real = paper.REAL_TASK.get(obj), paper.REAL_STEPS_TO_REFERENCE.get(obj)
        for label, key, paper_text in (
            ("final error", "final_shape_error_mean",
             " < ".join(real.final[k].text() for k in PAPER_ORDER) + " (project page plot)"
             if real else "not read off (Figs. 12-13)"),
            ("true final error (the cell's truth)", "true_final_shape_error_mean",
             "no ground truth on the real robot"),
        ):  # fmt: skip
            values = {k: _get(m, k, key) for k in PAPER_ORDER}
            rows.append(
                (
                    f"robot {obj}",
                    f"{label}: {order}",
                    paper_text,
                    _chain(values),
                    _in_order(values, PAPER_ORDER),
                )
            )
        s = {k: _get(m, k, "steps_to_reference_mean") for k in ("Proposed", "Geometric")}
        p = fmt_p(_get(m, "Geometric", "p_value_steps_vs_proposed"))
        rows.append(
            (
                f"robot {obj}",
                "steps to the reference line: Proposed < Geometric",
                f"{steps_real['Proposed'].text()} < {steps_real['Geometric'].text()} (Table II, p < 0.05)"
                if steps_real
                else "not in the paper",
                f"{_chain(s)} (p = {p})",
                _in_order(s, ("Proposed", "Geometric")),
            )
        )
    trained = metrics.get(training_object)
    if trained is not None:
        for label, key, p_key, readings, unit in (
            ("prediction error rate", "t1_prediction_error_rate_pct_mean", "p_value_t1_rate_vs_proposed",
             paper.REAL_T1_RATE_PCT, " %"),
            ("cutting-surface deviation", "t1_deviation_mm_mean", "p_value_t1_deviation_vs_proposed",
             paper.REAL_T1_DEVIATION_MM, " mm"),
        ):  # fmt: skip
            v = {k: _get(trained, k, key) for k in ("Proposed", "Geometric")}
            rows.append(
                (
                    f"robot t = 1 ({training_object})",
                    f"{label} at t = 1: Proposed < Geometric",
                    f"{readings['Proposed'].text()} < {readings['Geometric'].text()}{unit} "
                    "(Table III, p < 0.05)",
                    f"{_chain(v)}{unit} (p = {fmt_p(_get(trained, 'Geometric', p_key))})",
                    _in_order(v, ("Proposed", "Geometric")),
                )
            )
    frame = pd.DataFrame(rows, columns=["section", "claim", "paper", "ours", "verdict"])
    frame["verdict"] = [_word(v) for v in frame["verdict"]]
    return frame


def ordering_sentences(metrics: Mapping[str, Metrics], objects: Sequence[str]) -> list[str]:
    """One sentence per object: the methods in order of final error and of steps, and whether
    the paper's orderings (Proposed < Geometric < Random; Proposed fewer steps than Geometric) hold."""
    out = []
    for obj in [o for o in objects if o in metrics] + [o for o in metrics if o not in objects]:
        m = metrics[obj]
        final = _final_values(m)
        ok = _in_order(final, PAPER_ORDER)
        sub = {k: final.get(k) for k in PAPER_ORDER}
        tail = "" if ok is not False else f" (here {_chain(sub)})"
        steps = {k: _get(m, k, "steps_to_reference_mean") for k in ("Proposed", "Geometric")}
        fewer = _in_order(steps, ("Proposed", "Geometric"))
        steps_text = {
            True: "Proposed needs fewer steps to the reference line than Geometric, as in Table II",
            False: "Proposed does not need fewer steps to the reference line than Geometric, unlike Table II",
            None: "steps to the reference line cannot be compared (Proposed or Geometric missing)",
        }[fewer]
        p = _get(m, "Geometric", "p_value_steps_vs_proposed")
        out.append(
            f"Object {obj}: final shape error {_chain(final)}, so Proposed below Geometric below Random "
            f"{_word(ok)}{tail}; {steps_text} ({_chain(steps)}"
            + (f", p = {fmt_p(p)})." if p is not None else ").")
        )
    return out


def inputs_sentence(metrics: Mapping[str, Metrics], obj: str) -> str:
    """Whether the six CSDM inputs earn their place, from Proposed against Proposed-2in on ``obj``."""
    m = metrics.get(obj)
    if m is None or not isinstance(m.get(LEARNED), dict) or not isinstance(m.get(TWO_INPUTS), dict):
        return (
            f"Whether the six CSDM inputs earn their place cannot be said: {LEARNED} and {TWO_INPUTS} "
            f"have not both run on object {obj}."
        )
    parts, better, worse, sig_better, sig_worse = [], 0, 0, 0, 0
    for label, key, p_key, unit in COMPARISONS:
        a, b, p = _get(m, LEARNED, key), _get(m, TWO_INPUTS, key), _get(m, TWO_INPUTS, p_key)
        if a is None or b is None:
            continue
        sig = p is not None and p < SIGNIFICANCE
        better, worse = better + (a < b), worse + (a > b)
        sig_better, sig_worse = sig_better + (a < b and sig), sig_worse + (a > b and sig)
        parts.append(f"{label} {fmt(a)} against {fmt(b)}{unit} (p = {fmt_p(p)})")
    n = len(parts)
    if n == 0:
        verdict = "cannot be said (no comparison has both numbers)"
    elif not worse and sig_better:
        verdict = f"they earn their place (lower on {better} of {n}, significantly on {sig_better})"
    elif not worse and better:
        verdict = f"they point the right way (lower on {better} of {n}) but no difference is significant"
    elif sig_worse and not sig_better:
        verdict = f"they do not earn their place ({TWO_INPUTS} is significantly lower on {sig_worse} of {n})"
    elif not better:
        verdict = f"they do not earn their place ({LEARNED} is lower on none of {n}; nothing significant)"
    else:
        verdict = f"the evidence is mixed (lower on {better} of {n}, higher on {worse})"
    return (
        f"Do the six CSDM inputs earn their place? On object {obj}, {LEARNED} (six inputs) against "
        f"{TWO_INPUTS} (two): " + "; ".join(parts) + f": {verdict}."
    )
