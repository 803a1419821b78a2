"""The report's figures: pure functions from loaded tables to matplotlib Figures, and PNG bytes.

Figures are built with :class:`matplotlib.figure.Figure` directly (Agg canvas, no pyplot),
so no global backend or figure registry is touched. Each method keeps one colour in every
figure (:func:`method_color`); shape error is in mm^2, z in mm, angles in degrees.
"""

from __future__ import annotations

import io
import zlib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from pipeline.report.readers import curve_methods

METHOD_COLORS: dict[str, str] = {
    "Random": "#7f7f7f",
    "Geometric": "#2ca02c",
    "Proposed": "#d62728",
    "Proposed-paper": "#ff9896",
    "Proposed-2in": "#f28e2b",
    "Proposed-GT": "#1f77b4",
    "DirectReg-S": "#9467bd",
    "DirectReg-M": "#8c564b",
    "DirectReg-L": "#e377c2",
    "DirectReg-A": "#c5b0d5",
    "DirectReg-AB": "#c49c94",
    "DirectReg-AC": "#f7b6d2",
    "MFRL-SAC": "#bcbd22",
}
"""One colour per method, the same in every figure; the order is the report's method order."""
_SPARE_COLORS = ("#17becf", "#ff7f0e", "#393b79", "#637939", "#8c6d31", "#843c39")
ALPHA_COLORS = ("#440154", "#31688e", "#35b779", "#b5a300", "#21918c", "#90d743")
"""Learning curves: one colour per alpha (viridis-like, darkest first; yellow darkened to read on white)."""
ERROR_LABEL = "shape error $d_{CD}$ [mm$^2$]"
DPI = 110


def method_color(name: str) -> str:
    """The method's colour; an unknown name gets a spare colour fixed by its name."""
    if name in METHOD_COLORS:
        return METHOD_COLORS[name]
    return _SPARE_COLORS[zlib.crc32(name.encode()) % len(_SPARE_COLORS)]


def order_methods(names: Iterable[str]) -> list[str]:
    """Known methods in the paper's order, then any others in the order given."""
    names = list(dict.fromkeys(names))
    known = [m for m in METHOD_COLORS if m in names]
    return known + [m for m in names if m not in METHOD_COLORS]


def to_png(fig: Figure, dpi: int = DPI) -> bytes:
    """The figure as PNG bytes (no timestamp in the metadata, so equal figures give equal bytes)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, metadata={"Software": None})
    return buf.getvalue()


BAND_PERCENTILES = (10.0, 90.0)
"""Every curve's band: this range of the runs (or seeds) at each step; a percentile of shape
errors is a shape error, so the band never goes below 0."""
PERCENTILE_BAND = "percentile"
CLIPPED_BAND = "clipped"
MIXED_BAND = "mixed"
"""Kinds of :class:`Band`: the 10-90 % range of the runs; ``mean ± std`` clipped at 0 (where
only the mean and std are known); the range where the runs table has the step, else clipped."""


@dataclass(frozen=True)
class Band:
    """A curve's shaded band: ``low`` and ``high``, shape ``(n,)`` (one per x), and its kind."""

    low: np.ndarray
    high: np.ndarray
    kind: str
    """:data:`PERCENTILE_BAND`, :data:`CLIPPED_BAND` or :data:`MIXED_BAND`."""


def clipped_band(mean: np.ndarray, std: np.ndarray) -> Band:
    """``mean ± std`` with its lower edge clipped at 0 (a shape error is never negative); a NaN
    std counts as 0. ``mean, std``: shape ``(n,)``."""
    mean = np.asarray(mean, dtype=np.float64)
    std = np.nan_to_num(np.asarray(std, dtype=np.float64))
    return Band(np.maximum(mean - std, 0.0), mean + std, CLIPPED_BAND)


def group_band(frame: pd.DataFrame, by: str, value: str) -> Band:
    """The :data:`BAND_PERCENTILES` range of ``frame[value]`` in each group of ``frame[by]``
    (sorted by ``by``; NaN values left out), e.g. over the seeds at each episode."""
    g = frame.groupby(by, sort=True)[value]
    low, high = (g.quantile(p / 100.0).to_numpy(dtype=np.float64) for p in BAND_PERCENTILES)
    return Band(low, high, PERCENTILE_BAND)


