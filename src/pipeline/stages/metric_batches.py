"""Logging a whole curve into MLflow in one request.

:func:`pipeline.tracking.log_curve` logs a curve one ``log_metric`` at a time, one SQLite
transaction each: about 0.55 s for a 31-step curve, measured, which the robot stages paid some
180 times in their own process while the workers sat idle. :func:`log_curve` here sends the same
metric (same name, values and steps, non-finite values skipped) as one ``log_batch``.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

MAX_BATCH = 1000
"""MLflow's limit of metrics per ``log_batch`` request."""


def log_curve(name: str, values: Any, start: int = 0) -> None:
    """Log ``values`` as metric ``name`` at steps ``start + i`` into the active MLflow run."""
    import mlflow
    from mlflow.entities import Metric

    run = mlflow.active_run()
    if run is None:
        raise RuntimeError("no active MLflow run to log into")
    stamp = int(time.time() * 1000)
    metrics = [
        Metric(name, float(v), stamp, start + i)
        for i, v in enumerate(np.asarray(values, dtype=np.float64))
        if np.isfinite(v)
    ]
    client = mlflow.MlflowClient()
    for lo in range(0, len(metrics), MAX_BATCH):
        client.log_batch(run.info.run_id, metrics=metrics[lo : lo + MAX_BATCH])
