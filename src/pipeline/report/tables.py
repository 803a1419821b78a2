"""The report's tables: pure functions from loaded metrics to pandas DataFrames of text.

Every table holds formatted strings (``1.234 ± 0.056 [1.19, 1.28]``: mean ± std [95 % bootstrap
interval of the mean], ``0.012 *``, ``—`` for a missing value), so the HTML and the Markdown show
the same thing; a metrics file written before the intervals shows its means without them.
:func:`paper_comparison` states, for each ordering the paper reports, whether it holds in our
run, our numbers beside the paper's. :func:`to_html` and :func:`to_markdown` turn any of them into markup.
"""

from __future__ import annotations

import html
import math
from collections.abc import Mapping, Sequence
from typing import Any

import pandas as pd

from pipeline.constants import OVERCUT_TOLERANCE_MM
from pipeline.report import paper
from pipeline.report.figures import order_methods

HOLDS = "holds"
FAILS = "does not hold"
UNKNOWN = "not evaluable"
DASH = "—"
SIGNIFICANCE = 0.05
"""Paired t-tests are starred below this p-value, as the paper's tables are."""

STEPS_T_LABEL = "paired t (paper)"
"""Column of the paper's paired t-test on the steps to the reference line (T + 1 taken as observed)."""
STEPS_WILCOXON_LABEL = "Wilcoxon, censored at T+1"
"""Column of the censoring-aware test of the steps (``p_value_steps_wilcoxon_vs_proposed``)."""
REACHED_LABEL = "runs reaching it"
"""Column of how many runs reached the reference line, ``k / n``."""
DEFAULT_PAIRING = (
    "paired by run: run r of every method meets the same simulator-noise seed and starts from the "
    "same initial shape; the methods' models (and so their plans) differ, so a pair shares its "
    "noise, not its cuts"
)
"""What "paired" means, for a metrics file written before it recorded ``pairing``."""

Metrics = Mapping[str, Any]
"""One ``reports/metrics/<obj>.json``: method name -> dict of numbers, plus ``reference_line``."""


# --- formatting -----------------------------------------------------------------------------


def _num(x: Any) -> float | None:
    if x is None or isinstance(x, bool):
        return None
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def fmt(x: Any, digits: int = 3) -> str:
    """A number with ``digits`` significant digits; ``—`` when missing or not finite."""
    v = _num(x)
    if v is None:
        return DASH
    return f"{v:.{digits}g}" if abs(v) < 10**digits else f"{v:.0f}"


def fmt_pm(mean: Any, std: Any, digits: int = 3) -> str:
    """``mean ± std`` (``mean`` alone without a std; ``—`` without a mean)."""
    if _num(mean) is None:
        return DASH
    return fmt(mean, digits) if _num(std) is None else f"{fmt(mean, digits)} ± {fmt(std, 2)}"


def _interval(ci: Any) -> tuple[float, float] | None:
    """``(lo, hi)`` of a ``[lo, hi]`` metrics value; None when it is missing or not two numbers."""
    if not isinstance(ci, (list, tuple)) or len(ci) != 2:
        return None
    lo, hi = _num(ci[0]), _num(ci[1])
    return None if lo is None or hi is None else (lo, hi)


def fmt_ci(mean: Any, std: Any, ci: Any, digits: int = 3) -> str:
    """``mean ± std [lo, hi]``: :func:`fmt_pm` and the 95 % interval ``ci`` (``[lo, hi]``) after it;
    without an interval (older metrics, under 2 runs) :func:`fmt_pm` alone."""
    return fmt_ci_suffix(fmt_pm(mean, std, digits), ci, digits)


def fmt_ci_suffix(text: str, ci: Any, digits: int = 3) -> str:
    """``text [lo, hi]``: a formatted mean with the interval ``ci`` after it (``text`` alone
    without an interval, or when ``text`` is ``—``)."""
    bounds = _interval(ci)
    if text == DASH or bounds is None:
        return text
    return f"{text} [{fmt(bounds[0], digits)}, {fmt(bounds[1], digits)}]"


