"""The compiled kernels are exact: every nearest neighbour equals the brute force's, and the
fast rollout equals the torch reference on adversarial clouds (tier 1: analytic geometry)."""

from __future__ import annotations

import numba as nb
import numpy as np
import pytest
from scipy.spatial import cKDTree

from pipeline.geometry import kernels
from pipeline.geometry.kernels.lists import _f32_below
from pipeline.geometry.kernels.primitives import claim_chunk
from pipeline.models.deviation import TrueDeviation, ZeroDeviation
from pipeline.planning import rollout
from pipeline.planning.optimizers import uniform_sequences
from pipeline.planning.rollout import RolloutEvaluator
from pipeline.sim.resistance import ResistanceModel


def _brute_nearest(queries: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Squared distance to the nearest point, from every pair, computed as the kernels do."""
    diff = points[None, :, :] - queries[:, None, :]
    return (diff[..., 0] * diff[..., 0] + diff[..., 1] * diff[..., 1] + diff[..., 2] * diff[..., 2]).min(
        axis=1
    )


def _grid(points: np.ndarray, h: float, margin: float = 0.0) -> tuple[np.ndarray, np.ndarray, float]:
    lo = points.min(axis=0) - margin
    dims = np.maximum(np.ceil((points.max(axis=0) + margin - lo) / h).astype(np.int64), 1)
    return lo, dims, h


def _index(target: np.ndarray, ring_h: float, list_h: float, cap: int = 64) -> kernels.TargetIndex:
    lo, hi = target.min(axis=0), target.max(axis=0)
    box = (lo - 2.0, hi + 2.0)
    return kernels.build_target_index(target, box, ring_h, box, list_h, 3.0, cap)


def _adversarial_points(rng: np.random.Generator) -> np.ndarray:
    """A cloud with duplicates, points on cell faces and a far outlier."""
    pts = rng.uniform(-5.0, 5.0, (300, 3))
    pts[:40] = pts[40:80]  # exact duplicates
    pts[80:120] = np.round(pts[80:120])  # on the faces of unit cells
    pts[120] = (40.0, -30.0, 25.0)  # far away
    return pts


# -- ring search and grids ---------------------------------------------------------------------


@pytest.mark.parametrize("h", [0.37, 1.0, 3.0, 50.0])
def test_ring_search_equals_kdtree(h):
    rng = np.random.default_rng(0)
    pts = _adversarial_points(rng)
    origin, dims, _ = _grid(pts[:120], h)  # the outlier lies outside the grid: clamped
    start, order = kernels.build_grid(pts, origin, h, dims)
    queries = np.concatenate(
        [
            rng.uniform(-8.0, 8.0, (200, 3)),
            pts[:50],
            np.round(rng.uniform(-5, 5, (50, 3))),
            [[1e3, -1e3, 0.0]],
        ]
    )
    d, i = kernels.nearest_all(queries, pts, order, start, origin, h, dims, kernels.tolerance(1e3))
    ref, _ = cKDTree(pts).query(queries)
    np.testing.assert_array_equal(d, _brute_nearest(queries, pts))
    np.testing.assert_allclose(np.sqrt(d), ref, rtol=1e-12, atol=1e-12)
    # The returned index is a nearest point, its distance the one returned.
    np.testing.assert_array_equal(((pts[i] - queries) ** 2).sum(axis=1), d)


def test_grid_holds_every_point_once_in_ascending_order():
    rng = np.random.default_rng(1)
    pts = _adversarial_points(rng)
    origin, dims, h = _grid(pts[:100], 1.3)
    start, order = kernels.build_grid(pts, origin, h, dims)
    assert start[0] == 0 and start[-1] == len(pts) and np.all(np.diff(start) >= 0)
    np.testing.assert_array_equal(np.sort(order), np.arange(len(pts)))
    for g in range(len(start) - 1):
        cell = order[start[g] : start[g + 1]]
        assert np.all(np.diff(cell) > 0)


def test_ring_search_single_point_and_guess():
    pt = np.array([[0.5, -2.0, 3.0]])
    origin, dims, h = np.zeros(3), np.array([4, 4, 4]), 1.0
    start, order = kernels.build_grid(pt, origin, h, dims)
    for q, guess in [((0.0, 0.0, 0.0), -1), ((100.0, 100.0, -100.0), -1), ((0.5, -2.0, 3.0), 0)]:
        d, i = kernels.nearest(*q, pt, order, start, origin, h, dims, guess, 1e-9)
        assert i == 0 and d == pytest.approx(float(((pt[0] - np.array(q)) ** 2).sum()), rel=1e-15)


def test_lifted_search_equals_brute_force_below_a_plane():
    """Points at or below a plane, queries above it: the search around the foot, lifted by
    the squared height, finds the same nearest point as the brute force."""
    rng = np.random.default_rng(2)
    n = np.array([0.2, -0.3, 1.0])
    n /= np.linalg.norm(n)
    z = 1.0
    pts = rng.uniform(-6.0, 6.0, (800, 3))
    pts -= np.maximum(pts @ n - z, 0.0)[:, None] * n  # projected onto the plane: on or below it
    origin, dims, h = _grid(pts, 1.5)
    start, order = kernels.build_grid(pts, origin, h, dims)
    tol = kernels.tolerance(10.0)
    for t in rng.uniform(-6.0, 6.0, (300, 3)):
        s = t @ n - z
        if s <= 2 * tol:
            continue
        c = t - s * n
        d, _ = kernels.nearest_lifted(*t, *c, (s - 2 * tol) ** 2, pts, order, start, origin, h, dims, -1, tol)
        assert d == _brute_nearest(t[None], pts)[0]


# -- certified candidate lists ----------------------------------------------------------------


@pytest.mark.parametrize(("list_h", "cap"), [(0.5, 64), (1.7, 64), (1.7, 4)])
def test_certified_lists_give_the_exact_nearest_target(list_h, cap):
    rng = np.random.default_rng(3)
    target = _adversarial_points(rng)[:120]  # duplicates and points on cell faces, no outlier
    tg = _index(target, 2.0, list_h, cap)
    lo, hi = target.min(axis=0), target.max(axis=0)
    queries = np.concatenate(
        [
            rng.uniform(lo - 3.0, hi + 3.0, (1500, 3)),  # inside and outside the lists' grid
            tg.list_origin + list_h * rng.integers(0, 8, (200, 3)),  # exactly on cell corners
            target + rng.normal(0.0, 1e-9, target.shape),  # next to the target points
            [[1e4, 0.0, 0.0]],  # far away
        ]
    )
    d, i = kernels.nearest_target_all(queries, tg, kernels.tolerance(1e4))
    np.testing.assert_array_equal(d, _brute_nearest(queries, tg.points))
    np.testing.assert_array_equal(((tg.points[i] - queries) ** 2).sum(axis=1), d)


def test_list_bounds_are_below_every_distance_from_the_cell():
    rng = np.random.default_rng(4)
    target = rng.uniform(-4.0, 4.0, (200, 3))
    tg = _index(target, 2.0, 1.1)
    ny, nz = tg.list_dims[1], tg.list_dims[2]
    for g in rng.choice(len(tg.list_start) - 1, 60, replace=False):
        a, b = tg.list_start[g], tg.list_start[g + 1]
        if a == b:
            continue
        cell = np.array([g // (ny * nz), (g // nz) % ny, g % nz])
        q = tg.list_origin + (cell + rng.uniform(0.0, 1.0, (50, 3))) * tg.list_h
        d = ((tg.points[tg.list_index[a:b]][None] - q[:, None]) ** 2).sum(axis=-1)
        assert np.all(tg.list_bound[a:b][None].astype(np.float64) < d)
        assert np.all(np.diff(tg.list_bound[a:b]) >= 0)
        # Certified: each query's nearest target point is in its cell's list.
        assert np.all(d.min(axis=1) == _brute_nearest(q, tg.points))


def test_float32_bounds_round_down():
    xs = np.concatenate(
        [[0.0, 1e-40, 1e-30, 1.0, 1e38, 1e300], np.random.default_rng(5).exponential(3.0, 10000)]
    )
    for x in xs:
        assert float(_f32_below(x)) <= x


@nb.njit
def _claims(n):
    counter = np.zeros(1, dtype=np.int64)
    out = np.empty(n, dtype=np.int64)
    for i in range(n):
        out[i] = claim_chunk(counter)
    return out, counter[0]


def test_claim_counts_up():
    out, final = _claims(5)
    np.testing.assert_array_equal(out, np.arange(5))
    assert final == 5


# -- the rollout --------------------------------------------------------------------------------


def _dome(rng: np.random.Generator, n: int, radius: float, base: float) -> np.ndarray:
    """Points on a spherical cap of the given radius over z = base, plus its flat base."""
    u = rng.uniform(0.0, 1.0, n)
    phi = rng.uniform(0.0, 2.0 * np.pi, n)
    cos_t = 1.0 - 0.6 * u  # polar angle up to about 66 degrees
    sin_t = np.sqrt(1.0 - cos_t**2)
    pts = np.stack(
        [radius * sin_t * np.cos(phi), radius * sin_t * np.sin(phi), base + radius * (cos_t - 0.4)], 1
    )
    flat = rng.uniform(-0.9 * radius, 0.9 * radius, (n // 4, 2))
    return np.concatenate([pts, np.column_stack([flat, np.full(n // 4, base)])])


@pytest.fixture(scope="module")
def dome() -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(11)
    state = _dome(rng, 360, 20.0, 0.0)
    state[:20] = state[20:40]  # duplicated points
    return state, _dome(rng, 320, 18.0, 0.0)


def _assert_exact(fast, ref):
    np.testing.assert_allclose(fast.chamfer, ref.chamfer, rtol=1e-12)
    np.testing.assert_array_equal(fast.overcut, ref.overcut)
    np.testing.assert_allclose(fast.features, ref.features, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(fast.costs, ref.costs, rtol=1e-12)


@pytest.mark.parametrize(
    "deviation", [ZeroDeviation(), TrueDeviation(ResistanceModel())], ids=["gcm", "true"]
)
def test_rollout_is_exact_on_a_dome_with_near_tangent_planes(dome, deviation):
    """Planes that graze the dome's top remove a few points; the rest cut through it, some
    deep enough to over-cut the target, so every branch of the backward term runs."""
    state, target = dome
    rng = np.random.default_rng(12)
    top = state[:, 2].max()
    grazing = uniform_sequences(
        np.array([-3.0, -3.0, top - 0.3]), np.array([3.0, 3.0, top + 0.05]), 24, 3, rng
    )
    deep = uniform_sequences(np.array([-25.0, -25.0, top - 9.0]), np.array([25.0, 25.0, top]), 24, 3, rng)
    seq = np.concatenate([grazing, deep])
    seq[0, 0] = (0.0, 0.0, top)  # exactly through the highest point: nothing is cut
    seq[1, 0] = (0.0, 0.0, np.sort(state[:, 2])[-5])  # exactly through a point: 4 are cut
    ev = RolloutEvaluator(target, backend="fast")
    fast = ev.evaluate_fast(state, seq, deviation, eta=3.0)
    ref = ev.evaluate_reference(state, seq, deviation, eta=3.0)
    _assert_exact(fast, ref)
    assert 0 < fast.overcut.sum() < fast.overcut.size


def test_rollout_does_not_depend_on_threads_or_earlier_calls(dome):
    state, target = dome
    rng = np.random.default_rng(13)
    top = state[:, 2].max()
    seq = uniform_sequences(np.array([-20.0, -20.0, top - 8.0]), np.array([20.0, 20.0, top]), 37, 2, rng)
    dev = TrueDeviation(ResistanceModel())
    ev = RolloutEvaluator(target, backend="fast")
    first = ev.evaluate_fast(state, seq, dev, eta=1.0)
    ev.evaluate_fast(state[::-1] * 0.9, seq[:5], dev, eta=1.0)  # another state and K in between
    threads = nb.get_num_threads()
    try:
        nb.set_num_threads(1)
        again = ev.evaluate_fast(state, seq, dev, eta=1.0)
    finally:
        nb.set_num_threads(threads)
    fresh = RolloutEvaluator(target, backend="fast").evaluate_fast(state, seq, dev, eta=1.0)
    for other in (again, fresh):
        np.testing.assert_array_equal(first.chamfer, other.chamfer)
        np.testing.assert_array_equal(first.features, other.features)
        np.testing.assert_array_equal(first.overcut, other.overcut)


def test_rollout_is_exact_when_the_state_leaves_the_indexed_box(dome, monkeypatch):
    """A state beyond the box the target was indexed for triggers a new index; a coarse capped
    grid (many ring-search fall-backs, lists that overflow) stays exact."""
    state, target = dome
    rng = np.random.default_rng(14)
    seq = uniform_sequences(np.array([-25.0, -25.0, 0.0]), np.array([25.0, 25.0, 12.0]), 20, 2, rng)
    ev = RolloutEvaluator(target, backend="fast")
    ev.evaluate_fast(state * 0.5, seq[:2], ZeroDeviation(), eta=0.0)
    moved = state + np.array([15.0, 0.0, 3.0])
    monkeypatch.setattr(rollout, "LIST_CAP", 6)
    monkeypatch.setattr(rollout, "MAX_RING_CELLS", 27)
    fast = ev.evaluate_fast(moved, seq, ZeroDeviation(), eta=0.0)
    ref = ev.evaluate_reference(moved, seq, ZeroDeviation(), eta=0.0)
    _assert_exact(fast, ref)


def test_rollout_of_one_candidate_and_one_step_matches(dome):
    state, target = dome
    seq = np.array([[[4.0, -7.0, 6.0]]])
    ev = RolloutEvaluator(target, backend="fast")
    _assert_exact(
        ev.evaluate_fast(state, seq, ZeroDeviation(), eta=0.0),
        ev.evaluate_reference(state, seq, ZeroDeviation(), 0.0),
    )
