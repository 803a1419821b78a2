"""Headline metrics: the few numbers a reader compares across DVC experiments.

The full statistics of an evaluation (``reports/metrics/<object>.json``) hold some sixty values
per object, which ``dvc metrics show`` and ``dvc exp show`` flatten into one unreadable line.
The headline keeps four per method, one small JSON file per method
(``reports/headline/<object>/<method>.json``), so that DVC prints one row per (object, method)
and four columns: a table that fits a terminal.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from pipeline.io.atomic import atomic_dir, write_json_atomic

HEADLINE_KEYS = {
    "final": "final_shape_error_mean",
    "steps": "steps_to_reference_mean",
    "t1_rate_pct": "t1_prediction_error_rate_pct_mean",
    "overcut_max_mm": "overcut_depth_max_mm",
}
"""Headline key -> the key of the full metrics it is taken from: the mean final shape error
(mm^2), the mean steps to the reference line, the t = 1 shape-prediction error rate (%) and the
deepest over-cut into the target (mm)."""


def _round(value: Any) -> Any:
    return (
        round(float(value), 4) if isinstance(value, (int, float)) and not isinstance(value, bool) else value
    )


def headline(metrics: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """Method -> its headline numbers (rounded to 4 decimals; null where the full metrics have none)."""
    return {
        method: {short: _round(stats.get(key)) for short, key in HEADLINE_KEYS.items()}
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
