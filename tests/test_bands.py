"""The curves' bands: on runs with a wide spread (some near zero, some high), where mean ± std
goes below 0 mm², the drawn band is the 10th to 90th percentile of the runs (or seeds) at each
step and never goes below zero; mean ± std is only drawn, clipped at 0, where nothing else is
known; every caption says which band it is."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from matplotlib.axes import Axes

from pipeline.algorithms.episode import STEP_COLUMNS, Episode
from pipeline.algorithms.evaluation import summarize
from pipeline.report import figures, robot, robot_figures
from pipeline.report.readers import curve_methods

T = 6
RUNS = 10


def _spread(seed: int) -> np.ndarray:
    """``(RUNS, T + 1)`` shape errors from 4 mm² at t = 0: seven runs end near zero, three stay
    high, so the std at late steps exceeds the mean."""
    rng = np.random.default_rng(seed)
    finals = np.concatenate([rng.uniform(0.005, 0.05, RUNS - 3), rng.uniform(8.0, 14.0, 3)])
    frac = np.linspace(0.0, 1.0, T + 1)
    return 4.0 + (finals[:, None] - 4.0) * frac[None, :] ** 0.5


def _episode(errors: np.ndarray) -> Episode:
    steps = pd.DataFrame(0.0, index=range(T), columns=list(STEP_COLUMNS))
    steps["t"] = np.arange(1, T + 1)
    steps["shape_error"] = errors[1:]
    steps["predicted_shape_error"] = errors[1:]
    return Episode(steps, errors, np.zeros((1, 3)))


ERRORS = {"Proposed-GT": _spread(0), "Geometric": _spread(1)}


def _summary() -> tuple[pd.DataFrame, pd.DataFrame]:
    runs = {m: [_episode(e) for e in errs] for m, errs in ERRORS.items()}
    _, curves, table = summarize(runs, 0.15, {})
    return curves, table


def _polygon(ax: Axes, index: int) -> np.ndarray:
    """``(n, 2)`` vertices of the ``index``-th band drawn on ``ax``."""
    return np.vstack([p.vertices for p in ax.collections[index].get_paths()])


def _edges(vertices: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The band's lower and upper edge at each x, read from its polygon."""
    low = np.array([vertices[np.isclose(vertices[:, 0], xi), 1].min() for xi in x])
    high = np.array([vertices[np.isclose(vertices[:, 0], xi), 1].max() for xi in x])
    return low, high


def test_the_spread_is_wide_enough_that_mean_minus_std_goes_below_zero() -> None:
    for e in ERRORS.values():
        assert (e.mean(axis=0) - e.std(axis=0, ddof=1)).min() < 0.0


def test_curves_carry_the_percentiles_and_keep_their_columns() -> None:
    curves, _ = _summary()
    methods = list(ERRORS)
    assert list(curves.columns) == [
        "step", *methods, *(f"{m}_std" for m in methods), *(f"{m}_p10" for m in methods),
        *(f"{m}_p90" for m in methods), "reference_line",
    ]  # fmt: skip
    assert curve_methods(curves) == methods
    for m, e in ERRORS.items():
        np.testing.assert_allclose(curves[f"{m}_p10"], np.percentile(e, 10, axis=0))
        np.testing.assert_allclose(curves[f"{m}_p90"], np.percentile(e, 90, axis=0))
        assert curves[f"{m}_p10"].min() >= 0.0
        np.testing.assert_allclose(curves[m], e.mean(axis=0))


def test_task_figure_band_is_the_runs_10_to_90_percent_range_and_never_below_zero() -> None:
    curves, _ = _summary()
    fig = figures.task_performance_figure(curves, "A")
    ax = fig.axes[0]
    x = curves["step"].to_numpy(dtype=float)
    for i, m in enumerate(figures.order_methods(ERRORS)):
        vertices = _polygon(ax, i)
        assert vertices[:, 1].min() >= 0.0
        low, high = _edges(vertices, x)
        np.testing.assert_allclose(low, np.percentile(ERRORS[m], 10, axis=0), atol=1e-12)
        np.testing.assert_allclose(high, np.percentile(ERRORS[m], 90, axis=0), atol=1e-12)
    assert "10–90 % of runs" in ax.get_title()
    caption = figures.band_caption(figures.curve_bands(curves))
    assert "10–90 % range over the runs" in caption and "std" not in caption


def test_an_older_curves_file_takes_its_band_from_the_runs_table() -> None:
    """Without the percentile columns the runs table gives the band at every executed step; at
    t = 0, which is no step of a run, mean ± std clipped at 0 (here: std 0, one point)."""
    curves, table = _summary()
    old = curves[[c for c in curves.columns if not c.endswith(("_p10", "_p90"))]]
    fig = figures.task_performance_figure(old, "A", runs=table)
    ax = fig.axes[0]
    x = old["step"].to_numpy(dtype=float)
    for i, m in enumerate(figures.order_methods(ERRORS)):
        vertices = _polygon(ax, i)
        assert vertices[:, 1].min() >= 0.0
        low, high = _edges(vertices, x)
        np.testing.assert_allclose(low, np.percentile(ERRORS[m], 10, axis=0), atol=1e-12)
        np.testing.assert_allclose(high, np.percentile(ERRORS[m], 90, axis=0), atol=1e-12)
    bands = figures.curve_bands(old, runs=table)
    assert {b.kind for b in bands.values()} == {figures.MIXED_BAND}
    assert "10–90 % range over the runs" in figures.band_caption(bands)


