"""The 3D sensor: about 10K hits on Object A, hits on the surface, depth noise along the rays,
the per-scan pose error and its inverse, occlusion, and the same scan for the same seed."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from pipeline.objects import cad
from pipeline.sim.scanner import (
    ScannerModel,
    random_pose_error,
    ray_directions,
    scan_mesh,
    visible_cloud,
)

EXACT = ScannerModel(depth_noise_mm=0.0, pose_error_deg=0.0, pose_error_mm=0.0)
FLOAT32_MM = 1e-3  # Open3D casts in float32: at 120 mm one ulp is 8e-6 mm; 1e-3 leaves a wide margin


@pytest.fixture(scope="module")
def object_a() -> trimesh.Trimesh:
    return cad.build_object("A").initial


def box() -> trimesh.Trimesh:
    """The convex solid ``[-10, 10]^2 x [0, 10]``."""
    return trimesh.creation.box(extents=(20.0, 20.0, 10.0)).apply_translation((0.0, 0.0, 5.0))


def convex_surface_distance(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """Signed distance of points to a convex mesh's surface: the largest height above a face plane."""
    heights = points @ mesh.face_normals.T - np.einsum("fj,fj->f", mesh.face_normals, mesh.triangles[:, 0])
    return heights.max(axis=1)


def test_about_ten_thousand_hits_on_object_a(object_a):
    scan = scan_mesh(object_a, ScannerModel(), np.random.default_rng(0))
    assert 9_000 <= len(scan.points) <= 12_000


def test_scan_is_organised_with_nan_where_rays_miss(object_a):
    s = ScannerModel()
    scan = scan_mesh(object_a, s, np.random.default_rng(0))
    assert scan.points_organised.shape == (s.height_px, s.width_px, 3)
    np.testing.assert_array_equal(np.isnan(scan.points_organised).any(axis=-1), ~scan.valid)
    np.testing.assert_array_equal(scan.points, scan.points_organised[scan.valid])
    assert 0 < scan.valid.sum() < scan.valid.size
    assert not scan.valid[0].any() and not scan.valid[:, 0].any()  # the part is framed, not cropped


def test_rays_are_unit_and_the_centre_ray_looks_at_the_target():
    s = ScannerModel(width_px=161, height_px=121)
    d = ray_directions(s)
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), 1.0, atol=1e-12)
    axis = np.subtract(s.look_at_mm, s.position_mm)
    np.testing.assert_allclose(d[60, 80], axis / np.linalg.norm(axis), atol=1e-12)
    assert d[0, 80, 2] > d[-1, 80, 2]  # row 0 is the top of the image


def test_noise_free_hits_lie_on_the_surface():
    mesh = box()
    scan = scan_mesh(mesh, EXACT, np.random.default_rng(0))
    assert len(scan.points) > 1_000
    assert np.abs(convex_surface_distance(mesh, scan.points)).max() < FLOAT32_MM
    np.testing.assert_array_equal(scan.pose_error, np.eye(4))


def test_depth_noise_is_along_the_rays_with_its_std():
    mesh = box()
    exact = scan_mesh(mesh, EXACT, np.random.default_rng(0))
    noisy_model = ScannerModel(depth_noise_mm=0.03, pose_error_deg=0.0, pose_error_mm=0.0)
    noisy = scan_mesh(mesh, noisy_model, np.random.default_rng(0))
    np.testing.assert_array_equal(noisy.valid, exact.valid)
    diff = noisy.points - exact.points
    rays = ray_directions(noisy_model)[exact.valid]
    np.testing.assert_allclose(np.cross(diff, rays), 0.0, atol=1e-9)
    assert np.std(np.einsum("ij,ij->i", diff, rays)) == pytest.approx(0.03, rel=0.1)


@pytest.mark.parametrize("seed", range(20))
def test_pose_error_is_rigid_and_within_its_bounds(seed):
    s = ScannerModel()
    t = random_pose_error(s, np.random.default_rng(seed))
    r = t[:3, :3]
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0)
    angle = np.rad2deg(np.arccos(np.clip((np.trace(r) - 1) / 2, -1.0, 1.0)))
    assert angle <= s.pose_error_deg + 1e-9
    assert np.linalg.norm(t[:3, 3]) <= s.pose_error_mm + 1e-12
    np.testing.assert_array_equal(t[3], [0.0, 0.0, 0.0, 1.0])