def curve_band(curves: pd.DataFrame, method: str, runs: pd.DataFrame | None = None) -> Band:
    """The band of one method's curve in a curves table (``step, <method>, <method>_std, ...``).

    The table's ``<method>_p10`` and ``<method>_p90`` where it has them; else the percentiles of
    ``runs`` (``method, run, t, shape_error``, one row per executed step) at each step, falling
    back to :func:`clipped_band` at the steps the runs lack (t = 0 is not a step of a run); else,
    from the mean and std alone, :func:`clipped_band`.
    """
    low_col, high_col = (f"{method}_p{p:g}" for p in BAND_PERCENTILES)
    if low_col in curves and high_col in curves:
        return Band(
            curves[low_col].to_numpy(dtype=np.float64),
            curves[high_col].to_numpy(dtype=np.float64),
            PERCENTILE_BAND,
        )
    std_col = f"{method}_std"
    std = curves[std_col].to_numpy() if std_col in curves else np.zeros(len(curves))
    clipped = clipped_band(curves[method].to_numpy(dtype=np.float64), std)
    if runs is None or not {"method", "t", "shape_error"} <= set(runs.columns):
        return clipped
    sub = runs[runs["method"] == method]
    if sub.empty:
        return clipped
    steps = curves["step"].to_numpy()
    per_step = group_band(sub, "t", "shape_error")
    at = pd.Index(np.sort(sub["t"].unique()))
    low = np.array(pd.Series(per_step.low, index=at).reindex(steps), dtype=np.float64)
    high = np.array(pd.Series(per_step.high, index=at).reindex(steps), dtype=np.float64)
    lacking = ~np.isfinite(low) | ~np.isfinite(high)
    if lacking.all():
        return clipped
    low[lacking], high[lacking] = clipped.low[lacking], clipped.high[lacking]
    return Band(low, high, MIXED_BAND if lacking.any() else PERCENTILE_BAND)


def curve_bands(
    curves: pd.DataFrame, methods: Sequence[str] | None = None, runs: pd.DataFrame | None = None
) -> dict[str, Band]:
    """:func:`curve_band` of each method (default: every mean column), in the report's order."""
    names = curve_methods(curves) if methods is None else list(methods)
    return {m: curve_band(curves, m, runs) for m in order_methods(names)}


def band_caption(bands: Mapping[str, Band], over: str = "runs") -> str:
    """What the shaded bands are, in words for a caption (``over``: runs or seeds)."""
    low, high = BAND_PERCENTILES
    words = {
        PERCENTILE_BAND: f"the {low:g}–{high:g} % range over the {over} (never below 0)",
        CLIPPED_BAND: f"mean ± std over the {over}, clipped at 0 (only the mean and std were available)",
        MIXED_BAND: f"the {low:g}–{high:g} % range over the {over} at every step of the runs, "
        "mean ± std clipped at 0 where the runs table has no step (t = 0)",
    }
    kinds: dict[str, list[str]] = {}
    for name, b in bands.items():
        kinds.setdefault(b.kind, []).append(name)
    if len(kinds) <= 1:
        return f"shaded: {words[next(iter(kinds), PERCENTILE_BAND)]}"
    return "shaded: " + "; ".join(f"{words[k]} for {', '.join(names)}" for k, names in kinds.items())


def band_title(bands: Mapping[str, Band], over: str = "runs") -> str:
    """A short name of the bands for an axes title: ``mean, 10–90 % of runs``."""
    low, high = BAND_PERCENTILES
    kinds = {b.kind for b in bands.values()}
    if kinds <= {PERCENTILE_BAND}:
        return f"mean, {low:g}–{high:g} % of {over}"
    if kinds == {CLIPPED_BAND}:
        return f"mean ± std over {over}, clipped at 0"
    return f"mean, {low:g}–{high:g} % of {over} where known"


def band(
    ax: Axes, x: np.ndarray, mean: np.ndarray, shade: Band, color: str, label: str, ls: str = "-"
) -> None:
    """A mean line and its shaded band (``x``, ``mean``: shape ``(n,)``)."""
    ax.plot(x, np.asarray(mean, dtype=np.float64), color=color, lw=1.8, ls=ls, label=label)
    ax.fill_between(x, shade.low, shade.high, color=color, alpha=0.18, lw=0)


