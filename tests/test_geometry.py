"""Tier 1: analytic geometry. Planes, the GCM (Psi_s, Psi_c, removal features), over-cut, Chamfer.

Every expected value here is computed by hand (or by a brute-force reference), never by
the function under test.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from pipeline.constants import PROJECTION_TOL_MM
from pipeline.geometry import (
    action_to_plane,
    chamfer,
    chamfer_bruteforce,
    cut_heights,
    nearest_sq_dists,
    overcuts,
    plane_frames,
    psi_c,
    psi_s,
    removal_features,
)

BOUNDS_LO = np.array([-25.0, -25.0, -5.0])
BOUNDS_HI = np.array([25.0, 25.0, 25.0])


def _rx(deg: float) -> np.ndarray:
    t = np.deg2rad(deg)
    c, s = np.cos(t), np.sin(t)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _ry(deg: float) -> np.ndarray:
    t = np.deg2rad(deg)
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _random_actions(rng: np.random.Generator, k: int) -> np.ndarray:
    return BOUNDS_LO + (BOUNDS_HI - BOUNDS_LO) * rng.random((k, 3))


def _grid_box(top: float = 20.0, half: float = 10.0) -> tuple[np.ndarray, np.ndarray]:
    """A 5 x 5 grid on the top face of ``[-half, half]^2 x [0, top]`` and 5 points per side at
    z = 0, 5, 10, 15, 17.5 on each of the four sides. Returns ``(top_face, sides)``."""
    g = np.linspace(-half, half, 5)
    xx, yy = np.meshgrid(g, g)
    top_face = np.c_[xx.ravel(), yy.ravel(), np.full(xx.size, top)]
    sides = []
    for z in (0.0, 5.0, 10.0, 15.0, 17.5):
        for s in (-half, half):
            sides.append(np.c_[np.full(5, s), g, np.full(5, z)])
            sides.append(np.c_[g, np.full(5, s), np.full(5, z)])
    return top_face, np.vstack(sides)


# -- planes -------------------------------------------------------------------------------


def test_frames_are_orthonormal_and_right_handed():
    """Every plane frame is a rotation: rows orthonormal, determinant +1, ``n`` a unit vector."""
    actions = _random_actions(np.random.default_rng(0), 50)
    frames = plane_frames(actions)
    assert frames.shape == (50, 3, 3)
    gram = np.einsum("kij,klj->kil", frames, frames)
    np.testing.assert_allclose(gram, np.broadcast_to(np.eye(3), gram.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(frames), 1.0, atol=1e-12)
    normals, offsets = action_to_plane(actions)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-12)
    np.testing.assert_array_equal(normals, frames[:, 2])
    np.testing.assert_array_equal(offsets, actions[:, 2])


@pytest.mark.parametrize(
    ("roll", "pitch"), [(0.0, 0.0), (25.0, 0.0), (0.0, -25.0), (17.0, 23.0), (-12.5, 8.0), (-25.0, -25.0)]
)
def test_frame_matches_explicit_rotation_matrices(roll, pitch):
    """The frame rows are the columns of ``Rx(roll) @ Ry(pitch)`` built from explicit matrices,
    so ``n = Rx(roll) Ry(pitch) [0, 0, 1]`` (SPEC.md, Units, frames, action)."""
    rot = _rx(roll) @ _ry(pitch)
    frame = plane_frames(np.array([roll, pitch, 3.0]))
    np.testing.assert_allclose(frame, rot.T, atol=1e-15)
    normal, offset = action_to_plane(np.array([roll, pitch, 3.0]))
    np.testing.assert_allclose(normal, rot @ np.array([0.0, 0.0, 1.0]), atol=1e-15)
    assert float(offset) == 3.0


def test_zero_action_gives_the_up_normal_and_identity_frame():
    """Zero roll and pitch: n = [0, 0, 1] exactly and the frame is the identity."""
    normal, offset = action_to_plane(np.zeros(3))
    np.testing.assert_array_equal(normal, [0.0, 0.0, 1.0])
    assert float(offset) == 0.0
    np.testing.assert_array_equal(plane_frames(np.zeros(3)), np.eye(3))


# -- the GCM on a box ---------------------------------------------------------------------


def test_flat_cut_of_a_box_removes_exactly_the_points_above():
    """A flat cut at z = 15 through a 20 mm box removes the top face and the side points at
    17.5 (not the ones at 15, which lie on the plane), projects them onto z = 15 without moving
    them sideways, and leaves every other point bit-identical."""
    top_face, sides = _grid_box()
    cloud = np.vstack([top_face, sides])
    action = np.array([0.0, 0.0, 15.0])
    expected_removed = cloud[:, 2] > 15.0
    assert expected_removed.sum() == 25 + 20  # top face + 4 sides x 5 points at 17.5

    np.testing.assert_array_equal(psi_c(cloud, action), expected_removed)
    np.testing.assert_array_equal(cut_heights(cloud, action), cloud[:, 2] - 15.0)
    after = psi_s(cloud, action)
    assert after.shape == cloud.shape
    np.testing.assert_array_equal(after[~expected_removed], cloud[~expected_removed])
    np.testing.assert_array_equal(after[expected_removed, :2], cloud[expected_removed, :2])
    assert np.abs(after[expected_removed, 2] - 15.0).max() <= PROJECTION_TOL_MM
    # Nothing is left on the removed side.
    assert (cut_heights(after, action) <= PROJECTION_TOL_MM).all()


def test_flat_cut_of_a_box_features():
    """V_geom is the mean height of the removed points above the plane,
    (25 x 5 + 20 x 2.5) / 45 mm; the bounding box is the 20 x 20 footprint and 5 mm deep."""
    cloud = np.vstack(_grid_box())
    v_geom, w, h, d = removal_features(cloud, np.array([0.0, 0.0, 15.0]))
    assert v_geom == pytest.approx((25 * 5.0 + 20 * 2.5) / 45, rel=1e-14)
    assert w == pytest.approx(20.0, rel=1e-14)
    assert h == pytest.approx(20.0, rel=1e-14)
    assert d == pytest.approx(5.0, rel=1e-14)


def test_cut_below_the_sides_grows_the_removal():
    """At z = 12.5 the side rows at 15 and 17.5 are removed too: V = (25 x 7.5 + 20 x 5 + 20 x
    2.5) / 65 and d = 7.5; the box footprint still bounds the removal."""
    cloud = np.vstack(_grid_box())
    v_geom, w, h, d = removal_features(cloud, np.array([0.0, 0.0, 12.5]))
    assert v_geom == pytest.approx((25 * 7.5 + 20 * 5.0 + 20 * 2.5) / 65, rel=1e-14)
    assert (w, h, d) == pytest.approx((20.0, 20.0, 7.5), rel=1e-14)


def test_tilted_plane_against_a_hand_computed_case():
    """roll = 0, pitch = 30, z = 6: n = [1/2, 0, sqrt(3)/2], e1 = [sqrt(3)/2, 0, -1/2],
    e2 = [0, 1, 0]. Heights, removal mask, projections and features computed by hand."""
    c, s = np.sqrt(3.0) / 2.0, 0.5
    pts = np.array(
        [
            [0.0, 0.0, 10.0],  # h = 10c - 6  ~ 2.660 (removed)
            [4.0, 0.0, 0.0],  # h = 2 - 6    = -4    (kept)
            [0.0, 3.0, 5.0],  # h = 5c - 6   ~ -1.67 (kept)
            [-2.0, 1.0, 8.0],  # h = 8c - 7  ~ -0.072 (kept)
            [4.0, -1.0, 8.0],  # h = 8c - 4  ~ 2.928 (removed)
            [2.0, 2.0, 10.0],  # h = 10c - 5 ~ 3.660 (removed)
        ]
    )
    action = np.array([0.0, 30.0, 6.0])
    n = np.array([s, 0.0, c])
    heights = np.array([10 * c - 6, -4.0, 5 * c - 6, 8 * c - 7, 8 * c - 4, 10 * c - 5])
    np.testing.assert_allclose(action_to_plane(action)[0], n, atol=1e-15)
    np.testing.assert_allclose(cut_heights(pts, action), heights, atol=1e-13)
    removed = np.array([True, False, False, False, True, True])
    np.testing.assert_array_equal(psi_c(pts, action), removed)

    after = psi_s(pts, action)
    expected = pts - np.maximum(heights, 0.0)[:, None] * n
    np.testing.assert_allclose(after, expected, atol=1e-13)
    np.testing.assert_array_equal(after[~removed], pts[~removed])
    assert np.abs(after[removed] @ n - 6.0).max() <= PROJECTION_TOL_MM

    # In-plane coordinates of the removed points: u = e1.p = c x - s z, v = y.
    u = np.array([-5.0, 4 * c - 4, 2 * c - 5])
    v = np.array([0.0, -1.0, 2.0])
    h_removed = heights[removed]
    expected_features = [h_removed.mean(), u.max() - u.min(), v.max() - v.min(), h_removed.max()]
    assert expected_features[1] == pytest.approx(4 * c + 1)
    np.testing.assert_allclose(removal_features(pts, action), expected_features, atol=1e-13)


def test_projection_lies_on_the_plane_for_random_tilted_cuts():
    """For random planes within the bounds, every moved point lies on its plane (within
    PROJECTION_TOL_MM), moved along the normal only, and cutting twice changes nothing more."""
    rng = np.random.default_rng(1)
    cloud = rng.uniform([-20, -20, 0], [20, 20, 20], (300, 3))
    actions = _random_actions(rng, 40)
    normals, offsets = action_to_plane(actions)
    after = psi_s(cloud, actions)
    removed = psi_c(cloud, actions)
    assert 0 < removed.sum() < removed.size
    dist = np.einsum("kdj,kj->kd", after, normals) - offsets[:, None]
    assert np.abs(dist[removed]).max() <= PROJECTION_TOL_MM
    move = after - cloud[None]
    cross = np.cross(move, normals[:, None, :])
    assert np.abs(cross).max() <= 1e-12
    np.testing.assert_allclose(psi_s(after, actions), after, rtol=0, atol=1e-12)


# -- batching -----------------------------------------------------------------------------


def test_batched_actions_on_one_cloud_equal_one_by_one():
    """(K, 3) actions on one (D, 3) cloud give the same heights, masks, shapes, features and
    over-cut flags as K separate calls."""
    rng = np.random.default_rng(2)
    cloud = rng.uniform([-20, -20, 0], [20, 20, 20], (200, 3))
    target = rng.uniform([-15, -15, 0], [15, 15, 12], (80, 3))
    actions = _random_actions(rng, 16)
    heights = cut_heights(cloud, actions)
    masks = psi_c(cloud, actions)
    shapes = psi_s(cloud, actions)
    feats = removal_features(cloud, actions)
    over = overcuts(target, actions)
    assert heights.shape == masks.shape == (16, 200)
    assert shapes.shape == (16, 200, 3)
    assert feats.shape == (16, 4)
    assert over.shape == (16,)
    assert 0 < over.sum() < 16  # both answers occur
    for k, a in enumerate(actions):
        np.testing.assert_allclose(heights[k], cut_heights(cloud, a), rtol=0, atol=1e-12)
        np.testing.assert_array_equal(masks[k], psi_c(cloud, a))
        np.testing.assert_allclose(shapes[k], psi_s(cloud, a), rtol=0, atol=1e-12)
        np.testing.assert_allclose(feats[k], removal_features(cloud, a), rtol=1e-12, atol=1e-12)
        assert over[k] == overcuts(target, a)


def test_batched_clouds_equal_per_candidate_calls():
    """(K, D, 3) clouds with (K, 3) actions: candidate k is cut by its own plane only."""
    rng = np.random.default_rng(3)
    clouds = rng.uniform([-20, -20, 0], [20, 20, 20], (8, 150, 3))
    actions = _random_actions(rng, 8)
    heights = cut_heights(clouds, actions)
    masks = psi_c(clouds, actions)
    shapes = psi_s(clouds, actions)
    feats = removal_features(clouds, actions)
    for k in range(8):
        np.testing.assert_allclose(heights[k], cut_heights(clouds[k], actions[k]), rtol=0, atol=1e-12)
        np.testing.assert_array_equal(masks[k], psi_c(clouds[k], actions[k]))
        np.testing.assert_allclose(shapes[k], psi_s(clouds[k], actions[k]), rtol=0, atol=1e-12)
        np.testing.assert_allclose(feats[k], removal_features(clouds[k], actions[k]), rtol=1e-12, atol=1e-12)


def test_batched_clouds_must_match_the_number_of_planes():
    """A (K, D, 3) batch with a different number of planes is an error, not a broadcast."""
    clouds = np.zeros((4, 10, 3))
    with pytest.raises(ValueError, match="clouds must be"):
        psi_s(clouds, np.zeros((3, 3)))
    with pytest.raises(ValueError, match="actions must be"):
        psi_s(clouds[0], np.zeros((3, 2)))


def test_nothing_removed_gives_zero_features_and_the_same_cloud():
    """A plane above every point removes nothing: all four features are exactly 0 and the
    shape is returned bit for bit; in a batch, only that candidate's row is zero."""
    cloud = np.vstack(_grid_box())
    above = np.array([0.0, 0.0, 20.0])  # the top face lies on the plane: not removed
    np.testing.assert_array_equal(removal_features(cloud, above), np.zeros(4))
    np.testing.assert_array_equal(psi_s(cloud, above), cloud)
    assert not psi_c(cloud, above).any()
    feats = removal_features(cloud, np.array([[10.0, -5.0, 40.0], [0.0, 0.0, 15.0]]))
    np.testing.assert_array_equal(feats[0], np.zeros(4))
    assert (feats[1] > 0).all()


