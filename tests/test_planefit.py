"""Fitting the plane actually cut to the new cut face (pipeline.perception.planefit).

Analytic answers: clouds on known planes, and scans ray cast from a sensor above and in
front of object A's CAD mesh before and after an exact CSG cut at a known plane; small corner
cuts scanned by the virtual cell's sensor.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
import trimesh

from pipeline.geometry.planes import plane_frames
from pipeline.perception.planefit import (
    ABOVE_BAND_MM,
    MIN_CUT_FACE_POINTS,
    PlaneFit,
    SmallFace,
    fit_cut_plane,
)
from pipeline.perception.surface_change import new_surface_mask, scan_statistics
from pipeline.sim.robot_cell import Workpiece
from pipeline.sim.scanner import ScannerModel, raycast, scan_mesh

OBJECTS = Path(__file__).resolve().parents[1] / "data" / "objects"
SENSOR = np.array([0.0, -70.0, 110.0])
LOOK_AT = np.array([0.0, 0.0, 15.0])
NOISE_MM = 0.05


def cut(mesh: trimesh.Trimesh, planes: np.ndarray) -> trimesh.Trimesh:
    """``mesh`` with the removed side ``n.p > z`` of every plane ``(K, 3)`` cut away (the robot
    cell's exact CSG)."""
    piece = Workpiece(mesh)
    for plane in np.atleast_2d(planes):
        piece.cut(plane)
    return piece.mesh()


def scan(mesh: trimesh.Trimesh, rng: np.random.Generator, noise: float = NOISE_MM) -> np.ndarray:
    """About 10K points: rays from ``SENSOR`` through a randomly shifted 106 x 106 pixel grid
    (16 deg field of view), hits moved along the ray by Gaussian depth noise."""
    scene = o3d.t.geometry.RaycastingScene()
    legacy = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(mesh.vertices), o3d.utility.Vector3iVector(mesh.faces)
    )
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(legacy))
    forward = (LOOK_AT - SENSOR) / np.linalg.norm(LOOK_AT - SENSOR)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    grid = (np.arange(106) + rng.uniform(0.0, 1.0, (2, 1)) - 53) / 53 * np.tan(np.deg2rad(8.0))
    gx, gy = (g.ravel() for g in np.meshgrid(grid[0], grid[1]))
    rays = forward + gx[:, None] * right + gy[:, None] * up
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    query = np.hstack([np.broadcast_to(SENSOR, rays.shape), rays]).astype(np.float32)
    t = scene.cast_rays(o3d.core.Tensor(query))["t_hit"].numpy().astype(np.float64)
    hit = np.isfinite(t)
    return SENSOR + rays[hit] * (t[hit] + rng.normal(0.0, noise, hit.sum()))[:, None]


def grid_plane(spacing: float, half: float, z: float, rng: np.random.Generator, noise: float) -> np.ndarray:
    """A square grid on the plane ``z`` with its origin shifted at random and Gaussian noise in z."""
    g = np.arange(-half, half, spacing) + rng.uniform(0.0, spacing)
    xx, yy = np.meshgrid(g, g)
    return np.c_[xx.ravel(), yy.ravel(), z + rng.normal(0.0, noise, xx.size)]


@pytest.fixture(scope="module")
def initial() -> trimesh.Trimesh:
    return trimesh.load(OBJECTS / "A_initial.stl", force="mesh")


@pytest.fixture(scope="module")
def before(initial: trimesh.Trimesh) -> np.ndarray:
    return scan(initial, np.random.default_rng(100))


def test_scan_statistics_measure_spacing_noise_and_normals() -> None:
    cloud = grid_plane(0.5, 10.0, 3.0, np.random.default_rng(0), 0.03)
    stats = scan_statistics(cloud)
    assert stats.spacing_mm == pytest.approx(0.5, rel=0.05)
    assert stats.noise_mm == pytest.approx(0.03, rel=0.15)
    assert np.abs(stats.normals[:, 2]).min() > 0.98


