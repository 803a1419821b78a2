"""Headline metrics: the few numbers a reader compares across DVC experiments.

The full statistics of an evaluation (``reports/metrics/<object>.json``) hold some sixty values
per object, which ``dvc metrics show`` and ``dvc exp show`` flatten into one unreadable line.
The headline keeps seven per method, one small JSON file per method
(``reports/headline/<object>/<method>.json``), so that DVC prints one row per (object, method)
and seven columns: a table that fits a terminal.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from numbers import Real
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.io.atomic import atomic_dir, write_json_atomic

HEADLINE_KEYS: dict[str, str | tuple[str, int]] = {
    "final": "final_shape_error_mean",
    "final_ci95_lo": ("final_shape_error_ci95", 0),
    "final_ci95_hi": ("final_shape_error_ci95", 1),
    "steps": "steps_to_reference_mean",
    "t1_rate_pct": "t1_prediction_error_rate_pct_mean",
    "overcut_max_mm": "overcut_depth_max_mm",
    "idle_first10": "idle_fraction_first10",
}
"""Headline key -> where in the full metrics it is taken from: a key, or ``(key, i)`` for the
i-th end of an interval ``[lo, hi]``. The mean final shape error (mm^2) with its 95 % bootstrap
interval, the mean steps to the reference line, the t = 1 shape-prediction error rate (%), the
deepest over-cut into the target (mm) and the idle share of the first 10 steps."""


def _round(value: Any) -> float | None:
    """A finite number rounded to 4 decimals; None for anything else (DVC metrics must be numbers)."""
    if not isinstance(value, Real) or isinstance(value, (bool, np.bool_)):
        return None
    return round(float(value), 4) if math.isfinite(value) else None


def _pick(stats: Mapping[str, Any], source: str | tuple[str, int]) -> Any:
    if isinstance(source, str):
        return stats.get(source)
    key, i = source
    interval = stats.get(key)
    return interval[i] if isinstance(interval, (list, tuple)) and len(interval) == 2 else None


def headline(metrics: Mapping[str, Any]) -> dict[str, dict[str, float | None]]:
    """Method -> its headline numbers (rounded to 4 decimals; null where the full metrics have none,
    as older metrics without intervals or idle steps)."""
    return {
        method: {short: _round(_pick(stats, source)) for short, source in HEADLINE_KEYS.items()}
        for method, stats in metrics.items()
        if isinstance(stats, Mapping) and "final_shape_error_mean" in stats
    }


def write_headline(folder: str | Path, metrics: Mapping[str, Any]) -> Path:
    """Replace ``folder`` with one ``<method>.json`` per method of ``metrics``, atomically."""
    with atomic_dir(folder) as tmp:
        for method, numbers in headline(metrics).items():
            write_json_atomic(tmp / f"{method}.json", numbers)
    return Path(folder)


def write_curve_headline(path: str | Path, final_shape_error: float, data_steps: int) -> Path:
    """The headline of one MBRL run: its final learning-curve value and its data size."""
    return write_json_atomic(path, {"final": _round(final_shape_error), "data_steps": int(data_steps)})
