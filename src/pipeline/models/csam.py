"""The Cutting-Surface-Aware Model (paper, eq. 3): GCM plus CSDM.

``s_{t+1} = Psi_s(s_t, a_t + g(h(Psi_c(s_t, a_t)), a_t))``, where the deviation moves the plane
along its normal only (``z + dz``). This is the readable, general face: it returns every
predicted state. The planner uses :class:`pipeline.planning.rollout.RolloutEvaluator`,
which computes the same rollouts' costs without keeping the clouds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.geometry import psi_s, removal_features
from pipeline.models.deviation import DeviationModel, DeviationPrediction, predict_deviation
from pipeline.types import ActionSequences, Cloud, FloatArray


@dataclass(frozen=True)
class CSAMPrediction:
    """Predictions along the horizon for K action sequences."""

    states: FloatArray
    """``(K, H, D, 3)`` predicted clouds after each step."""
    features: FloatArray
    """``(K, H, 4)`` removal features of the commanded planes."""
    deviation: FloatArray
    """``(K, H)`` predicted ``dz``, mm."""
    variance: FloatArray
    """``(K, H)`` predictive variance of ``dz``, mm^2."""
    stop: FloatArray
    """``(K, H)`` probability that the step trips the protective stop."""


class CSAM:
    """Shape transition model built from a deviation model (CSDM or a stand-in)."""

    def __init__(self, deviation: DeviationModel) -> None:
        self.deviation = deviation

    def step(self, states: Cloud, actions: FloatArray) -> tuple[FloatArray, FloatArray, DeviationPrediction]:
        """One transition for K planes.

        Parameters
        ----------
        states : (D, 3) or (K, D, 3) float
        actions : (K, 3) float, commanded

        Returns
        -------
        next_states : (K, D, 3); features : (K, 4); the deviation model's prediction, (K,) each
        """
        a = np.atleast_2d(np.asarray(actions, dtype=np.float64))
        feats = np.atleast_2d(removal_features(states, a))
        pred = predict_deviation(self.deviation, feats, a)
        cut = a.copy()
        cut[:, 2] += pred.mean
        return np.asarray(psi_s(states, cut)), feats, pred

    def predict_sequences(self, state: Cloud, sequences: ActionSequences) -> CSAMPrediction:
        """Roll ``(K, H, 3)`` action sequences from one ``(D, 3)`` state."""
        seq = np.asarray(sequences, dtype=np.float64)
        horizon = seq.shape[1]
        current: FloatArray = np.asarray(state, dtype=np.float64)
        states, feats, preds = [], [], []
        for tau in range(horizon):
            current, f, pred = self.step(current, seq[:, tau])
            states.append(current)
            feats.append(f)
            preds.append(pred)
        return CSAMPrediction(
            states=np.stack(states, axis=1),
            features=np.stack(feats, axis=1),
            deviation=np.stack([p.mean for p in preds], axis=1),
            variance=np.stack([p.variance for p in preds], axis=1),
            stop=np.stack([p.stop for p in preds], axis=1),
        )
