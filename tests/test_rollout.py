"""The fast MPC cost equals the brute-force reference, and the CSAM agrees with both."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.constants import COST_RTOL
from pipeline.geometry import chamfer_bruteforce
from pipeline.models.csam import CSAM
from pipeline.models.deviation import TrueDeviation, ZeroDeviation
from pipeline.planning.optimizers import uniform_sequences
from pipeline.planning.rollout import RolloutEvaluator
from pipeline.sim.resistance import ResistanceModel


def _box_surface(rng: np.random.Generator, n: int, top: float) -> np.ndarray:
    """Points on the surface of the box [-20, 20]^2 x [0, top], area-weighted."""
    faces = [(40.0 * 40.0, "z0"), (40.0 * 40.0, "z1")] + [(40.0 * top, s) for s in ("x0", "x1", "y0", "y1")]
    areas = np.array([a for a, _ in faces])
    which = rng.choice(len(faces), size=n, p=areas / areas.sum())
    u, v = rng.uniform(-20, 20, n), rng.uniform(0, 1, n)
    pts = np.empty((n, 3))
    for i, f in enumerate(which):
        tag = faces[f][1]
        if tag == "z0":
            pts[i] = (u[i], rng.uniform(-20, 20), 0.0)
        elif tag == "z1":
            pts[i] = (u[i], rng.uniform(-20, 20), top)
        elif tag[0] == "x":
            pts[i] = (-20.0 if tag == "x0" else 20.0, u[i], v[i] * top)
        else:
            pts[i] = (u[i], -20.0 if tag == "y0" else 20.0, v[i] * top)
    return pts


@pytest.fixture(scope="module")
def workpiece() -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(7)
    return _box_surface(rng, 400, 20.0), _box_surface(rng, 380, 15.0)


@pytest.mark.parametrize(
    "deviation", [ZeroDeviation(), TrueDeviation(ResistanceModel())], ids=["gcm", "true"]
)
def test_fast_cost_equals_bruteforce(workpiece, deviation):
    state, target = workpiece
    rng = np.random.default_rng(3)
    seq = uniform_sequences(np.array([-25.0, -25.0, 10.0]), np.array([25.0, 25.0, 30.0]), 40, 3, rng)
    ev = RolloutEvaluator(target, backend="fast")
    fast = ev.evaluate_fast(state, seq, deviation, eta=3.0)
    ref = ev.evaluate_reference(state, seq, deviation, eta=3.0)
    assert np.max(np.abs(fast.costs - ref.costs) / np.abs(ref.costs)) <= COST_RTOL
    np.testing.assert_allclose(fast.chamfer, ref.chamfer, rtol=1e-12)
    np.testing.assert_array_equal(fast.overcut, ref.overcut)
    np.testing.assert_allclose(fast.features, ref.features, rtol=1e-12, atol=1e-12)
    # Some candidates over-cut and some do not, so both branches of the cost are exercised.
    assert 0 < fast.overcut.sum() < fast.overcut.size


def test_rollout_matches_csam_and_bruteforce_chamfer(workpiece):
    state, target = workpiece
    rng = np.random.default_rng(4)
    seq = uniform_sequences(np.array([-25.0, -25.0, 12.0]), np.array([25.0, 25.0, 22.0]), 6, 2, rng)
    deviation = TrueDeviation(ResistanceModel())
    fast = RolloutEvaluator(target).evaluate_fast(state, seq, deviation, eta=0.0)
    pred = CSAM(deviation).predict_sequences(state, seq)
    for k in range(seq.shape[0]):
        for tau in range(seq.shape[1]):
            assert fast.chamfer[k, tau] == pytest.approx(
                chamfer_bruteforce(pred.states[k, tau], target), rel=1e-12
            )
    np.testing.assert_allclose(fast.deviation, pred.deviation)


def test_points_outside_the_grid_are_still_exact(workpiece):
    """Projections of tilted cuts can leave the grid's box: clamped cells must stay exact."""
    state, target = workpiece
    far = state.copy()
    far[:5] += np.array([60.0, -45.0, 30.0])  # well outside the target's box
    rng = np.random.default_rng(5)
    seq = uniform_sequences(np.array([-25.0, -25.0, 5.0]), np.array([25.0, 25.0, 40.0]), 20, 2, rng)
    ev = RolloutEvaluator(target)
    fast = ev.evaluate_fast(far, seq, ZeroDeviation(), eta=0.0)
    ref = ev.evaluate_reference(far, seq, ZeroDeviation(), eta=0.0)
    np.testing.assert_allclose(fast.chamfer, ref.chamfer, rtol=1e-12)
