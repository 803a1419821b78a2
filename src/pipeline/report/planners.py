"""The planners-by-budget study in the report: a table, a figure and findings from
``reports/metrics/planners.json`` (``grind planners``).

The file maps ``<planner>`` (runs under the default depth sampling, ``settings.depth_sampling``)
and ``<planner>@<sampling>`` (the other sampling) to ``{K: {final_shape_error_mean, _std,
_ci95, runs, seconds_per_plan_mean, finals}}``, beside a ``settings`` entry. The reference is
the paper's planner, random shooting over a fixed z range, at its largest budget (K = 1000).
Every sentence of :func:`planners_findings` is computed from those numbers.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from pipeline.report.cells import _num
from pipeline.report.figures import ERROR_LABEL, to_png
from pipeline.report.tables import DASH, fmt, fmt_pm

PLANNER_ORDER = ("random_shooting", "cem", "icem", "mppi")
PLANNER_LABELS = {"random_shooting": "random shooting", "cem": "CEM", "icem": "iCEM", "mppi": "MPPI"}
PLANNER_COLORS = {"random_shooting": "#7f7f7f", "cem": "#2ca02c", "icem": "#d62728", "mppi": "#1f77b4"}
"""One colour per planner; the depth sampling is the line style (:data:`SAMPLING_STYLES`)."""
SAMPLING_STYLES = {"fixed": ("-", "o"), "surface": ("-.", "s")}
"""Line style and marker per depth sampling (the dashed line is the reference level)."""
PAPER = ("random_shooting", "fixed")
"""The paper's planner."""
GOAL_FACTOR = 4
"""The goal: the paper planner's final error at its largest K with this many times fewer samples."""


@dataclass(frozen=True)
class Series:
    """One planner under one sampling: its entries by K, ascending."""

    key: str
    planner: str
    sampling: str
    budgets: list[int]
    entries: list[Mapping[str, Any]]

    @property
    def label(self) -> str:
        return f"{PLANNER_LABELS.get(self.planner, self.planner)} ({self.sampling})"

    def mean(self, k: int) -> float | None:
        if k not in self.budgets:
            return None
        return _num(self.entries[self.budgets.index(k)].get("final_shape_error_mean"))

    def entry(self, k: int) -> Mapping[str, Any] | None:
        return self.entries[self.budgets.index(k)] if k in self.budgets else None


def series(data: Mapping[str, Any]) -> list[Series]:
    """Every (planner, sampling) of the file, planners in :data:`PLANNER_ORDER`, fixed first."""
    default = str(data.get("settings", {}).get("depth_sampling", "fixed"))
    out = []
    for key, by_k in data.items():
        if key == "settings" or not isinstance(by_k, Mapping):
            continue
        planner, _, sampling = key.partition("@")
        pairs = sorted((int(k), v) for k, v in by_k.items())
        out.append(Series(key, planner, sampling or default, [k for k, _ in pairs], [v for _, v in pairs]))
    rank = {p: i for i, p in enumerate(PLANNER_ORDER)}
    return sorted(out, key=lambda s: (rank.get(s.planner, len(rank)), s.sampling != "fixed", s.key))


def _find(all_series: list[Series], planner: str, sampling: str) -> Series | None:
    return next((s for s in all_series if (s.planner, s.sampling) == (planner, sampling)), None)


def reference(data: Mapping[str, Any]) -> tuple[int, float] | None:
    """``(K, mean final error)`` of the paper's planner at its largest budget with a mean."""
    paper = _find(series(data), *PAPER)
    if paper is None:
        return None
    for k in reversed(paper.budgets):
        m = paper.mean(k)
        if m is not None:
            return k, m
    return None


def planners_table(data: Mapping[str, Any]) -> pd.DataFrame:
    """One row per planner, sampling and K: ``mean ± std`` of the final shape error, its 95 %
    bootstrap interval, the runs and the mean wall time of one plan (text cells)."""
    rows = []
    for s in series(data):
        for k, e in zip(s.budgets, s.entries, strict=True):
            ci = e.get("final_shape_error_ci95")
            ci_text = DASH
            if isinstance(ci, (list, tuple)) and len(ci) == 2 and None not in ci:
                ci_text = f"[{fmt(ci[0])}, {fmt(ci[1])}]"
            rows.append(
                {
                    "planner": PLANNER_LABELS.get(s.planner, s.planner),
                    "depth sampling": s.sampling,
                    "K": str(k),
                    "final shape error [mm²]": fmt_pm(
                        e.get("final_shape_error_mean"), e.get("final_shape_error_std")
                    ),
                    "95 % CI of the mean": ci_text,
                    "runs": str(e.get("runs", DASH)),
                    "s / plan": fmt(e.get("seconds_per_plan_mean"), 2),
                }
            )
    columns = ["planner", "depth sampling", "K", "final shape error [mm²]", "95 % CI of the mean", "runs"]
    return pd.DataFrame(rows, columns=[*columns, "s / plan"])


