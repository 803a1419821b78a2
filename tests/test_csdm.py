"""The CSDM: a GP that recovers a known smooth deviation law, its variance, its inputs, its
determinism for a seed, and its round trips through MLflow's model format and registry."""

from __future__ import annotations

import logging
import warnings

import mlflow
import numpy as np
import pytest
from sklearn.exceptions import ConvergenceWarning

from pipeline import tracking
from pipeline.models.csdm import CSDM, INPUT_COLUMNS, bounds_summary, make_gp, model_inputs
from pipeline.models.deviation import DeviationModel
from pipeline.models.stop import StopModel

INPUTS = ("V_geom", "roll")
N_TRAIN = 80


def law(v: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """The smooth deviation the GP must recover: 0.5 V (1 + 0.1 V) + 0.2 sin(roll / 20)."""
    return 0.5 * v * (1.0 + 0.1 * v) + 0.2 * np.sin(roll / 20.0)


def _samples(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.c_[rng.uniform(0.0, 4.0, n), rng.uniform(-25.0, 25.0, n)]


def _training_data(n: int = N_TRAIN, noise: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    data_rng = np.random.default_rng(100)
    x = _samples(data_rng, n)
    return x, law(x[:, 0], x[:, 1]) + data_rng.normal(0.0, noise, n)


STOP_V = 3.0
"""The training data's protective stops: V_geom above this."""


def _fit(seed: int = 1, n: int = N_TRAIN, n_restarts: int = 1) -> CSDM:
    x, y = _training_data(n)
    stop = StopModel.fit(x, x[:, 0] > STOP_V, INPUTS, c=10.0)
    return CSDM(INPUTS, n_restarts=n_restarts, stop=stop).fit(x, y, np.random.default_rng(seed))


@pytest.fixture(scope="module")
def fitted() -> CSDM:
    return _fit()


@pytest.fixture(scope="module")
def queries() -> np.ndarray:
    """Held-out inputs inside the training range (never seen in training)."""
    return _samples(np.random.default_rng(200), 40)


def test_gp_recovers_a_known_smooth_law(fitted, queries):
    """On held-out points inside the data's range the predictive mean is within 0.04 mm of the
    true law everywhere and 0.015 mm RMS (output range about 3 mm, noise 0.01 mm), and the
    truth lies within 4 predictive sigma."""
    mean, var = fitted.predict_x(queries)
    truth = law(queries[:, 0], queries[:, 1])
    err = np.abs(mean[:, 0] - truth)
    assert err.max() < 0.04
    assert np.sqrt(np.mean(err**2)) < 0.015
    assert (err <= 4.0 * np.sqrt(var[:, 0]) + 0.01).all()


def test_variance_grows_away_from_the_data(fitted):
    """The predictive variance far outside the training range (V = 20, roll = 200) is far larger
    than at the training inputs; it never exceeds the prior's, which it reaches very far out:
    (C + noise) std(y)^2 for the fitted ``C * RBF + White`` kernel on normalised outputs (a
    variance, not a standard deviation)."""
    x_train, y_train = _training_data()
    _, var_in = fitted.predict_x(x_train)
    _, var_far = fitted.predict_x(np.array([[20.0, 200.0], [-10.0, -150.0]]))
    assert var_far.min() > 100.0 * var_in.max()
    # Many length scales away (the fitted ones are long: the law is smooth), only the prior is left.
    _, var_prior = fitted.predict_x(np.array([[1e4, 1e5], [-1e4, -1e5]]))
    kernel = fitted.gps[0][-1].kernel_
    prior = (kernel.k1.k1.constant_value + kernel.k2.noise_level) * np.var(y_train)
    np.testing.assert_allclose(var_prior[:, 0], prior, rtol=1e-6)
    assert var_far.max() <= prior * (1 + 1e-9)


def test_predict_face_selects_inputs_from_features_and_actions(fitted, queries):
    """predict(features, actions) takes V_geom from the features and roll from the actions:
    equal to predict_x on those columns; other columns are ignored."""
    k = len(queries)
    rng = np.random.default_rng(3)
    features = np.c_[queries[:, 0], rng.uniform(0, 30, (k, 3))]
    actions = np.c_[queries[:, 1], rng.uniform(-25, 25, k), rng.uniform(10, 20, k)]
    mean, var = fitted.predict(features, actions)
    ref_mean, ref_var = fitted.predict_x(queries, noise=False)
    assert mean.shape == var.shape == (k,)
    np.testing.assert_array_equal(mean, ref_mean[:, 0])
    np.testing.assert_array_equal(var, ref_var[:, 0])
    assert isinstance(fitted, DeviationModel)


def test_planner_variance_is_the_latent_variance(fitted, queries):
    """The planner's variance (the DeviationModel face) is the paper's latent variance
    sigma^2(x*) = k(x*, x*) - k*^T (K + sigma_n^2 I)^-1 k* without the noise level, computed here
    by hand from the fitted kernel; the cut's spread (observation_variance) adds the noise."""
    gp = fitted.gps[0]
    scaler, reg = gp[0], gp[-1]
    kernel = reg.kernel_
    signal = kernel.k1  # C * RBF, the kernel of the latent function
    x_train = reg.X_train_
    xq = scaler.transform(queries)
    gram = kernel(x_train)  # K + sigma_n^2 I
    k_star = signal(xq, x_train)
    latent = signal.diag(xq) - np.einsum("ij,ji->i", k_star, np.linalg.solve(gram, k_star.T))
    latent *= reg._y_train_std**2
    features = np.c_[queries[:, 0], np.zeros((len(queries), 3))]
    actions = np.c_[queries[:, 1], np.zeros(len(queries)), np.zeros(len(queries))]
    _, var = fitted.predict(features, actions)
    np.testing.assert_allclose(var, np.maximum(latent, 0.0), rtol=1e-6, atol=1e-12)
    noise = kernel.k2.noise_level * reg._y_train_std**2
    np.testing.assert_allclose(fitted.observation_variance(features, actions), var + noise, rtol=1e-6)
    assert noise > 0.0


def test_model_inputs_selects_named_columns():
    """model_inputs picks [V_geom, w, h, d, roll, pitch, z] columns by name, in the given order."""
    features = np.array([[1.0, 2.0, 3.0, 4.0], [10.0, 20.0, 30.0, 40.0]])
    actions = np.array([[5.0, 6.0, 7.0], [50.0, 60.0, 70.0]])
    np.testing.assert_array_equal(model_inputs(features, actions, ["V_geom", "roll"]), [[1, 5], [10, 50]])
    np.testing.assert_array_equal(
        model_inputs(features, actions, ["roll", "d", "z", "w"]), [[5, 4, 7, 2], [50, 40, 70, 20]]
    )
    np.testing.assert_array_equal(
        model_inputs(features, actions, INPUT_COLUMNS), np.concatenate([features, actions], axis=1)
    )
    # A single step (1-D rows) becomes one row.
    np.testing.assert_array_equal(model_inputs(features[0], actions[0], ["h", "pitch"]), [[3.0, 6.0]])


@pytest.mark.parametrize("inputs", [[], ["V_geom", "volume"], ["speed"]])
def test_unknown_or_empty_inputs_are_rejected(inputs):
    """A CSDM's inputs must be a non-empty subset of INPUT_COLUMNS."""
    with pytest.raises(ValueError, match="CSDM inputs"):
        CSDM(inputs)


def test_invalid_training_data_is_rejected():
    """Wrong width, fewer than two samples and non-finite values raise; predict before fit too."""
    rng = np.random.default_rng(0)
    model = CSDM(INPUTS, n_restarts=0)
    x = _samples(rng, 10)
    y = law(x[:, 0], x[:, 1])
    with pytest.raises(ValueError, match=r"\(N, 2\)"):
        model.fit(np.c_[x, x[:, :1]], y, rng)
    with pytest.raises(ValueError, match="at least 2"):
        model.fit(x[:1], y[:1], rng)
    bad = x.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        model.fit(bad, y, rng)
    y_bad = y.copy()
    y_bad[0] = np.inf
    with pytest.raises(ValueError, match="NaN"):
        model.fit(x, y_bad, rng)
    with pytest.raises(RuntimeError, match="not fitted"):
        model.predict_x(x)
    assert not model.fitted


def test_same_seed_same_predictions(queries):
    """Two fits on the same data with generators of the same seed predict identically."""
    a = _fit(seed=5, n_restarts=2).predict_x(queries)
    b = _fit(seed=5, n_restarts=2).predict_x(queries)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])


def test_one_gp_per_output_and_variance_averaged():
    """With two output columns there are two GPs; predict returns the first mean and the
    variance averaged over both (the paper's 1/M sum sigma_j^2)."""
    rng = np.random.default_rng(4)
    x = _samples(rng, 30)
    y = np.c_[law(x[:, 0], x[:, 1]), np.cos(x[:, 1] / 10.0)]
    model = CSDM(INPUTS, n_restarts=0).fit(x, y, np.random.default_rng(0))
    assert len(model.gps) == 2
    q = _samples(rng, 5)
    mean_x, var_x = model.predict_x(q, noise=False)
    assert mean_x.shape == var_x.shape == (5, 2)
    feats = np.c_[q[:, 0], np.zeros((5, 3))]
    acts = np.c_[q[:, 1], np.zeros((5, 2))]
    mean, var = model.predict(feats, acts)
    np.testing.assert_array_equal(mean, mean_x[:, 0])
    np.testing.assert_allclose(var, var_x.mean(axis=1), rtol=1e-15)
    assert set(model.describe()) == {"kernel_0", "kernel_1"}


def test_a_fit_at_a_bound_logs_one_line_naming_the_input_and_warns_nothing(caplog):
    """Data that ignore roll drive roll's length scale to the upper bound (and the noise to its
    lower one, the data being noise-free): the fit logs one line naming them, no warning
    escapes, and the fitted kernel is the one a bare scikit-learn fit with the same seed finds."""
    rng = np.random.default_rng(7)
    x = _samples(rng, 40)
    y = 0.5 * x[:, 0] * (1.0 + 0.1 * x[:, 0])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with caplog.at_level(logging.WARNING, logger="pipeline.models.csdm"):
            model = CSDM(INPUTS, n_restarts=1).fit(x, y, np.random.default_rng(0))
    assert [str(w.message) for w in caught] == []
    lines = [r.getMessage() for r in caplog.records if r.name == "pipeline.models.csdm"]
    assert len(lines) == 1
    assert lines[0].startswith("CSDM fit, output 0 of 1, 40 samples: hyperparameters at a bound: ")
    assert "length scale of roll at its upper bound 1000" in lines[0]
    assert "noise level at its lower bound 1e-08" in lines[0]
    assert "length scale of V_geom" not in lines[0]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        bare = make_gp(2, 1, int(np.random.default_rng(0).integers(2**31 - 1))).fit(x, y)
    np.testing.assert_array_equal(model.gps[0][-1].kernel_.theta, bare[-1].kernel_.theta)


def test_bounds_summary_names_each_hyperparameter_and_counts_the_rest():
    upper = (
        "The optimal value found for dimension 1 of parameter k1__k2__length_scale is close to the "
        "specified upper bound 1000.0. Increasing the bound and calling fit again may find a better value."
    )
    lower = upper.replace("dimension 1", "dimension 0").replace("upper bound 1000.0", "lower bound 0.01")
    noise = upper.replace(
        "dimension 1 of parameter k1__k2__length_scale", "dimension 0 of parameter k2__noise_level"
    )
    lbfgs = "lbfgs failed to converge after 16 iteration(s) (status=2):\nABNORMAL: \n"
    assert bounds_summary([], INPUTS) == ""
    assert bounds_summary([upper, lower, upper, noise, lbfgs, lbfgs], INPUTS) == (
        "hyperparameters at a bound: length scale of roll at its upper bound 1000, length scale of "
        "V_geom at its lower bound 0.01, noise level at its upper bound 1000; 2 other convergence "
        "warning(s), the first: lbfgs failed to converge after 16 iteration(s) (status=2)"
    )


# -- MLflow round trips -------------------------------------------------------------------


@pytest.fixture
def mlflow_store(tmp_path, monkeypatch):
    """A temporary SQLite MLflow store; the global tracking URI is reset afterwards."""
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'mlflow.db'}")
    yield tmp_path
    mlflow.set_tracking_uri(None)