def test_pose_errors_use_their_range():
    s = ScannerModel()
    poses = [random_pose_error(s, np.random.default_rng(seed)) for seed in range(50)]
    angles = [np.rad2deg(np.arccos(np.clip((np.trace(p[:3, :3]) - 1) / 2, -1, 1))) for p in poses]
    assert max(angles) > 0.8 * s.pose_error_deg
    assert max(np.linalg.norm(p[:3, 3]) for p in poses) > 0.8 * s.pose_error_mm


def test_inverse_pose_error_recovers_the_noise_free_scan(object_a):
    exact = scan_mesh(object_a, EXACT, np.random.default_rng(0))
    posed = scan_mesh(object_a, ScannerModel(depth_noise_mm=0.0), np.random.default_rng(5))
    assert not np.allclose(posed.pose_error, np.eye(4))
    inv = np.linalg.inv(posed.pose_error)
    recovered = posed.points @ inv[:3, :3].T + inv[:3, 3]
    assert np.abs(posed.points - exact.points).max() > 0.05  # the pose error moved the scan
    np.testing.assert_allclose(recovered, exact.points, atol=1e-9)


def test_occluded_faces_are_absent(object_a):
    """The sensor sits at y = -70, z = 110: the base's back face (y = +20) and its bottom are hidden,
    its front face (y = -20) is seen."""
    p = scan_mesh(object_a, EXACT, np.random.default_rng(0)).points
    assert not ((p[:, 1] > 19.0) & (p[:, 2] < 11.0)).any()
    assert not (p[:, 2] < 0.01).any()
    assert ((p[:, 1] < -19.9) & (p[:, 2] < 11.0)).sum() > 100
    top = (p[:, 2] > 23.5 - FLOAT32_MM).sum()
    assert top > 0.25 * len(p)  # the material's flat top faces the sensor


def test_same_seed_same_scan(object_a):
    one = scan_mesh(object_a, ScannerModel(), np.random.default_rng(7))
    two = scan_mesh(object_a, ScannerModel(), np.random.default_rng(7))
    other = scan_mesh(object_a, ScannerModel(), np.random.default_rng(8))
    np.testing.assert_array_equal(one.points_organised, two.points_organised)
    np.testing.assert_array_equal(one.pose_error, two.pose_error)
    assert not np.allclose(one.points, other.points)


def test_visible_cloud_is_an_even_deterministic_subset_of_the_hits():
    mesh = box()
    hits = scan_mesh(mesh, EXACT, np.random.default_rng(0)).points
    cloud = visible_cloud(mesh, EXACT, 200)
    assert cloud.shape == (200, 3)
    np.testing.assert_array_equal(cloud, visible_cloud(mesh, EXACT, 200))
    dist = np.linalg.norm(cloud[:, None] - hits[None], axis=-1)
    assert dist.min(axis=1).max() < 1e-9  # every point is a hit
    assert len(np.unique(cloud, axis=0)) == 200
    np.testing.assert_allclose(np.ptp(cloud, axis=0), np.ptp(hits, axis=0), atol=2.0)  # covers them
    gaps = np.linalg.norm(cloud[:, None] - cloud[None], axis=-1) + np.eye(200) * 1e9
    assert gaps.min() > 0.5  # even: no two points close together (hits are 0.1 to 0.3 mm apart)
    with pytest.raises(ValueError, match="rays hit"):
        visible_cloud(mesh, EXACT, len(hits) + 1)


def test_validate_rejects_a_degenerate_camera():
    with pytest.raises(ValueError, match="look_at"):
        ScannerModel(look_at_mm=(0.0, -70.0, 110.0)).validate()
    with pytest.raises(ValueError, match="parallel"):
        ScannerModel(position_mm=(0.0, 0.0, 100.0), look_at_mm=(0.0, 0.0, 0.0)).validate()
    with pytest.raises(ValueError, match="pose_error_deg"):
        ScannerModel(pose_error_deg=-1.0).validate()