def _interval(entry: Mapping[str, Any]) -> tuple[float, float] | None:
    ci = entry.get("final_shape_error_ci95")
    if not isinstance(ci, (list, tuple)) or len(ci) != 2:
        return None
    lo, hi = _num(ci[0]), _num(ci[1])
    return None if lo is None or hi is None else (lo, hi)


ZOOM_ABOVE = 0.05
"""The figure's right panel shows final errors up to this fraction above the reference level."""


def planners_figure(data: Mapping[str, Any]) -> bytes:
    """PNG: mean final shape error against K (log2 axis), one line per planner and sampling
    with its 95 % bootstrap band, the paper planner's level at its largest K dashed; the left
    panel shows everything, the right one the range up to :data:`ZOOM_ABOVE` above that level."""
    fig = Figure(figsize=(10.0, 4.2), layout="constrained")
    axes = fig.subplots(1, 2)
    budgets = sorted({k for s in series(data) for k in s.budgets})
    ref = reference(data)
    lowest = np.inf
    for ax in axes:
        for s in series(data):
            ks = np.array(s.budgets, dtype=np.float64)
            means = np.array([np.nan if (m := s.mean(k)) is None else m for k in s.budgets])
            lo, hi = means.copy(), means.copy()
            for i, e in enumerate(s.entries):
                ci = _interval(e)
                if ci is not None:
                    lo[i], hi[i] = ci
            ls, marker = SAMPLING_STYLES.get(s.sampling, ("-", "o"))
            color = PLANNER_COLORS.get(s.planner, "#8c564b")
            lw = 2.4 if (s.planner, s.sampling) == PAPER else 1.5
            ax.plot(ks, means, color=color, ls=ls, marker=marker, ms=4, lw=lw, label=s.label)
            ax.fill_between(ks, lo, hi, color=color, alpha=0.12, lw=0)
            if np.isfinite(lo).any():
                lowest = min(lowest, float(np.nanmin(lo)))
        if ref is not None:
            ax.axhline(ref[1], color="black", ls="--", lw=1.1, label=f"random shooting (fixed), K = {ref[0]}")
        ax.set_xscale("log", base=2)
        if budgets:
            ax.set_xticks(budgets, [str(k) for k in budgets])
            ax.minorticks_off()
        ax.set(xlabel="sample budget K (candidate sequences per plan)", ylabel=f"final {ERROR_LABEL}")
        ax.grid(alpha=0.3)
    runs = data.get("settings", {}).get("runs")
    band = f"mean and 95 % bootstrap interval of {runs} runs" if runs else "mean and 95 % bootstrap interval"
    fig.suptitle(f"Planners by budget on Proposed-GT's model: {band}", fontsize=10)
    axes[0].set_title("Every planner and depth sampling", fontsize=9)
    axes[0].legend(fontsize=7, ncol=2)
    if ref is not None and np.isfinite(lowest):
        top = ref[1] * (1.0 + ZOOM_ABOVE)
        axes[1].set_ylim(min(lowest, ref[1]) - 0.1 * (top - min(lowest, ref[1])), top)
        axes[1].set_title(f"Near the reference (up to {100 * ZOOM_ABOVE:g} % above it)", fontsize=9)
    return to_png(fig)


def _smallest_reaching(s: Series, level: float) -> tuple[int, float] | None:
    """The smallest K whose mean final error is at or below ``level``, and that mean."""
    for k in s.budgets:
        m = s.mean(k)
        if m is not None and m <= level:
            return k, m
    return None


def _relative(value: float, level: float) -> str:
    pct = 100.0 * (value - level) / level
    return f"{abs(pct):.1f} % {'above' if pct > 0 else 'below'}"


