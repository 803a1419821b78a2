"""Point clouds on disk: PLY files that Open3D reads, float64 coordinates in mm."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.errors import InputError
from pipeline.io.atomic import atomic_path
from pipeline.types import Cloud


def _o3d():  # imported lazily: open3d takes a second to import
    import open3d as o3d

    return o3d


def write_cloud(path: str | Path, cloud: Cloud) -> Path:
    """Write a ``(D, 3)`` cloud as a binary PLY (float64), atomically."""
    pts = np.asarray(cloud, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"cloud must be (D, 3), got {pts.shape}")
    o3d = _o3d()
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    with atomic_path(path) as tmp:
        if not o3d.io.write_point_cloud(str(tmp), pcd, write_ascii=False):
            raise OSError(f"{path}: Open3D could not write the cloud")
    return Path(path)


def read_cloud(path: str | Path, n_points: int | None = None) -> Cloud:
    """Read a cloud and check it: the file exists, parses, is non-empty and finite.

    Parameters
    ----------
    path : PLY, PCD, XYZ or any format Open3D reads.
    n_points : int, optional
        Required number of points D.

    Returns
    -------
    cloud : (D, 3) float
    """
    p = Path(path)
    if not p.is_file():
        raise InputError("cloud file not found", p)
    o3d = _o3d()
    pcd = o3d.io.read_point_cloud(str(p))
    pts = np.asarray(pcd.points, dtype=np.float64)
    if pts.size == 0:
        raise InputError("no points could be read (empty or not a point cloud)", p)
    if not np.isfinite(pts).all():
        bad = int((~np.isfinite(pts)).any(axis=1).sum())
        raise InputError(f"{bad} points have NaN or infinite coordinates", p)
    if n_points is not None and len(pts) != n_points:
        raise InputError(f"expected {n_points} points, found {len(pts)}", p)
    return pts