def test_mean_and_std_alone_are_clipped_at_zero_and_the_caption_says_so() -> None:
    curves, _ = _summary()
    old = curves[[c for c in curves.columns if not c.endswith(("_p10", "_p90"))]]
    fig = figures.task_performance_figure(old, "A")
    ax = fig.axes[0]
    x = old["step"].to_numpy(dtype=float)
    for i, m in enumerate(figures.order_methods(ERRORS)):
        low, high = _edges(_polygon(ax, i), x)
        np.testing.assert_allclose(low, np.maximum(old[m] - old[f"{m}_std"], 0.0), atol=1e-12)
        np.testing.assert_allclose(high, old[m] + old[f"{m}_std"], atol=1e-12)
        assert low.min() == 0.0  # clipped where mean - std < 0
    assert "clipped at 0" in ax.get_title()
    assert "clipped at 0" in figures.band_caption(figures.curve_bands(old))


def _learning(key: str, groups: list[float]) -> pd.DataFrame:
    """Long table: per ``key`` value, 10 seeds x 5 episodes; seeds 0-6 near zero, 7-9 high."""
    rows = []
    for g in groups:
        for seed in range(RUNS):
            level = 0.02 * (seed + 1) if seed < RUNS - 3 else 3.0 + seed
            for episode in range(5):
                value = g + level * (1.0 + 0.1 * episode)
                rows.append(
                    {key: g, "seed": seed, "episode": episode, "shape_error": value, "protective_stops": 0.0}
                )
    return pd.DataFrame(rows)


def _expected(frame: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    pivot = frame.pivot(index="seed", columns="episode", values="shape_error").to_numpy()
    return np.percentile(pivot, 10, axis=0), np.percentile(pivot, 90, axis=0)


def test_learning_curves_band_is_the_seeds_10_to_90_percent_range() -> None:
    learning = _learning("alpha", [0.0, 0.5])
    g = learning.groupby(["alpha", "episode"])["shape_error"]
    assert ((g.mean() - g.std(ddof=1)) < 0).any()
    fig = figures.learning_curves_figure(learning, T)
    ax = fig.axes[0]
    for i, alpha in enumerate(sorted(learning["alpha"].unique())):
        vertices = _polygon(ax, i)
        assert vertices[:, 1].min() >= 0.0
        low, high = _edges(vertices, np.arange(5.0))
        want_low, want_high = _expected(learning[learning["alpha"] == alpha])
        np.testing.assert_allclose(low, want_low, atol=1e-12)
        np.testing.assert_allclose(high, want_high, atol=1e-12)
    assert "10–90 % of seeds" in ax.get_title()


def test_robot_figures_use_the_same_bands() -> None:
    learning = _learning("inputs", [0.0])
    learning["inputs"] = "6in"
    learning["true_shape_error"] = np.nan
    fig = robot_figures.robot_learning_figure(learning, T)
    vertices = _polygon(fig.axes[0], 0)
    assert vertices[:, 1].min() >= 0.0
    low, high = _edges(vertices, np.arange(5.0))
    want_low, want_high = _expected(learning)
    np.testing.assert_allclose(low, want_low, atol=1e-12)
    np.testing.assert_allclose(high, want_high, atol=1e-12)
    curves, table = _summary()
    fig = robot_figures.robot_task_figure(curves, "A", table)
    x = curves["step"].to_numpy(dtype=float)
    for i, m in enumerate(figures.order_methods(ERRORS)):
        low, high = _edges(_polygon(fig.axes[0], i), x)
        np.testing.assert_allclose(low, np.percentile(ERRORS[m], 10, axis=0), atol=1e-12)
        np.testing.assert_allclose(high, np.percentile(ERRORS[m], 90, axis=0), atol=1e-12)
    rob = robot.RobotInputs(curves={"A": curves}, runs={"A": table}, found=1)
    captions = [i.caption for i in robot.robot_items(rob) if hasattr(i, "png")]
    assert captions and all("10–90 % range over the runs" in c for c in captions)


@pytest.mark.parametrize("over", ["runs", "seeds"])
def test_a_caption_names_each_kind_of_band_it_shows(over: str) -> None:
    z = np.zeros(2)
    bands = {
        "Proposed": figures.Band(z, z, figures.PERCENTILE_BAND),
        "Geometric": figures.Band(z, z, figures.CLIPPED_BAND),
    }
    caption = figures.band_caption(bands, over)
    assert f"10–90 % range over the {over} (never below 0) for Proposed" in caption
    assert f"mean ± std over the {over}, clipped at 0" in caption and "for Geometric" in caption
