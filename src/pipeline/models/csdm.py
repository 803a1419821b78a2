"""The Cutting-Surface-Deviation Model (paper, section III-A-2): GP regression of ``dz``.

One scikit-learn ``GaussianProcessRegressor`` per output dimension, each behind a
``StandardScaler`` (standardised inputs) with ``normalize_y``, kernel
``C * RBF(ARD length scales) + White`` (the paper's ARD squared exponential plus a noise
term). Its inputs are named columns chosen in params.yaml: ``[V_geom, roll]`` in simulation,
``[V_geom, w, h, d, roll, pitch]`` on the real robot (any of :data:`INPUT_COLUMNS`).

Beside the GP, a CSDM may hold a :class:`~pipeline.models.stop.StopModel` learned on the same
inputs, stopped steps included: the probability that a cut trips the protective stop, which
the GP (trained without those steps, as in the paper) cannot know.

A fit whose optimum puts a hyperparameter at its bound (typically the length scale of an input
the data say is irrelevant, at the upper end of :data:`LENGTH_SCALE_BOUNDS`) makes scikit-learn
raise a ``ConvergenceWarning`` per such hyperparameter (and one per optimiser start that did not
converge); :func:`fit_gp` gathers them and logs one line per fit instead, naming the input and
the bound. The fit itself, and so every number it gives, is untouched.
"""

from __future__ import annotations

import logging
import re
import warnings
from collections.abc import Sequence

import numpy as np
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel
from sklearn.pipeline import Pipeline, make_pipeline
from sklearn.preprocessing import StandardScaler

from pipeline.geometry.gcm import FEATURE_NAMES
from pipeline.models.stop import StopModel
from pipeline.types import FloatArray

ACTION_NAMES = ("roll", "pitch", "z")
INPUT_COLUMNS = FEATURE_NAMES + ACTION_NAMES
"""Every column a CSDM may take as input: the removal features and the action."""

LENGTH_SCALE_BOUNDS = (1e-2, 1e3)
"""ARD length scales in standardised units: from a hundredth of a standard deviation (sharper
would fit noise) to a thousand (the input is irrelevant)."""
NOISE_BOUNDS = (1e-8, 1.0)
"""White-noise level in normalised output units: up to the whole output variance."""

logger = logging.getLogger(__name__)

_AT_BOUND = re.compile(
    r"dimension (?P<dim>\d+) of parameter (?P<param>\w+) is close to the specified "
    r"(?P<side>lower|upper) bound (?P<bound>\S+?)\.(\s|$)"
)
"""sklearn's ``Kernel._check_bounds_params`` message for one hyperparameter at a bound."""
_HYPERPARAMETERS = {
    "k1__k1__constant_value": "signal variance",
    "k1__k2__length_scale": "length scale",
    "k2__noise_level": "noise level",
}
"""Names of :func:`make_gp`'s kernel hyperparameters, ``C * RBF + White``."""


def model_inputs(features: FloatArray, actions: FloatArray, inputs: Sequence[str]) -> FloatArray:
    """Select the CSDM's input columns.

    Parameters
    ----------
    features : (K, 4) float
        ``[V_geom, w, h, d]``.
    actions : (K, 3) float
        ``[roll, pitch, z]``.
    inputs : names from :data:`INPUT_COLUMNS`

    Returns
    -------
    x : (K, len(inputs)) float
    """
    table = np.concatenate([np.atleast_2d(features), np.atleast_2d(actions)], axis=1)
    return table[:, [INPUT_COLUMNS.index(name) for name in inputs]]


def make_gp(n_inputs: int, n_restarts: int, seed: int) -> Pipeline:
    """An unfitted standardise-then-GP pipeline for one output dimension."""
    kernel = ConstantKernel(1.0, (1e-3, 1e3)) * RBF(
        length_scale=np.ones(n_inputs), length_scale_bounds=LENGTH_SCALE_BOUNDS
    ) + WhiteKernel(1e-2, NOISE_BOUNDS)
    gp = GaussianProcessRegressor(
        kernel=kernel, normalize_y=True, n_restarts_optimizer=n_restarts, random_state=seed
    )
    return make_pipeline(StandardScaler(), gp)