# -- over-cut -----------------------------------------------------------------------------


def test_overcut_boundary_is_exact():
    """A target point exactly on the plane (z = 2.0, zero tilt: every product is exact) is not
    over-cut; the next float above is. Psi_c draws the same line."""
    plane = np.array([0.0, 0.0, 2.0])
    on = np.array([[1.5, -3.0, 2.0], [0.0, 0.0, 0.0]])
    just_above = on.copy()
    just_above[0, 2] = np.nextafter(2.0, np.inf)
    assert not overcuts(on, plane)
    assert overcuts(just_above, plane)
    assert not psi_c(on, plane).any()
    np.testing.assert_array_equal(psi_c(just_above, plane), [True, False])
    np.testing.assert_array_equal(psi_s(just_above, plane)[0], [1.5, -3.0, 2.0])
    # The same in a batch, with the plane one float lower.
    batch = np.array([plane, [0.0, 0.0, np.nextafter(2.0, -np.inf)]])
    np.testing.assert_array_equal(overcuts(on, batch), [False, True])


def test_overcut_of_a_tilted_plane_against_a_box_target():
    """A 15 mm box target is cut by a flat plane below 15 and not by one at or above; tilting
    the plane at z = 15 raises one corner above the plane: over-cut."""
    top_face, sides = _grid_box(top=15.0)
    target = np.vstack([top_face, sides[sides[:, 2] <= 15.0]])
    assert not overcuts(target, np.array([0.0, 0.0, 15.0]))
    assert overcuts(target, np.array([0.0, 0.0, 14.9]))
    assert overcuts(target, np.array([0.0, 10.0, 15.0]))
    # A tilted plane just above the target's highest corner: support = max_j n.t_j.
    n, _ = action_to_plane(np.array([5.0, 10.0, 0.0]))
    support = float((target @ n).max())
    assert not overcuts(target, np.array([5.0, 10.0, support + 1e-12]))
    assert overcuts(target, np.array([5.0, 10.0, support - 1e-9]))


