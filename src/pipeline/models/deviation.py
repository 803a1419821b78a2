"""Deviation models: what a planner believes the cut plane's deviation ``dz`` will be.

Every model has the same small face, ``predict(features, actions) -> (mean, variance)`` and
``stop_probability(features, actions)``, so the planner and the CSAM never know which one
they hold (mbrl-lib's small-face rule). The CSDM (:mod:`pipeline.models.csdm`) learns it;
:class:`ZeroDeviation` is the Geometric method's belief (the GCM alone); :class:`TrueDeviation`
is Proposed-GT's, the simulator's own noise-free model.
"""

from __future__ import annotations

from typing import NamedTuple, Protocol, runtime_checkable

import numpy as np

from pipeline.sim.resistance import ResistanceModel
from pipeline.types import FloatArray


@runtime_checkable
class DeviationModel(Protocol):
    """Predicts the cut plane's deviation from removal features and actions."""

    def predict(self, features: FloatArray, actions: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Predictive mean and variance of ``dz``.

        Parameters
        ----------
        features : (K, 4) float
            ``[V_geom, w, h, d]`` of the commanded planes (:func:`pipeline.geometry.removal_features`).
        actions : (K, 3) float
            Commanded ``[roll, pitch, z]``.

        Returns
        -------
        mean : (K,) float
            ``dz`` in mm.
        variance : (K,) float
            Mean predictive variance over the model's output dimensions, mm^2 (0 for a
            model that claims certainty).
        """
        ...

    def stop_probability(self, features: FloatArray, actions: FloatArray) -> FloatArray:
        """Probability ``(K,)`` that the commanded planes trip the protective stop (same inputs)."""
        ...


class ZeroDeviation:
    """The Geometric method's belief: the plane cut is the plane commanded."""

    def predict(self, features: FloatArray, actions: FloatArray) -> tuple[FloatArray, FloatArray]:
        k = np.asarray(features).shape[0]
        return np.zeros(k), np.zeros(k)

    def stop_probability(self, features: FloatArray, actions: FloatArray) -> FloatArray:
        """The GCM knows no forces, so no stop."""
        return np.zeros(np.asarray(features).shape[0])


class TrueDeviation:
    """Proposed-GT's belief: the simulator's true, noise-free deviation (protective stop included)."""

    def __init__(self, model: ResistanceModel) -> None:
        self.model = model

    def predict(self, features: FloatArray, actions: FloatArray) -> tuple[FloatArray, FloatArray]:
        mean = self.model.mean_deviation(features, actions)
        return np.asarray(mean, dtype=np.float64), np.zeros_like(mean, dtype=np.float64)

    def stop_probability(self, features: FloatArray, actions: FloatArray) -> FloatArray:
        """1 where the true force exceeds the limit, else 0."""
        return np.asarray(self.model.physics(features, actions).protective_stop, dtype=np.float64)


class DeviationPrediction(NamedTuple):
    """What a deviation model says of K commanded planes, each ``(K,)``."""

    mean: FloatArray
    """``dz``, mm."""
    variance: FloatArray
    """Predictive variance of ``dz``, mm^2."""
    stop: FloatArray
    """Probability of a protective stop."""


def predict_deviation(
    deviation: DeviationModel, features: FloatArray, actions: FloatArray
) -> DeviationPrediction:
    """The CSDM term of the CSAM: ``dz``, its variance and the stop probability, all 0 where
    nothing is removed.

    A plane that removes nothing touches nothing, so no force pushes it anywhere.
    """
    mean, var = deviation.predict(features, actions)
    stop = deviation.stop_probability(features, actions)
    contact = np.asarray(features)[:, 0] > 0.0
    return DeviationPrediction(
        np.where(contact, mean, 0.0), np.where(contact, var, 0.0), np.where(contact, stop, 0.0)
    )
