"""The report's table cells: numbers, means with their intervals and p-values formatted as text,
and the captions that say what the cells mean (:mod:`pipeline.report.tables` builds the tables).

Every cell is a string (``1.234 ± 0.056 [1.19, 1.28]``: mean ± std [95 % bootstrap interval of the
mean], ``0.012 *``, ``—`` for a missing value), so the HTML and the Markdown show the same thing.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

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