def _assert_same_predictions(loaded: CSDM, fitted: CSDM, queries: np.ndarray) -> None:
    """Same input names, mean and variance (to 1e-10) and stop probability (exactly)."""
    assert loaded.inputs == fitted.inputs
    mean, var = fitted.predict_x(queries)
    mean_l, var_l = loaded.predict_x(queries)
    np.testing.assert_allclose(mean_l, mean, rtol=0, atol=1e-10)
    np.testing.assert_allclose(var_l, var, rtol=0, atol=1e-10)
    feats = np.c_[queries[:, 0], np.zeros((len(queries), 3))]
    actions = np.c_[queries[:, 1], np.zeros((len(queries), 2))]
    p = fitted.stop_probability(feats, actions)
    assert p.min() < 0.01 and p.max() > 0.9  # the queries span the stop boundary
    np.testing.assert_array_equal(loaded.stop_probability(feats, actions), p)


def test_saved_and_loaded_csdm_predicts_the_same(fitted, queries, tmp_path):
    """save_csdm then load_csdm: same inputs, mean, variance and stop probability."""
    path = tracking.save_csdm(fitted, tmp_path / "csdm")
    loaded = tracking.load_csdm(path)
    _assert_same_predictions(loaded, fitted, queries)
    mean = fitted.predict_x(queries)[0]
    # Saving again over an existing model replaces it.
    tracking.save_csdm(_fit(seed=9, n=20), path)
    assert not np.allclose(tracking.load_csdm(path).predict_x(queries)[0], mean, atol=1e-10)


def test_registered_csdm_loads_back_by_name(fitted, queries, mlflow_store):
    """stage_run + log_csdm + register_csdm into a temporary SQLite store, then
    load_csdm("models:/csdm-T@<alias>"): same inputs, mean, variance and stop probability."""
    with tracking.stage_run("test", "csdm-roundtrip", {"csdm": {"inputs": list(INPUTS)}}):
        uri = tracking.log_csdm(fitted, "csdm")
    version = tracking.register_csdm(uri, "csdm-T", "seed0-alpha3p0")
    loaded = tracking.load_csdm("models:/csdm-T@seed0-alpha3p0")
    assert version == 1
    assert (mlflow_store / "mlflow.db").is_file()
    _assert_same_predictions(loaded, fitted, queries)