def test_new_surface_mask_flags_a_pocket_shallower_than_the_spacing() -> None:
    rng = np.random.default_rng(1)
    before = grid_plane(0.5, 10.0, 0.0, rng, 0.03)
    after = grid_plane(0.5, 10.0, 0.0, rng, 0.03)  # another scan of the same plane, other samples
    pocket = (np.abs(after[:, 0]) < 3.0) & (np.abs(after[:, 1]) < 3.0)
    after[pocket, 2] -= 0.3  # 0.3 mm deep: less than the spacing, ten times the noise
    stray = np.array([[0.0, 0.0, 5.0], [30.0, 0.0, 0.0]])  # far from every point before
    mask = new_surface_mask(np.vstack([after, stray]), before)
    assert mask[: len(after)][pocket].mean() > 0.99
    assert mask[: len(after)][~pocket].sum() <= 0.001 * (~pocket).sum()
    assert mask[len(after) :].all()


TILTS = [(0.0, 0.0), (25.0, 0.0), (0.0, -25.0), (-20.0, 15.0), (18.0, 18.0)]


@pytest.mark.parametrize(("roll", "pitch"), TILTS)
def test_recovers_the_actual_plane_with_outliers_and_half_the_face_hidden(
    initial: trimesh.Trimesh, before: np.ndarray, roll: float, pitch: float
) -> None:
    rng = np.random.default_rng([int(roll) + 90, int(pitch) + 90])
    frame = plane_frames(np.array([roll, pitch, 0.0]))
    n = frame[2]
    z_actual = float(np.max(initial.vertices @ n)) - 3.5  # 3.5 mm off the highest corner
    after = scan(cut(initial, np.array([roll, pitch, z_actual])), rng)
    on_face = np.abs(after @ n - z_actual) < 4 * NOISE_MM
    hidden = on_face & (after @ frame[0] > np.median(after[on_face] @ frame[0]))
    after = after[~hidden]
    outliers = rng.uniform(after.min(axis=0), after.max(axis=0), (len(after) // 20, 3))
    after = np.vstack([after, outliers])
    for dz in (-0.3, 0.0, 1.0, 5.0):
        z_cmd = z_actual - dz
        fit = fit_cut_plane(after, before, np.array([roll, pitch, z_cmd]))
        assert isinstance(fit, PlaneFit)
        assert fit.z_actual_mm == pytest.approx(z_actual, abs=0.02)
        assert fit.deviation_mm == pytest.approx(dz, abs=0.02)
        assert fit.n_inliers >= 100
        assert fit.residual_mm == pytest.approx(NOISE_MM, abs=0.03)
        assert fit.area_mm2 > 20.0


def test_none_when_nothing_new_was_cut(initial: trimesh.Trimesh) -> None:
    rng = np.random.default_rng(7)
    shape = cut(initial, np.array([10.0, -5.0, 20.0]))
    before, after = scan(shape, rng), scan(shape, rng)
    # The same plane again (a protective stop that removed nothing), a plane over the top.
    assert fit_cut_plane(after, before, np.array([10.0, -5.0, 20.0])) is None
    assert fit_cut_plane(after, before, np.array([0.0, 0.0, 25.0])) is None


def test_none_when_the_face_lies_above_the_band(initial: trimesh.Trimesh, before: np.ndarray) -> None:
    # A protective stop: the face the belt left lies far above the commanded plane.
    rng = np.random.default_rng(8)
    after = scan(cut(initial, np.array([0.0, 0.0, 22.0])), rng)
    assert fit_cut_plane(after, before, np.array([0.0, 0.0, 22.0 - ABOVE_BAND_MM - 1.0])) is None
    fit = fit_cut_plane(after, before, np.array([0.0, 0.0, 22.0 - 6.0]))
    assert isinstance(fit, PlaneFit)
    assert fit.deviation_mm == pytest.approx(6.0, abs=0.02)


def test_bad_input_raises(before: np.ndarray) -> None:
    with pytest.raises(ValueError, match=r"\(3,\)"):
        fit_cut_plane(before, before, np.zeros(2))
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        fit_cut_plane(before[:, :2], before, np.zeros(3))


def test_spread_new_points_are_no_face(initial: trimesh.Trimesh, before: np.ndarray) -> None:
    # Nothing was cut, but 30 % of the scan after is clutter spread through the workpiece's box:
    # many new points in the band, none of them a face.
    rng = np.random.default_rng(9)
    after = scan(initial, rng)
    clutter = rng.uniform(after.min(axis=0), after.max(axis=0), (3 * len(after) // 10, 3))
    assert fit_cut_plane(np.vstack([after, clutter]), before, np.array([0.0, 0.0, 18.0])) is None


# Small cut faces (RECORDING.md, Steps): corner cuts of object A's top, scanned by the virtual
# cell's sensor (0.03 mm depth noise, about 0.35 mm spacing on the top; no pose error here).
CELL_SENSOR = ScannerModel(pose_error_deg=0.0, pose_error_mm=0.0)


def corner_plane(a_mm: float, b_mm: float, depth_mm: float) -> np.ndarray:
    """``[roll, pitch, z]`` of the plane that cuts the front right corner (12, -12) off A's top face
    (z = 23.5): its cut face runs ``a_mm`` along -x and ``b_mm`` along +y from the corner, and
    lies ``depth_mm`` below it at the corner."""
    corner = np.array([12.0, -12.0, 23.5])
    p1, p2 = corner - np.array([a_mm, 0.0, 0.0]), corner + np.array([0.0, b_mm, 0.0])
    n = np.cross(p2 - p1, corner - np.array([0.0, 0.0, depth_mm]) - p1)
    n /= np.linalg.norm(n) * np.sign(n[2])
    action = np.array([np.rad2deg(np.arctan2(-n[1], n[2])), np.rad2deg(np.arcsin(n[0])), float(n @ p1)])
    np.testing.assert_allclose(plane_frames(action)[2], n, atol=1e-12)
    return action


def cell_scan(mesh: trimesh.Trimesh, rng: np.random.Generator) -> np.ndarray:
    return scan_mesh(mesh, CELL_SENSOR, rng).points


def visible_face_points(mesh: trimesh.Trimesh, plane: np.ndarray) -> int:
    """Rays of the sensor whose noise-free hit lies on the plane: the face's points in a scan."""
    depth, directions = raycast(mesh, CELL_SENSOR)
    hit = np.isfinite(depth)
    points = np.asarray(CELL_SENSOR.position_mm) + depth[hit][:, None] * directions[hit]
    return int(np.count_nonzero(np.abs(points @ plane_frames(plane)[2] - plane[2]) < 1e-4))


@pytest.fixture(scope="module")
def cell_before(initial: trimesh.Trimesh) -> np.ndarray:
    return cell_scan(initial, np.random.default_rng(200))


@pytest.mark.parametrize(("a_mm", "b_mm", "depth_mm"), [(3.0, 4.0, 0.3), (3.0, 4.0, 0.6), (5.2, 2.8, 0.5)])
def test_a_corner_cut_of_a_few_mm_is_fitted(
    initial: trimesh.Trimesh, cell_before: np.ndarray, a_mm: float, b_mm: float, depth_mm: float
) -> None:
    # Its depth runs from 0 at the rim to a few tenths at the corner: most of its points lie
    # closer to the surface before than the noise lets a point be called new.
    rng = np.random.default_rng([int(10 * a_mm), int(10 * b_mm), int(10 * depth_mm)])
    plane = corner_plane(a_mm, b_mm, depth_mm)
    shape = cut(initial, plane)
    after = cell_scan(shape, rng)
    after = np.vstack([after, rng.uniform(after.min(axis=0), after.max(axis=0), (len(after) // 50, 3))])
    on_face = visible_face_points(shape, plane)
    assert 20 <= on_face <= 90  # the measured cell's small faces held 20 to 90 points
    for dz in (-0.2, 0.0, 0.4):
        fit = fit_cut_plane(after, cell_before, plane - [0.0, 0.0, dz])
        assert isinstance(fit, PlaneFit)
        assert fit.deviation_mm == pytest.approx(dz, abs=0.02)
        assert 0.75 * on_face <= fit.n_inliers <= on_face + 3
        assert fit.n_seeds < fit.n_inliers  # the seeds alone would not have made it


def test_a_face_under_twenty_points_is_named_with_its_count(
    initial: trimesh.Trimesh, cell_before: np.ndarray
) -> None:
    plane = corner_plane(2.0, 1.7, 0.5)
    shape = cut(initial, plane)
    on_face = visible_face_points(shape, plane)
    assert 10 <= on_face < MIN_CUT_FACE_POINTS
    found = fit_cut_plane(cell_scan(shape, np.random.default_rng(12)), cell_before, plane - [0.0, 0.0, 0.3])
    assert isinstance(found, SmallFace)
    assert 0.7 * on_face <= found.n_points <= on_face + 2
    assert found.z_estimate_mm == pytest.approx(plane[2], abs=0.05)
