"""The robot cell's 3D sensor: a pinhole raycaster with depth noise and a pose error per scan.

The paper's cell (section VII) moves the workpiece in front of a 3D vision sensor
(YCAM3D-10M) and takes a point cloud: the sensor sees only the side facing it, with
occlusion. Here the sensor is a pinhole camera at a fixed pose in the workpiece frame whose
rays are cast against the current surface with Open3D's ``RaycastingScene``. Each hit is
pushed along its ray by Gaussian depth noise, and the whole scan is then moved by one rigid
pose error drawn per scan, as a mis-calibrated sensor (or a re-clamped part) would give it
(RECORDING.md, Units and frames: up to about 0.5 mm and 0.5 deg). The scan is organised
``(height, width, 3)``, NaN where a ray misses, as a ``PointCloud2`` from such a sensor is.

Units: millimetres and degrees, workpiece frame (SPEC.md). Pure code: meshes come in as
trimesh objects, randomness only from the generator passed in.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d
import trimesh
from scipy.spatial.transform import Rotation

from pipeline.config import check_range
from pipeline.objects.sampling import thin_evenly
from pipeline.types import BoolArray, Cloud, FloatArray


@dataclass(frozen=True)
class ScannerModel:
    """Constants of the 3D sensor (a params.yaml section of its own when a stage uses it)."""

    position_mm: tuple[float, float, float] = (0.0, -70.0, 110.0)
    """Optical centre, mm, workpiece frame: above and in front of the part (the -y side), about
    120 mm away, so that the top and the front faces are seen and the back is hidden."""
    look_at_mm: tuple[float, float, float] = (0.0, 0.0, 7.0)
    """Point on the optical axis, mm: below the centre of the part, which centres the 40 mm base
    and its 24 mm of height in the image from this position."""
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)
    """Direction that appears upward in the image (+z of the workpiece)."""
    fov_deg: float = 28.0
    """Horizontal field of view, deg. At 120 mm it spans 60 mm x 45 mm, framing the 40 mm part
    with a margin on every side; with 160 x 120 rays it puts about 10.5K hits on Object A."""
    width_px: int = 160
    """Rays per image row."""
    height_px: int = 120
    """Image rows."""
    depth_noise_mm: float = 0.03
    """Standard deviation of the Gaussian noise along each ray, mm (a structured-light sensor of
    the YCAM3D class repeats to a few hundredths of a millimetre at this range)."""
    pose_error_deg: float = 0.5
    """Largest rotation of a scan's pose error, deg (RECORDING.md: up to about 0.5 deg)."""
    pose_error_mm: float = 0.5
    """Largest translation of a scan's pose error, mm (RECORDING.md: up to about 0.5 mm)."""

    def validate(self) -> None:
        """Raise ValueError for settings outside their range."""
        check_range("scanner.fov_deg", self.fov_deg, 1.0, 170.0)
        check_range("scanner.width_px", self.width_px, 1)
        check_range("scanner.height_px", self.height_px, 1)
        check_range("scanner.depth_noise_mm", self.depth_noise_mm, 0.0)
        check_range("scanner.pose_error_deg", self.pose_error_deg, 0.0, 10.0)
        check_range("scanner.pose_error_mm", self.pose_error_mm, 0.0)
        axis = np.subtract(self.look_at_mm, self.position_mm)
        if np.linalg.norm(axis) <= 0.0:
            raise ValueError("scanner.look_at_mm must differ from scanner.position_mm")
        if np.linalg.norm(np.cross(axis, self.up)) <= 1e-9 * np.linalg.norm(axis):
            raise ValueError("scanner.up must not be parallel to the optical axis")


@dataclass(frozen=True)
class Scan:
    """One scan of the workpiece, as the sensor reports it (pose error included)."""

    points_organised: FloatArray
    """``(height_px, width_px, 3)`` float, mm: the hit of every ray, NaN where it missed."""
    points: Cloud
    """``(N, 3)`` float, mm: the hits alone, in row-major pixel order."""
    pose_error: FloatArray
    """``(4, 4)`` float: the rigid motion ``T`` that moved the scan, ``p_scan = T @ p_true``
    (rotation about the workpiece origin, then translation; mm). Its inverse recovers the
    noise-only scan: the truth a registration should find."""
    valid: BoolArray
    """``(height_px, width_px)`` bool: where a ray hit the workpiece."""


