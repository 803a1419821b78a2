"""The protective-stop model: the probability that a cut trips the robot's force limit.

The paper excludes steps the protective stop interrupted from the CSDM's training, so the GP
never sees the stop and extrapolates the smooth deviation past it; a planner that trusts it
pushes the deepest cut it can and is stopped, and once stopped the state barely changes and
the same plan repeats. This model learns the stop from the same data set, stopped steps
included: a logistic regression on the CSDM's standardised inputs (the grinding force, and
with it the stop, grows with the removal, so one monotone boundary is the right shape). The
planner prices a step by its expected outcome, ``P(stop)`` times the stopped outcome (the shape
as it was, plus a safety price) and ``1 - P`` times the cut (:mod:`pipeline.planning.rollout`);
the L2 regularisation keeps the boundary soft while few stops have been seen, which holds the
planner back from it until the data pin it down.

The fitted model is a handful of numbers (:meth:`StopModel.to_dict`), stored in the MLflow
model's metadata beside the CSDM's GP.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.special import expit
from sklearn.linear_model import LogisticRegression
from sklearn.preprocessing import StandardScaler

from pipeline.types import BoolArray, FloatArray

DEFAULT_C = 10.0
"""Inverse L2 strength of the logistic fit (params.yaml ``csdm.stop_c``). On data like the
simulator's (stop above V_geom = 3.06 mm), P(stop) = 1e-3 lies about 1.8 mm below the limit
with 15 samples and 0.2 mm below it with 400; c = 1 still keeps 0.6 mm at 400, and c = 1e4
trusts a boundary drawn from a handful of stops (0.3 mm at 15)."""


@dataclass(frozen=True)
class StopModel:
    """``P(stop | x) = sigmoid(coef . (x - mean) / scale + intercept)``, or a constant when
    the data held one class only (no stop seen: 0)."""

    inputs: tuple[str, ...]
    """Input column names, in order (the CSDM's)."""
    mean: FloatArray
    scale: FloatArray
    coef: FloatArray
    intercept: float
    constant: float | None = None
    """The probability everywhere when training saw one class only; else None."""

    @classmethod
    def fit(cls, x: FloatArray, stopped: BoolArray, inputs: Sequence[str], c: float) -> StopModel:
        """Fit on inputs ``(N, n_inputs)`` and stop flags ``(N,)`` with inverse L2 strength ``c``."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(stopped, dtype=bool).reshape(-1)
        if x.ndim != 2 or x.shape[1] != len(inputs) or len(y) != len(x):
            raise ValueError(f"stop model data must be (N, {len(inputs)}) and (N,), got {x.shape}, {y.shape}")
        if len(x) == 0 or not np.isfinite(x).all():
            raise ValueError("stop model training data are empty or hold NaN or infinite values")
        n = len(inputs)
        if y.all() or not y.any():
            return cls(tuple(inputs), np.zeros(n), np.ones(n), np.zeros(n), 0.0, float(y[0]))
        scaler = StandardScaler().fit(x)
        lr = LogisticRegression(C=c).fit(scaler.transform(x), y)
        return cls(
            tuple(inputs),
            np.asarray(scaler.mean_, dtype=np.float64),
            np.asarray(scaler.scale_, dtype=np.float64),
            np.asarray(lr.coef_[0], dtype=np.float64),
            float(lr.intercept_[0]),
        )

    def probability(self, x: FloatArray) -> FloatArray:
        """``P(stop)`` ``(K,)`` for raw inputs ``(K, n_inputs)``; NaN inputs give NaN."""
        x = np.atleast_2d(np.asarray(x, dtype=np.float64))
        if self.constant is not None:
            return np.where(np.isnan(x).any(axis=1), np.nan, self.constant)
        return np.asarray(expit((x - self.mean) / self.scale @ self.coef + self.intercept))

    def to_dict(self) -> dict[str, Any]:
        """Plain numbers and lists (JSON- and YAML-safe)."""
        return {
            "inputs": list(self.inputs),
            "mean": self.mean.tolist(),
            "scale": self.scale.tolist(),
            "coef": self.coef.tolist(),
            "intercept": self.intercept,
            "constant": self.constant,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> StopModel:
        constant = data.get("constant")
        return cls(
            tuple(data["inputs"]),
            np.asarray(data["mean"], dtype=np.float64),
            np.asarray(data["scale"], dtype=np.float64),
            np.asarray(data["coef"], dtype=np.float64),
            float(data["intercept"]),
            None if constant is None else float(constant),
        )