def fmt_p(p: Any) -> str:
    """A p-value, starred below :data:`SIGNIFICANCE`; ``—`` when there is none."""
    v = _num(p)
    if v is None:
        return DASH
    text = f"{v:.2g}" if v >= 1e-4 else f"{v:.1e}"
    return f"{text} *" if v < SIGNIFICANCE else text


def methods_of(metrics: Metrics) -> list[str]:
    """The method names of one metrics file, in the report's order."""
    return order_methods(k for k, v in metrics.items() if isinstance(v, dict))


def _get(metrics: Metrics, method: str, key: str) -> float | None:
    entry = metrics.get(method)
    return _num(entry.get(key)) if isinstance(entry, dict) else None


def _ci_of(metrics: Metrics, method: str, key: str) -> tuple[float, float] | None:
    """The interval of a mean's key (``final_shape_error_mean`` -> ``final_shape_error_ci95``)."""
    entry = metrics.get(method)
    if not isinstance(entry, dict):
        return None
    return _interval(entry.get(f"{key.removesuffix('_mean')}_ci95"))


def mean_cell(metrics: Metrics, method: str, key: str, digits: int = 3) -> str:
    """A method's mean of ``key`` (``<x>_mean``) as ``mean ± std [lo, hi]``, from ``<x>_std`` and
    ``<x>_ci95`` where the metrics have them."""
    std_key = f"{key.removesuffix('_mean')}_std"
    return fmt_ci(
        _get(metrics, method, key), _get(metrics, method, std_key), _ci_of(metrics, method, key), digits
    )


def _percent_cell(metrics: Metrics, method: str, key: str) -> str:
    """A share (0..1) and its interval in per cent: ``12.5 [8.3, 17]``."""
    value, ci = _get(metrics, method, key), _ci_of(metrics, method, key)
    scaled = None if ci is None else (100.0 * ci[0], 100.0 * ci[1])
    return fmt_ci(None if value is None else 100.0 * value, None, scaled)


def runs_caption(metrics: Mapping[str, Metrics]) -> str:
    """How many runs per method each object's numbers rest on, for a caption: ``Runs per method: 6
    on A, B and C`` (``30 on A; 6 on B and C``; per method where an object's methods differ)."""
    groups: dict[str, list[str]] = {}
    for obj, m in metrics.items():
        counts = {meth: _get(m, meth, "runs") for meth in methods_of(m)}
        known = {k: v for k, v in counts.items() if v is not None}
        if not known:
            continue
        values = set(known.values())
        text = (
            fmt(values.pop())
            if len(values) == 1
            else ", ".join(f"{meth} {fmt(v)}" for meth, v in known.items())
        )
        groups.setdefault(text, []).append(str(obj))
    if not groups:
        return "Runs per method: not recorded."
    parts = [f"{text} on {_and(objs)}" for text, objs in groups.items()]
    return "Runs per method: " + "; ".join(parts) + "."


def _and(items: Sequence[str]) -> str:
    return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " and " + items[-1]


def pairing_note(metrics: Mapping[str, Metrics]) -> str:
    """What the tables' paired tests pair and how the steps and intervals are computed, from the
    metrics (object -> metrics file); older files without ``pairing`` get :data:`DEFAULT_PAIRING`."""
    pairing = next(
        (str(m["pairing"]) for m in metrics.values() if isinstance(m.get("pairing"), str)), DEFAULT_PAIRING
    )
    resamples = next(
        (_num(m.get("ci_resamples")) for m in metrics.values() if _num(m.get("ci_resamples")) is not None),
        None,
    )
    seed = next(
        (_num(m.get("ci_seed")) for m in metrics.values() if _num(m.get("ci_seed")) is not None), None
    )
    how = "" if resamples is None else f", {resamples:.0f} resamples"
    how += "" if seed is None else f", seed {seed:.0f}"
    return (
        f"Paired tests compare each method with Proposed, {pairing}. Steps to the reference line are "
        "censored: a run that never reaches the line within T steps counts as T + 1. The column "
        f"'{STEPS_T_LABEL}' is the paper's paired t-test on those numbers, T + 1 taken as observed; "
        f"'{STEPS_WILCOXON_LABEL}' is a Wilcoxon signed-rank test of the same pairs, valid on the "
        "censored values because T + 1 exceeds every observed number of steps (two censored runs tie, "
        "zero differences split their ranks between the signs); "
        f"'{REACHED_LABEL}' counts the runs that reached the line. Brackets hold the 95 % "
        f"percentile-bootstrap interval of the mean over the runs{how}. {runs_caption(metrics)}"
    )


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


