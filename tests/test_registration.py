"""Registering scans onto the CAD surface (pipeline.perception.registration).

The scans are ray cast from a sensor above and in front of object A (as a real cell's 3D
sensor sees it: one side only, 0.05 mm depth noise along the rays) on the exact CAD mesh,
cut by exact CSG where cuts were made; the known pose error they are moved by must be undone.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from pipeline.constants import REGISTRATION_MIN_EIGENVALUE
from pipeline.geometry.planes import action_to_plane
from pipeline.perception.constraint import pose_constraint
from pipeline.perception.registration import (
    UNTOUCHED_MARGIN_MM,
    ReferenceSurface,
    register_scan,
    untouched_mask,
)
from pipeline.sim.robot_cell import Workpiece

OBJECTS = Path(__file__).resolve().parents[1] / "data" / "objects"
SENSOR = np.array([0.0, -70.0, 110.0])
LOOK_AT = np.array([0.0, 0.0, 15.0])

# Three cuts as a planner would command them on A (1 to 2.5 mm off the material), with the
# deviations the cell made: the plane actually cut is z + dz.
COMMANDS = np.array([[0.0, 0.0, 21.5], [15.0, -10.0, 24.05], [-20.0, 12.0, 24.69]])
DEVIATIONS = np.array([1.0, -0.4, 0.3])


def cut(mesh: trimesh.Trimesh, planes: np.ndarray) -> trimesh.Trimesh:
    """``mesh`` with the removed side ``n.p > z`` of every plane ``(K, 3)`` cut away (the robot
    cell's exact CSG)."""
    piece = Workpiece(mesh)
    for plane in np.atleast_2d(planes):
        piece.cut(plane)
    return piece.mesh()


def raycasting_scene(mesh: trimesh.Trimesh) -> o3d.t.geometry.RaycastingScene:
    scene = o3d.t.geometry.RaycastingScene()
    legacy = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(mesh.vertices), o3d.utility.Vector3iVector(mesh.faces)
    )
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(legacy))
    return scene


def scan(mesh: trimesh.Trimesh, rng: np.random.Generator, noise: float = 0.05, res: int = 106) -> np.ndarray:
    """About 10K points: rays from ``SENSOR`` through a randomly shifted ``res x res`` pixel grid
    (16 deg field of view), hits moved along the ray by Gaussian depth noise."""
    scene = raycasting_scene(mesh)
    forward = (LOOK_AT - SENSOR) / np.linalg.norm(LOOK_AT - SENSOR)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    half = np.tan(np.deg2rad(8.0))
    grid = (np.arange(res) + rng.uniform(0.0, 1.0, (2, 1)) - res / 2) / (res / 2) * half
    gx, gy = (g.ravel() for g in np.meshgrid(grid[0], grid[1]))
    rays = forward + gx[:, None] * right + gy[:, None] * up
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    query = np.hstack([np.broadcast_to(SENSOR, rays.shape), rays]).astype(np.float32)
    t = scene.cast_rays(o3d.core.Tensor(query))["t_hit"].numpy().astype(np.float64)
    hit = np.isfinite(t)
    return SENSOR + rays[hit] * (t[hit] + rng.normal(0.0, noise, hit.sum()))[:, None]


def pose_error(rng: np.random.Generator, mm: float = 0.5, deg: float = 0.5) -> np.ndarray:
    """A rigid motion ``(4, 4)``: a rotation of ``deg`` and a translation of ``mm`` in random directions."""
    axis, shift = rng.normal(size=(2, 3))
    out = np.eye(4)
    out[:3, :3] = Rotation.from_rotvec(np.deg2rad(deg) * axis / np.linalg.norm(axis)).as_matrix()
    out[:3, 3] = mm * shift / np.linalg.norm(shift)
    return out


def moved(transform: np.ndarray, points: np.ndarray) -> np.ndarray:
    return points @ transform[:3, :3].T + transform[:3, 3]