def _who_reaches_first(all_series: list[Series], k_ref: int, level: float) -> str | None:
    """Which series reaches ``level`` at the smallest K (ties: the lower mean), and who else
    does below ``k_ref``."""
    reaching = []
    for s in all_series:
        hit = _smallest_reaching(s, level)
        if hit is not None:
            reaching.append((hit[0], hit[1], s))
    if not reaching:
        return None
    reaching.sort(key=lambda t: (t[0], t[1]))
    k, m, first = reaching[0]
    fewer = f", {k_ref / k:.3g} times fewer samples" if k < k_ref else ""
    text = f"The smallest budget that reaches that final error is K = {k}, by {first.label}"
    text += f" ({m:.4g} mm²{fewer})."
    others = [f"{s.label} at K = {ko}" for ko, _, s in reaching[1:] if ko < k_ref]
    return text + (f" Also below K = {k_ref}: {', '.join(others)}." if others else "")


def _within(value: float, ci: tuple[float, float] | None) -> str:
    """``, inside (outside) the reference's 95 % interval [lo, hi]``; nothing without one."""
    if ci is None:
        return ""
    where = "inside" if ci[0] <= value <= ci[1] else "outside"
    return f", {where} the reference's 95 % interval [{ci[0]:.4g}, {ci[1]:.4g}]"


def _goal(all_series: list[Series], k_goal: int, level: float, ci: tuple[float, float] | None) -> str:
    """Whether any series reaches ``level`` at some K <= ``k_goal``, else the closest at ``k_goal``."""
    goal = f"The goal, the reference's final error with {GOAL_FACTOR} times fewer samples (K ≤ {k_goal}),"
    met = [
        s.label for s in all_series if (hit := _smallest_reaching(s, level)) is not None and hit[0] <= k_goal
    ]
    if met:
        return f"{goal} is met by {', '.join(met)}."
    at_goal = [(m, s) for s in all_series if (m := s.mean(k_goal)) is not None]
    if not at_goal:
        return f"{goal} is not evaluable: no planner has a result at K = {k_goal}."
    m, s = min(at_goal, key=lambda t: t[0])
    closest = f"the closest at K = {k_goal} is {s.label} at {m:.4g} mm², {_relative(m, level)} it"
    return f"{goal} is not met: {closest}{_within(m, ci)}."


def _surface_at(
    all_series: list[Series], k_goal: int, k_ref: int, level: float, ci: tuple[float, float] | None
) -> str:
    """How close random shooting with ``surface`` sampling at ``k_goal`` comes to ``level``."""
    surface = _find(all_series, "random_shooting", "surface")
    entry = None if surface is None else surface.entry(k_goal)
    m = None if entry is None else _num(entry.get("final_shape_error_mean"))
    if entry is None or m is None:
        return f"Random shooting with surface sampling has no result at K = {k_goal}."
    std = _num(entry.get("final_shape_error_std"))
    spread = "" if std is None else f" ± {std:.2g}"
    verdict = "reaches it" if m <= level else "does not reach it"
    return (
        f"Random shooting with surface sampling at K = {k_goal} ends at {m:.4g}{spread} mm², "
        f"{_relative(m, level)} fixed sampling at K = {k_ref} ({level:.4g} mm²{_within(m, ci)}): "
        f"it {verdict}."
    )


def planners_findings(data: Mapping[str, Any]) -> list[str]:
    """Plain sentences from the numbers: who reaches the paper planner's final error at its
    largest K with the fewest samples, whether any does with :data:`GOAL_FACTOR` times fewer,
    and how close random shooting with ``surface`` sampling comes at that smaller budget."""
    all_series = series(data)
    ref = reference(data)
    if ref is None:
        return ["The planners file holds no result of random shooting with fixed sampling, the reference."]
    k_ref, level = ref
    runs = data.get("settings", {}).get("runs")
    of_runs = f" (mean of {runs} runs)" if runs else ""
    out = [
        f"Reference: random shooting with fixed sampling, the paper's planner, ends at {level:.4g} mm² "
        f"at K = {k_ref}{of_runs}."
    ]
    first = _who_reaches_first(all_series, k_ref, level)
    if first is not None:
        out.append(first)
    small = [k for k in sorted({k for s in all_series for k in s.budgets}) if k * GOAL_FACTOR <= k_ref]
    if not small:
        out.append(
            f"No budget of K ≤ {k_ref / GOAL_FACTOR:g} was run: the {GOAL_FACTOR}x goal is not evaluable."
        )
        return out
    paper = _find(all_series, *PAPER)
    entry = None if paper is None else paper.entry(k_ref)
    ci = None if entry is None else _interval(entry)
    out.append(_goal(all_series, small[-1], level, ci))
    out.append(_surface_at(all_series, small[-1], k_ref, level, ci))
    return out