def learning_curves_figure(curves: pd.DataFrame, steps: int | None = None) -> Figure:
    """Shape error after T steps against MBRL episode, one line per alpha: the mean over seeds and
    the 10-90 % range of the seeds (:data:`BAND_PERCENTILES`).

    Parameters
    ----------
    curves : long table with columns ``alpha, seed, episode, shape_error, protective_stops``
        (one row per episode of every seed and alpha).
    steps : T, for the axis label.
    """
    fig = Figure(figsize=(9.0, 3.6), layout="constrained")
    ax_err, ax_stop = fig.subplots(1, 2)
    alphas = sorted(curves["alpha"].unique())
    palette = ALPHA_COLORS
    for i, alpha in enumerate(alphas):
        sub = curves[curves["alpha"] == alpha]
        g = sub.groupby("episode", sort=True)
        mean = g["shape_error"].mean()
        n = int(sub["seed"].nunique())
        color = palette[i % len(palette)]
        shade = group_band(sub, "episode", "shape_error")
        band(ax_err, mean.index.to_numpy(), mean.to_numpy(), shade, color, f"α = {alpha:g} ({n} seeds)")
        stops = g["protective_stops"].mean()
        ax_stop.plot(stops.index.to_numpy(), stops.to_numpy(), color=color, marker="o", ms=3, lw=1.4)
    after = f"after T = {steps} steps" if steps else "after T steps"
    low, high = BAND_PERCENTILES
    ax_err.set(
        xlabel="MBRL episode",
        ylabel=f"{ERROR_LABEL}\n{after}",
        title=f"Learning curves (mean, {low:g}–{high:g} % of seeds)",
    )
    ax_stop.set(xlabel="MBRL episode", ylabel="protective stops per episode", title="Protective stops (mean)")
    for ax in (ax_err, ax_stop):
        ax.grid(alpha=0.3)
        ax.xaxis.get_major_locator().set_params(integer=True)
    ax_err.legend(fontsize=8)
    return fig


def task_performance_figure(
    curves: pd.DataFrame,
    obj: str,
    methods: Sequence[str] | None = None,
    runs: pd.DataFrame | None = None,
    title: str | None = None,
) -> Figure:
    """Shape error against step for every method: mean line, band (:func:`curve_band`), the
    reference line.

    Parameters
    ----------
    curves : columns ``step, <method>, <method>_std, [<method>_p10, <method>_p90,] reference_line``
        (``reports/curves/<obj>.csv``).
    obj : the object's name, for the title.
    methods : which methods to draw (default: every mean column).
    runs : every step of every run (``reports/runs/<obj>.parquet``), for the bands of a curves
        table without percentile columns.
    title : the axes' title (default: task performance of ``obj`` and :func:`band_title`).
    """
    bands = curve_bands(curves, methods, runs)
    fig = Figure(figsize=(6.4, 4.0), layout="constrained")
    ax = fig.subplots()
    x = curves["step"].to_numpy()
    for m, shade in bands.items():
        band(ax, x, curves[m].to_numpy(dtype=np.float64), shade, method_color(m), m)
    if "reference_line" in curves:
        ref = float(curves["reference_line"].iloc[0])
        if np.isfinite(ref):
            ax.axhline(ref, color="black", ls="--", lw=1.2, label=f"reference line ({ref:.3g})")
    if title is None:
        title = f"Task performance, object {obj} ({band_title(bands)})"
    ax.set(xlabel="step t", ylabel=ERROR_LABEL, title=title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return fig


FIRST_ACTION_AXES = (("z", "depth z [mm]"), ("roll", "roll [deg]"), ("pitch", "pitch [deg]"))


def first_actions_figure(
    actions: pd.DataFrame, obj: str, methods: Sequence[str] = ("Geometric", "Proposed")
) -> Figure:
    """Histograms of the first chosen cutting surface (z, roll, pitch), one colour per method.

    Parameters
    ----------
    actions : columns ``method, roll, pitch, z``; one row per planning from the initial shape.
    obj : the object's name, for the title.
    methods : the methods to compare (those absent from ``actions`` are left out).
    """
    present = [m for m in methods if (actions["method"] == m).any()]
    fig = Figure(figsize=(10.0, 3.4), layout="constrained")
    axes = fig.subplots(1, 3)
    for ax, (col, label) in zip(axes, FIRST_ACTION_AXES, strict=True):
        values = actions.loc[actions["method"].isin(present), col].to_numpy(dtype=np.float64)
        values = values[np.isfinite(values)]
        lo, hi = (float(values.min()), float(values.max())) if values.size else (0.0, 1.0)
        if hi <= lo:
            lo, hi = lo - 0.5, hi + 0.5
        bins = np.linspace(lo, hi, 31)
        for m in present:
            v = actions.loc[actions["method"] == m, col].to_numpy(dtype=np.float64)
            ax.hist(
                v[np.isfinite(v)], bins=bins, color=method_color(m), alpha=0.45, label=f"{m} (n = {v.size})"
            )
            ax.hist(v[np.isfinite(v)], bins=bins, color=method_color(m), histtype="step", lw=1.2)
        ax.set(xlabel=label, ylabel="plannings")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"First cutting surface from the initial shape, object {obj}")
    return fig