def bounds_summary(messages: Sequence[str], inputs: Sequence[str]) -> str:
    """One line for a fit's ``ConvergenceWarning`` messages: which hyperparameter (for a length
    scale, which input) ended at which bound, then how many other convergence warnings came (an
    optimiser start that did not converge) and the first one's first line; ``""`` for no
    messages. ``inputs`` names the length scales' dimensions in order."""
    at_bound: dict[str, None] = {}  # ordered and without repeats
    other: list[str] = []
    for text in messages:
        match = _AT_BOUND.search(text)
        if match is None:
            other.append(text.splitlines()[0].rstrip(":") if text else text)
            continue
        name = _HYPERPARAMETERS.get(match["param"], match["param"])
        dim = int(match["dim"])
        if name == "length scale":
            name = f"length scale of {inputs[dim] if dim < len(inputs) else f'input {dim}'}"
        at_bound[f"{name} at its {match['side']} bound {float(match['bound']):g}"] = None
    parts = []
    if at_bound:
        parts.append("hyperparameters at a bound: " + ", ".join(at_bound))
    if other:
        parts.append(f"{len(other)} other convergence warning(s), the first: {other[0]}")
    return "; ".join(parts)


def fit_gp(gp: Pipeline, x: FloatArray, y: FloatArray, inputs: Sequence[str], label: str) -> Pipeline:
    """``gp.fit(x, y)`` (``x (N, n_inputs)``, ``y (N,)``) with its ``ConvergenceWarning`` s logged
    as one line (:func:`bounds_summary`, prefixed by ``label``) at WARNING level instead of one
    warning each; any other warning of the fit passes on as it was. Returns ``gp``, fitted."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ConvergenceWarning)
        gp.fit(x, y)
    for w in caught:
        if not issubclass(w.category, ConvergenceWarning):
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno, source=w.source)
    summary = bounds_summary(
        [str(w.message) for w in caught if issubclass(w.category, ConvergenceWarning)], inputs
    )
    if summary:
        logger.warning("%s: %s", label, summary)
    return gp


def observation_noise(gp: Pipeline) -> float:
    """The fitted white-noise variance of one output's GP in output units (mm^2): the
    ``WhiteKernel`` level times the output variance ``normalize_y`` divided out."""
    reg = gp[-1]
    level = 0.0
    stack = [reg.kernel_]
    while stack:
        k = stack.pop()
        if isinstance(k, WhiteKernel):
            level += float(k.noise_level)
        stack.extend(getattr(k, name) for name in ("k1", "k2") if hasattr(k, name))
    y_std = np.asarray(getattr(reg, "_y_train_std", 1.0), dtype=np.float64)
    return level * float(np.square(y_std).reshape(-1)[0])


class CSDM:
    """GP model of the cutting-surface deviation, ``dz = g(e, a)``.

    Parameters
    ----------
    inputs : names of the input columns (:data:`INPUT_COLUMNS`)
    n_restarts : restarts of the marginal-likelihood optimiser per fit
    stop : the protective-stop model on the same inputs (None: the CSDM knows of no stop)
    """

    def __init__(self, inputs: Sequence[str], n_restarts: int = 2, stop: StopModel | None = None) -> None:
        unknown = [name for name in inputs if name not in INPUT_COLUMNS]
        if unknown or not inputs:
            raise ValueError(f"CSDM inputs must be a non-empty subset of {INPUT_COLUMNS}, got {list(inputs)}")
        self.inputs = tuple(inputs)
        self.n_restarts = int(n_restarts)
        if stop is not None and stop.inputs != self.inputs:
            raise ValueError(f"the stop model's inputs {stop.inputs} differ from the CSDM's {self.inputs}")
        self.stop = stop
        self.gps: list[Pipeline] = []

    @classmethod
    def from_pipelines(
        cls, inputs: Sequence[str], pipelines: Sequence[Pipeline], stop: StopModel | None = None
    ) -> CSDM:
        """Wrap already fitted pipelines (one per output), e.g. loaded from MLflow."""
        model = cls(inputs, stop=stop)
        model.gps = list(pipelines)
        return model

    @property
    def fitted(self) -> bool:
        return bool(self.gps)

    def fit(self, x: FloatArray, y: FloatArray, rng: np.random.Generator) -> CSDM:
        """Fit one GP per output column.

        Parameters
        ----------
        x : (N, n_inputs) float
            Inputs in the order of ``self.inputs``.
        y : (N,) or (N, M) float
            Deviations, mm.
        rng : seeds the optimiser restarts.
        """
        x = np.asarray(x, dtype=np.float64)
        y2 = np.asarray(y, dtype=np.float64).reshape(len(x), -1)
        if x.ndim != 2 or x.shape[1] != len(self.inputs):
            raise ValueError(f"x must be (N, {len(self.inputs)}), got {x.shape}")
        if len(x) < 2:
            raise ValueError(f"a CSDM needs at least 2 samples, got {len(x)}")
        if not (np.isfinite(x).all() and np.isfinite(y2).all()):
            raise ValueError("CSDM training data hold NaN or infinite values")
        self.gps = []
        for m in range(y2.shape[1]):
            gp = make_gp(x.shape[1], self.n_restarts, int(rng.integers(2**31 - 1)))
            label = f"CSDM fit, output {m} of {y2.shape[1]}, {len(x)} samples"
            self.gps.append(fit_gp(gp, x, y2[:, m], self.inputs, label))
        return self

    def predict_x(self, x: FloatArray, *, noise: bool = True) -> tuple[FloatArray, FloatArray]:
        """Predictive mean and variance for raw inputs ``(K, n_inputs)``: ``(K, M)`` each.

        ``noise=True`` (default) gives the variance of an actual cut, the fitted white-noise
        level included: the spread ``grind plan`` reports. ``noise=False`` gives the GP's
        latent variance ``k(x*, x*) - k*^T (K + sigma_n^2 I)^-1 k*``, the paper's variance cost
        (eq. 6): what the model does not know, not the noise of the cell.
        """
        if not self.gps:
            raise RuntimeError("the CSDM is not fitted")
        means, variances = [], []
        for gp in self.gps:
            mean, std = gp.predict(np.asarray(x, dtype=np.float64), return_std=True)
            var = np.square(std)
            if not noise:
                var = np.maximum(var - observation_noise(gp), 0.0)
            means.append(mean)
            variances.append(var)
        return np.stack(means, axis=1), np.stack(variances, axis=1)

    def predict(self, features: FloatArray, actions: FloatArray) -> tuple[FloatArray, FloatArray]:
        """The :class:`~pipeline.models.deviation.DeviationModel` face: the planner's belief.

        Returns the mean ``dz`` (first output) ``(K,)`` and the latent variance averaged over
        the outputs ``(K,)`` (the paper's ``1/M sum_j sigma_j^2``, without the noise level).
        """
        mean, var = self.predict_x(model_inputs(features, actions, self.inputs), noise=False)
        return mean[:, 0], var.mean(axis=1)

    def observation_variance(self, features: FloatArray, actions: FloatArray) -> FloatArray:
        """Variance ``(K,)`` of an actual cut's ``dz`` (noise included), averaged over outputs."""
        return self.predict_x(model_inputs(features, actions, self.inputs))[1].mean(axis=1)

    def stop_probability(self, features: FloatArray, actions: FloatArray) -> FloatArray:
        """``P(protective stop)`` ``(K,)`` of the commanded planes (0 without a stop model)."""
        if self.stop is None:
            return np.zeros(np.atleast_2d(features).shape[0])
        return self.stop.probability(model_inputs(features, actions, self.inputs))

    def describe(self) -> dict[str, str]:
        """Fitted kernels, one per output, as text (for logs)."""
        return {f"kernel_{m}": str(gp[-1].kernel_) for m, gp in enumerate(self.gps)}
