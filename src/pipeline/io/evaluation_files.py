"""An evaluation's files: its curves CSV, its step table, its final shapes and its metrics."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from pipeline.io.atomic import atomic_path, write_json_atomic
from pipeline.io.clouds import write_cloud
from pipeline.types import Cloud


def write_outputs(
    metrics: dict[str, Any],
    curves: Any,
    table: Any,
    shapes: Mapping[str, Cloud],
    metrics_out: Path,
    curves_out: Path,
    runs_out: Path,
    shapes_dir: Path,
) -> None:
    """Curves CSV, runs parquet, a final cloud per method (``shapes``), then the metrics."""
    for method, cloud in shapes.items():
        write_cloud(shapes_dir / f"{method}.ply", cloud)
    with atomic_path(curves_out) as tmp:
        curves.to_csv(tmp, index=False)
    with atomic_path(runs_out) as tmp:
        table.to_parquet(tmp, index=False)
    write_json_atomic(metrics_out, metrics)