# -- Chamfer ------------------------------------------------------------------------------


def test_chamfer_of_a_cloud_with_itself_is_zero():
    """d_CD(s, s) = 0 exactly."""
    cloud = np.random.default_rng(4).normal(size=(120, 3))
    assert float(chamfer(cloud, cloud)) == 0.0
    assert float(chamfer_bruteforce(cloud, cloud)) == 0.0


def test_chamfer_hand_computed_two_point_case():
    """{(0,0,0), (1,0,0)} against {(0,0,2)}: forward mean(4, 5) = 4.5, backward min(4, 5) = 4,
    so d_CD = 8.5 mm^2 (squared distances, mean over each cloud)."""
    a = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    b = np.array([[0.0, 0.0, 2.0]])
    assert float(chamfer(a, b)) == 8.5
    assert float(chamfer_bruteforce(a, b)) == 8.5
    assert float(chamfer(b, a)) == 8.5


def test_chamfer_is_symmetric_and_matches_bruteforce():
    """On random clouds of different sizes, chamfer(a, b) = chamfer(b, a) = brute force."""
    rng = np.random.default_rng(5)
    for d_a, d_b in ((50, 73), (200, 31), (1, 9)):
        a = rng.normal(size=(d_a, 3)) * 10
        b = rng.normal(size=(d_b, 3)) * 10 + 1.0
        ref = float(chamfer_bruteforce(a, b))
        assert float(chamfer(a, b)) == pytest.approx(ref, rel=1e-12)
        assert float(chamfer(b, a)) == pytest.approx(ref, rel=1e-12)
        assert float(chamfer_bruteforce(b, a)) == pytest.approx(ref, rel=1e-12)