def ray_directions(scanner: ScannerModel) -> FloatArray:
    """Unit direction of every pixel's ray, workpiece frame.

    Returns
    -------
    directions : (height_px, width_px, 3) float
        Row 0 is the top of the image, column 0 its left; square pixels, the horizontal
        field of view is ``fov_deg``.
    """
    eye = np.asarray(scanner.position_mm, dtype=np.float64)
    forward = np.asarray(scanner.look_at_mm, dtype=np.float64) - eye
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, np.asarray(scanner.up, dtype=np.float64))
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    half_w = np.tan(np.deg2rad(scanner.fov_deg) / 2.0)
    half_h = half_w * scanner.height_px / scanner.width_px
    xs = ((np.arange(scanner.width_px) + 0.5) / scanner.width_px * 2.0 - 1.0) * half_w
    ys = (1.0 - (np.arange(scanner.height_px) + 0.5) / scanner.height_px * 2.0) * half_h
    d = forward + xs[None, :, None] * right + ys[:, None, None] * up
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def raycast(mesh: trimesh.Trimesh, scanner: ScannerModel) -> tuple[FloatArray, FloatArray]:
    """Noise-free distance along every ray to the first surface it meets.

    Returns
    -------
    depth : (height_px, width_px) float
        Distance from the optical centre, mm; ``inf`` where the ray misses the mesh.
    directions : (height_px, width_px, 3) float
        The unit rays (:func:`ray_directions`).
    """
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor.from_numpy(np.ascontiguousarray(mesh.vertices, dtype=np.float32)),
        o3d.core.Tensor.from_numpy(np.ascontiguousarray(mesh.faces, dtype=np.uint32)),
    )
    directions = ray_directions(scanner)
    eye = np.broadcast_to(np.asarray(scanner.position_mm, dtype=np.float64), directions.shape)
    rays = np.ascontiguousarray(np.concatenate([eye, directions], axis=-1), dtype=np.float32)
    hits = scene.cast_rays(o3d.core.Tensor.from_numpy(rays))
    depth = hits["t_hit"].numpy().astype(np.float64)
    return np.where(np.isfinite(depth), depth, np.inf), directions


def random_pose_error(scanner: ScannerModel, rng: np.random.Generator) -> FloatArray:
    """A rigid pose error within the scanner's bounds.

    A rotation by an angle uniform in ``[0, pose_error_deg]`` about a uniformly random axis
    through the workpiece origin, then a translation of length uniform in
    ``[0, pose_error_mm]`` in a uniformly random direction. Always draws the same numbers from
    ``rng`` (two unit vectors, two lengths), whatever the bounds.

    Returns
    -------
    transform : (4, 4) float
        Homogeneous ``[[R, t], [0, 1]]``, mm.
    """
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = np.deg2rad(scanner.pose_error_deg) * rng.uniform()
    shift = rng.normal(size=3)
    shift *= scanner.pose_error_mm * rng.uniform() / np.linalg.norm(shift)
    transform = np.eye(4)
    transform[:3, :3] = Rotation.from_rotvec(angle * axis).as_matrix()
    transform[:3, 3] = shift
    return transform


def scan_mesh(mesh: trimesh.Trimesh, scanner: ScannerModel, rng: np.random.Generator) -> Scan:
    """Scan a mesh: raycast, depth noise along each ray, one rigid pose error for the scan.

    Draws, in this order, one depth-noise value per pixel (hit or not, so the generator's
    stream does not depend on the shape) and then the pose error.
    """
    depth, directions = raycast(mesh, scanner)
    noise = rng.normal(0.0, scanner.depth_noise_mm, size=depth.shape)
    valid = np.isfinite(depth)
    eye = np.asarray(scanner.position_mm, dtype=np.float64)
    true_points = eye + np.where(valid, depth + noise, np.nan)[..., None] * directions
    pose = random_pose_error(scanner, rng)
    organised = true_points @ pose[:3, :3].T + pose[:3, 3]
    return Scan(points_organised=organised, points=organised[valid], pose_error=pose, valid=valid)


def visible_cloud(mesh: trimesh.Trimesh, scanner: ScannerModel, n_points: int) -> Cloud:
    """The part of a mesh the sensor sees, as an even cloud of ``n_points``.

    Raycasts noise-free with no pose error and thins the hits as a scan is thinned into the
    planner's state (:func:`pipeline.objects.sampling.thin_evenly`, deterministic), e.g. to
    restrict a target to what a scan can compare with.

    Returns
    -------
    cloud : (n_points, 3) float
        Raises ValueError when fewer rays than ``n_points`` hit the mesh.
    """
    depth, directions = raycast(mesh, scanner)
    valid = np.isfinite(depth)
    hits = np.asarray(scanner.position_mm, dtype=np.float64) + depth[valid][:, None] * directions[valid]
    if len(hits) < n_points:
        raise ValueError(f"only {len(hits)} rays hit the mesh, fewer than the {n_points} points asked for")
    return thin_evenly(hits, n_points)