# --- the paper comparison -------------------------------------------------------------------


def _flatten(prefix: str, value: Any, out: list[tuple[str, str]]) -> None:
    if isinstance(value, dict) and value:
        for k, v in value.items():
            _flatten(f"{prefix}.{k}" if prefix else str(k), v, out)
    elif isinstance(value, (list, tuple)):
        out.append((prefix, "[" + ", ".join(str(v) for v in value) + "]"))
    else:
        out.append((prefix, "{}" if isinstance(value, dict) else str(value)))


def settings_table(params: Mapping[str, Any]) -> pd.DataFrame:
    """Every params.yaml key (dotted) with its value."""
    rows: list[tuple[str, str]] = []
    _flatten("", dict(params), rows)
    return pd.DataFrame(rows, columns=["setting", "value"])


def key_value_table(items: Mapping[str, Any], key: str, value: str) -> pd.DataFrame:
    """A two-column table from a mapping."""
    return pd.DataFrame([(k, str(v)) for k, v in items.items()], columns=[key, value])


def timings_table(timings: Mapping[str, float] | None, stages: Sequence[str]) -> pd.DataFrame:
    """Seconds per stage: the stages of ``dvc.lock`` (or the pipeline's), then any others timed.

    ``timings`` is ``reports/timings.json`` (``None`` when it was not written): a stage
    without an entry says ``not recorded``.
    """
    timings = timings or {}
    names = list(dict.fromkeys([*stages, *timings]))
    rows = [(n, "not recorded" if n not in timings else f"{float(timings[n]):.1f}") for n in names]
    if timings:
        rows.append(("total (recorded)", f"{sum(float(v) for v in timings.values()):.1f}"))
    return pd.DataFrame(rows, columns=["stage", "seconds"])


# --- markup ---------------------------------------------------------------------------------


def to_html(frame: pd.DataFrame, table_id: str) -> str:
    """A plain HTML table (escaped text, no index) with an id; verdict cells get a class."""
    head = "".join(f"<th>{html.escape(str(c))}</th>" for c in frame.columns)
    body = []
    for row in frame.itertuples(index=False):
        cells = []
        for c, v in zip(frame.columns, row, strict=True):
            text = str(v)
            cls = ""
            if c == "verdict":
                cls = {HOLDS: "holds", FAILS: "fails", UNKNOWN: "unknown"}.get(text, "")
            cells.append(
                f'<td class="{cls}">{html.escape(text)}</td>' if cls else f"<td>{html.escape(text)}</td>"
            )
        body.append("<tr>" + "".join(cells) + "</tr>")
    return (
        f'<table id="{html.escape(table_id)}"><thead><tr>{head}</tr></thead>'
        f"<tbody>{''.join(body)}</tbody></table>"
    )


def _md_cell(v: Any) -> str:
    return str(v).replace("|", "\\|").replace("\n", " ")


def to_markdown(frame: pd.DataFrame) -> str:
    """A GitHub-flavoured pipe table."""
    lines = [
        "| " + " | ".join(_md_cell(c) for c in frame.columns) + " |",
        "|" + "|".join(" --- " for _ in frame.columns) + "|",
    ]
    lines += ["| " + " | ".join(_md_cell(v) for v in row) + " |" for row in frame.itertuples(index=False)]
    return "\n".join(lines)