def test_chamfer_batched_equals_one_by_one():
    """(K, D, 3) clouds against one target give the K single-cloud values."""
    rng = np.random.default_rng(6)
    clouds = rng.normal(size=(6, 40, 3))
    target = rng.normal(size=(55, 3))
    batch = chamfer(clouds, target)
    ref = chamfer_bruteforce(clouds, target)
    assert batch.shape == ref.shape == (6,)
    for k in range(6):
        assert batch[k] == pytest.approx(float(chamfer(clouds[k], target)), rel=1e-12)
        assert batch[k] == pytest.approx(float(chamfer_bruteforce(clouds[k], target)), rel=1e-12)
    np.testing.assert_allclose(batch, ref, rtol=1e-12)


def test_nearest_sq_dists_matches_bruteforce_and_accepts_a_tree():
    """Exact nearest squared distances, the same with points or a prebuilt k-d tree."""
    rng = np.random.default_rng(7)
    q, p = rng.normal(size=(30, 3)), rng.normal(size=(45, 3))
    ref = ((q[:, None] - p[None]) ** 2).sum(axis=2).min(axis=1)
    np.testing.assert_allclose(nearest_sq_dists(q, p), ref, rtol=1e-12)
    np.testing.assert_array_equal(nearest_sq_dists(q, cKDTree(p)), nearest_sq_dists(q, p))
