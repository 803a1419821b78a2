"""The report's figures: pure functions from loaded tables to matplotlib Figures, and PNG bytes.

Figures are built with :class:`matplotlib.figure.Figure` directly (Agg canvas, no pyplot),
so no global backend or figure registry is touched. Each method keeps one colour in every
figure (:func:`method_color`); shape error is in mm^2, z in mm, angles in degrees.
"""

from __future__ import annotations

import io
import zlib
from collections.abc import Iterable, Sequence

import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.figure import Figure

METHOD_COLORS: dict[str, str] = {
    "Random": "#7f7f7f",
    "Geometric": "#2ca02c",
    "Proposed": "#d62728",
    "Proposed-2in": "#f28e2b",
    "Proposed-GT": "#1f77b4",
    "DirectReg-S": "#9467bd",
    "DirectReg-M": "#8c564b",
    "DirectReg-L": "#e377c2",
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


def band(
    ax: Axes,
    x: np.ndarray,
    mean: np.ndarray,
    std: np.ndarray,
    color: str,
    label: str,
    floor: float | None = None,
    ls: str = "-",
) -> None:
    """A mean line and its ``mean ± std`` band; the band's lower edge is clipped at ``floor``
    when one is given (a shape error is never negative); a NaN std counts as 0."""
    std = np.nan_to_num(np.asarray(std, dtype=np.float64))
    mean = np.asarray(mean, dtype=np.float64)
    low = mean - std if floor is None else np.maximum(mean - std, floor)
    ax.plot(x, mean, color=color, lw=1.8, ls=ls, label=label)
    ax.fill_between(x, low, mean + std, color=color, alpha=0.18, lw=0)


def learning_curves_figure(curves: pd.DataFrame, steps: int | None = None) -> Figure:
    """Shape error after T steps against MBRL episode, mean and std over seeds, one line per alpha.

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
        g = sub.groupby("episode")
        mean = g["shape_error"].mean()
        std = g["shape_error"].std(ddof=1).reindex(mean.index)
        n = int(sub["seed"].nunique())
        color = palette[i % len(palette)]
        band(
            ax_err,
            mean.index.to_numpy(),
            mean.to_numpy(),
            std.to_numpy(),
            color,
            f"α = {alpha:g} ({n} seeds)",
        )
        stops = g["protective_stops"].mean()
        ax_stop.plot(stops.index.to_numpy(), stops.to_numpy(), color=color, marker="o", ms=3, lw=1.4)
    after = f"after T = {steps} steps" if steps else "after T steps"
    ax_err.set(xlabel="MBRL episode", ylabel=f"{ERROR_LABEL}\n{after}", title="Learning curves (mean ± std)")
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
    floor: float | None = None,
    title: str | None = None,
) -> Figure:
    """Shape error against step for every method: mean line, std band, the reference line.

    Parameters
    ----------
    curves : columns ``step, <method>, <method>_std, reference_line`` (``reports/curves/<obj>.csv``).
    obj : the object's name, for the title.
    methods : which methods to draw (default: every mean column).
    floor : clip the bands' lower edges here (e.g. 0: a shape error is never negative).
    title : the axes' title (default: task performance of ``obj``, mean ± std over runs).
    """
    if methods is None:
        methods = [
            c for c in curves.columns if c not in ("step", "reference_line") and not c.endswith("_std")
        ]
    fig = Figure(figsize=(6.4, 4.0), layout="constrained")
    ax = fig.subplots()
    x = curves["step"].to_numpy()
    for m in order_methods(methods):
        std_col = f"{m}_std"
        std = curves[std_col].to_numpy() if std_col in curves else np.zeros(len(curves))
        band(ax, x, curves[m].to_numpy(dtype=np.float64), std, method_color(m), m, floor)
    if "reference_line" in curves:
        ref = float(curves["reference_line"].iloc[0])
        if np.isfinite(ref):
            ax.axhline(ref, color="black", ls="--", lw=1.2, label=f"reference line ({ref:.3g})")
    if title is None:
        title = f"Task performance, object {obj} (mean ± std over runs)"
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