def residual_error(found: np.ndarray, error: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """Largest point error (mm) and rotation error (deg) of ``found @ error``, which should be I."""
    left = found @ error
    angle = np.rad2deg(Rotation.from_matrix(left[:3, :3]).magnitude())
    return float(np.max(np.linalg.norm(moved(left, truth) - truth, axis=1))), float(angle)


@pytest.fixture(scope="module")
def initial() -> trimesh.Trimesh:
    return trimesh.load(OBJECTS / "A_initial.stl", force="mesh")


@pytest.fixture(scope="module")
def reference(initial: trimesh.Trimesh) -> ReferenceSurface:
    return ReferenceSurface(initial)


def test_reference_samples_the_surface_with_outward_normals(
    initial: trimesh.Trimesh, reference: ReferenceSurface
) -> None:
    assert reference.points.shape == reference.normals.shape == (50_000, 3)
    np.testing.assert_allclose(np.linalg.norm(reference.normals, axis=1), 1.0, atol=1e-9)
    # Divergence theorem: the surface integral of n.p is 3 V; inward normals would give -3 V.
    flux = np.mean(np.einsum("ij,ij->i", reference.points, reference.normals)) * initial.area
    assert flux == pytest.approx(3.0 * initial.volume, rel=0.01)
    on_face = trimesh.triangles.closest_point(initial.triangles[reference.faces], reference.points)
    np.testing.assert_allclose(on_face, reference.points, atol=1e-9)
    np.testing.assert_array_equal(reference.normals, initial.face_normals[reference.faces])
    again = ReferenceSurface(initial)
    np.testing.assert_array_equal(again.points, reference.points)
    with pytest.raises(ValueError):
        reference.points[0, 0] = 1.0


def test_untouched_mask_is_below_every_plane_by_the_margin() -> None:
    points = np.array([[0.0, 0.0, 8.4], [0.0, 0.0, 8.6], [5.0, 0.0, 8.4], [-5.0, 0.0, 8.4]])
    level = np.array([[0.0, 0.0, 10.0]])
    np.testing.assert_array_equal(untouched_mask(points, level, 1.5), [True, False, True, True])
    # Pitch 30 deg: n = (0.5, 0, 0.866); the point at x = 5 has n.p = 9.77 > 10 - 1.5.
    both = np.vstack([level, [0.0, 30.0, 10.0]])
    np.testing.assert_array_equal(untouched_mask(points, both, 1.5), [True, False, False, True])
    np.testing.assert_array_equal(untouched_mask(points, np.zeros((0, 3))), [True] * 4)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_undoes_the_pose_error_of_a_first_scan(
    initial: trimesh.Trimesh, reference: ReferenceSurface, seed: int
) -> None:
    rng = np.random.default_rng(seed)
    truth = scan(initial, rng)
    error = pose_error(rng)
    reg = register_scan(moved(error, truth), reference, np.zeros((0, 3)))
    point_err, angle_err = residual_error(reg.transform, error, truth)
    assert point_err < 0.05
    assert angle_err < 0.05
    np.testing.assert_allclose(reg.points, moved(reg.transform, moved(error, truth)), atol=1e-9)
    assert reg.n_used == len(truth)
    assert reg.n_reference == reference.n_points
    assert reg.rmse_mm < 0.06  # the depth noise's share along the surface normals
    assert reg.fitness > 0.99
    assert 0.5 <= reg.correction_mm < 0.9
    assert reg.correction_deg == pytest.approx(0.5, abs=0.05)
    # Held in every direction: the weakest (x, whose sides the sensor sees at a grazing angle)
    # is four times the degeneracy threshold.
    assert not reg.constraint.degenerate
    assert reg.constraint.min_eigenvalue > 3 * REGISTRATION_MIN_EIGENVALUE
    again = register_scan(moved(error, truth), reference, np.zeros((0, 3)), fallback=np.eye(4))
    np.testing.assert_allclose(again.transform, reg.transform, atol=1e-9)  # a fallback only where degenerate
    assert again.fallback_directions == 0


def test_undoes_the_pose_error_after_three_cuts_on_untouched_surface_only(
    initial: trimesh.Trimesh, reference: ReferenceSurface
) -> None:
    rng = np.random.default_rng(3)
    shape = cut(initial, COMMANDS + np.c_[np.zeros((3, 2)), DEVIATIONS])
    truth = scan(shape, rng)
    error = pose_error(rng)
    reg = register_scan(moved(error, truth), reference, COMMANDS)
    point_err, angle_err = residual_error(reg.transform, error, truth)
    assert point_err < 0.05
    assert angle_err < 0.05
    assert reg.n_used < 0.6 * len(truth)
    assert reg.n_used == untouched_mask(moved(error, truth), COMMANDS).sum()
    assert reg.n_reference < 0.9 * reference.n_points


def test_cut_face_and_outliers_the_margin_lets_through_do_not_bias_it(
    initial: trimesh.Trimesh, reference: ReferenceSurface
) -> None:
    # A cut 1.5 mm deeper than commanded and a 0.5 mm margin: its whole face, which the CAD
    # does not have, is among the points used; so are 5 % uniform outliers.
    command = np.array([[15.0, -10.0, 22.0]])
    rng = np.random.default_rng(4)
    truth = scan(cut(initial, command - [0.0, 0.0, 1.5]), rng)
    error = pose_error(rng)
    lo, hi = truth.min(axis=0), truth.max(axis=0)
    outliers = rng.uniform(lo, hi, (len(truth) // 20, 3))
    observed = np.vstack([moved(error, truth), outliers])
    n, z = action_to_plane(command[0])
    on_face = np.abs(truth @ n - (z - 1.5)) < 0.2
    used = untouched_mask(observed, command, 0.5)
    assert used[: len(truth)][on_face].mean() == 1.0
    assert on_face.sum() > 0.2 * used.sum()
    reg = register_scan(observed, reference, command, margin_mm=0.5)
    point_err, angle_err = residual_error(reg.transform, error, truth)
    assert point_err < 0.05
    assert angle_err < 0.05


def test_too_few_untouched_points_raise(initial: trimesh.Trimesh, reference: ReferenceSurface) -> None:
    truth = scan(initial, np.random.default_rng(5))
    with pytest.raises(ValueError, match="too few untouched points"):
        register_scan(truth, reference, np.array([[0.0, 0.0, 1.0]]))
    assert UNTOUCHED_MARGIN_MM > 1.0


def test_divergence_and_bad_input_raise(initial: trimesh.Trimesh, reference: ReferenceSurface) -> None:
    truth = scan(initial, np.random.default_rng(6))
    far = np.eye(4)
    far[:3, 3] = [6.0, 0.0, 0.0]
    with pytest.raises(ValueError, match="diverged"):
        register_scan(moved(far, truth), reference, np.zeros((0, 3)))
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        register_scan(truth[:, :2], reference, np.zeros((0, 3)))


# Degenerate registrations: a box whose visible untouched surface is one face, or two faces that
# leave the translation along their common edge free (as late in a session, when the cuts have
# taken every other face out of the untouched surface).
BOX = trimesh.creation.box(
    extents=(40.0, 40.0, 20.0), transform=trimesh.transformations.translation_matrix([0, 0, 10])
)


def test_pose_constraint_of_a_square_on_a_plane_is_analytic() -> None:
    g = np.arange(-10.0, 10.0, 0.5) + 0.25
    xx, yy = np.meshgrid(g, g)
    points = np.c_[xx.ravel(), yy.ravel(), np.full(xx.size, 3.0)]
    c = pose_constraint(points, np.tile([0.0, 0.0, 1.0], (len(points), 1)))
    # Free: x, y and the rotation about z; held: z (1) and the tilts (half the scaled radius^2 each).
    np.testing.assert_allclose(c.eigenvalues, [0.0, 0.0, 0.0, 0.5, 0.5, 1.0], atol=1e-9)
    np.testing.assert_allclose(c.pivot_mm, [0.0, 0.0, 3.0], atol=1e-9)
    assert c.n_weak == 3 and c.degenerate


@pytest.mark.parametrize(("faces", "n_weak", "free"), [("top", 3, None), ("top+front", 1, 0)])
def test_a_scan_that_can_slide_is_degenerate(faces: str, n_weak: int, free: int | None) -> None:
    reference = ReferenceSurface(BOX)
    rng = np.random.default_rng(11)
    truth = scan(BOX, rng, noise=0.03)
    if faces == "top":  # its inside: a rim point would find the sides of the CAD
        truth = truth[(truth[:, 2] > 19.9) & (np.abs(truth[:, :2]) < 15.0).all(axis=1)]
    error = pose_error(rng, mm=0.4, deg=0.3)
    reg = register_scan(moved(error, truth), reference, np.zeros((0, 3)))
    # The symptom: a fit as good as a right one by fitness and rmse, the pose error left in.
    assert reg.rmse_mm < 0.04 and reg.fitness > 0.99
    assert reg.constraint.degenerate and reg.constraint.n_weak == n_weak
    assert reg.constraint.min_eigenvalue < 1e-3
    if free is not None:  # top and front (-y) leave x free
        assert abs(reg.constraint.eigenvectors[3 + free, 0]) > 0.99
        assert reg.constraint.weakest_direction().startswith("along (")


def test_fall_back_takes_only_the_weak_directions_from_the_earlier_pose() -> None:
    reference = ReferenceSurface(BOX)
    rng = np.random.default_rng(12)
    truth = scan(BOX, rng, noise=0.03)  # top and front: x is free
    error = pose_error(rng, mm=0.4, deg=0.3)
    error[0, 3] = 0.4  # a pose error with a part along x, which the fit cannot see
    reg = register_scan(moved(error, truth), reference, np.zeros((0, 3)))
    assert residual_error(reg.transform, error, truth)[0] > 0.2
    # The earlier scan's pose: right along x, 0.3 mm off in y and z, which the fit does hold.
    earlier = np.linalg.inv(error)
    earlier[1:3, 3] += 0.3
    fixed = register_scan(moved(error, truth), reference, np.zeros((0, 3)), fallback=earlier)
    point_err, angle_err = residual_error(fixed.transform, error, truth)
    assert point_err < 0.05 and angle_err < 0.05
    assert fixed.fallback_directions == 1
    assert fixed.rmse_mm < 0.04
    np.testing.assert_allclose(fixed.points, moved(fixed.transform, moved(error, truth)), atol=1e-9)
