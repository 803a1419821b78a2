"""The robot experiment's figures: task performance on the virtual cell and robot MBRL's learning curves.

Built as :mod:`pipeline.report.figures` builds the simulation's (a bare :class:`Figure`, the
methods' colours of :func:`~pipeline.report.figures.method_color`), with the same bands: the
10-90 % range over the runs or seeds, which never goes below 0 as a shape error never does
(mean ± std clipped at 0 where only the mean and std are known).
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from pipeline.report.figures import (
    BAND_PERCENTILES,
    ERROR_LABEL,
    band,
    band_title,
    curve_bands,
    group_band,
    method_color,
    task_performance_figure,
)

INPUT_METHOD = {"6in": "Proposed", "2in": "Proposed-2in"}
"""The method whose colour each CSDM input set's learning curve takes."""


def input_color(name: str) -> str:
    """The colour of an input set: its method's (``6in``: Proposed's), else a spare one fixed by name."""
    return method_color(INPUT_METHOD.get(name, f"inputs {name}"))


def robot_task_figure(curves: pd.DataFrame, obj: str, runs: pd.DataFrame | None = None) -> Figure:
    """Shape error against step on the virtual robot cell, one mean line and band
    (:func:`~pipeline.report.figures.curve_band`) per method, and the reference line.

    Parameters
    ----------
    curves : columns ``step, <method>, <method>_std, [<method>_p10, <method>_p90,] reference_line``
        (``reports/curves/robot-<obj>.csv``).
    obj : the object's name.
    runs : every step of every run (``reports/runs/robot-<obj>.parquet``), for the bands of a
        curves table without percentile columns.
    """
    title = f"Virtual robot cell, object {obj} ({band_title(curve_bands(curves, runs=runs))})"
    return task_performance_figure(curves, obj, runs=runs, title=title)


def robot_learning_figure(learning: pd.DataFrame, steps: int | None = None, obj: str = "A") -> Figure:
    """Robot MBRL: shape error after T steps against episode, the mean and the 10-90 % range
    over seeds, one colour per CSDM input set, the cell's true shape error (mean) dotted; and the
    protective stops per episode.

    Parameters
    ----------
    learning : long table ``inputs, seed, episode, shape_error, true_shape_error, protective_stops, ...``
        (one row per episode of every input set and seed; episode 0: the initial data alone).
    steps : T, for the axis label.
    obj : the training object, for the title.
    """
    fig = Figure(figsize=(9.0, 3.6), layout="constrained")
    ax_err, ax_stop = fig.subplots(1, 2)
    for name in dict.fromkeys(learning["inputs"]):
        sub = learning[learning["inputs"] == name]
        g = sub.groupby("episode", sort=True)
        mean = g["shape_error"].mean()
        x = mean.index.to_numpy(dtype=np.float64)
        color = input_color(str(name))
        n = int(sub["seed"].nunique())
        band(
            ax_err,
            x,
            mean.to_numpy(),
            group_band(sub, "episode", "shape_error"),
            color,
            f"{name} ({n} seeds)",
        )
        true = g["true_shape_error"].mean()
        if true.notna().any():
            ax_err.plot(x, true.to_numpy(), color=color, ls=":", lw=1.4, label=f"{name}, true error")
        stops = g["protective_stops"].mean()
        ax_stop.plot(x, stops.to_numpy(), color=color, marker="o", ms=3, lw=1.4, label=str(name))
    after = f"after T = {steps} steps" if steps else "after T steps"
    ax_err.set(
        xlabel="MBRL episode",
        ylabel=f"{ERROR_LABEL}\n{after}",
        title=f"Robot MBRL, object {obj} (mean, {BAND_PERCENTILES[0]:g}–{BAND_PERCENTILES[1]:g} % of seeds)",
    )
    ax_err.set_ylim(bottom=0.0)
    ax_stop.set(xlabel="MBRL episode", ylabel="protective stops per episode", title="Protective stops (mean)")
    for ax in (ax_err, ax_stop):
        ax.grid(alpha=0.3)
        ax.xaxis.get_major_locator().set_params(integer=True)
    ax_err.legend(fontsize=8)
    return fig
