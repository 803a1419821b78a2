"""A curve logged in one request holds what logging it step by step logs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pipeline import tracking


def test_one_batch_logs_the_curve_step_by_step_logging_logs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import mlflow

    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'mlflow.db'}")
    values = np.array([3.0, 2.5, np.nan, 1.25, np.inf, 0.5])

    def step_by_step(name: str, curve: np.ndarray, start: int) -> None:
        for i, value in enumerate(curve):
            tracking.log_step(name, float(value), start + i)

    histories = []
    for name, log in (("one-by-one", step_by_step), ("batch", tracking.log_curve)):
        with tracking.stage_run("test", name, {}) as run:
            log("shape_error", values, start=2)
        history = mlflow.MlflowClient().get_metric_history(run.info.run_id, "shape_error")
        histories.append(sorted((m.step, m.value) for m in history))
    assert histories[0] == histories[1] == [(2, 3.0), (3, 2.5), (5, 1.25), (7, 0.5)]


def test_a_curve_longer_than_one_request_is_logged_whole(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import mlflow

    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'mlflow.db'}")
    values = np.arange(tracking.MAX_BATCH + 7, dtype=np.float64)
    with tracking.stage_run("test", "long", {}) as run:
        tracking.log_curve("x", values)
    history = mlflow.MlflowClient().get_metric_history(run.info.run_id, "x")
    assert sorted((m.step, m.value) for m in history) == [(i, float(i)) for i in range(len(values))]


def test_curve_logging_needs_a_run() -> None:
    with pytest.raises(RuntimeError, match="no active MLflow run"):
        tracking.log_curve("x", [1.0])
