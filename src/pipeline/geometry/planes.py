"""Actions ``[roll, pitch, z]`` and the cutting planes they name (SPEC.md, Units, frames).

The unit normal is ``n = Rx(roll) @ Ry(pitch) @ [0, 0, 1]`` and the plane is
``{p : n.p = z}``; points with ``n.p > z`` are on the removed side.
"""

from __future__ import annotations

import numpy as np

from pipeline.types import Actions, FloatArray, Normals


def plane_frames(actions: Actions) -> FloatArray:
    """Orthonormal frame of each cutting plane.

    Parameters
    ----------
    actions : (K, 3) or (3,) float
        ``[roll_deg, pitch_deg, z_mm]``.

    Returns
    -------
    frames : (K, 3, 3) or (3, 3) float
        Rows ``e1, e2, n``: the images of the x, y and z axes under ``Rx(roll) @ Ry(pitch)``.
        ``e1, e2`` span the plane, ``n`` is its normal.
    """
    a = np.asarray(actions, dtype=np.float64)
    roll = np.deg2rad(a[..., 0])
    pitch = np.deg2rad(a[..., 1])
    sr, cr = np.sin(roll), np.cos(roll)
    sp, cp = np.sin(pitch), np.cos(pitch)
    zero = np.zeros_like(sr)
    # Columns of Rx(roll) @ Ry(pitch), written out.
    e1 = np.stack([cp, sr * sp, -cr * sp], axis=-1)
    e2 = np.stack([zero, cr, sr], axis=-1)
    n = np.stack([sp, -sr * cp, cr * cp], axis=-1)
    return np.stack([e1, e2, n], axis=-2)


def action_to_plane(actions: Actions) -> tuple[Normals, FloatArray]:
    """Unit normals and offsets of the planes named by actions.

    Parameters
    ----------
    actions : (K, 3) or (3,) float
        ``[roll_deg, pitch_deg, z_mm]``.

    Returns
    -------
    normals : (K, 3) or (3,) float
        Unit normals ``n``.
    offsets : (K,) float or scalar
        Plane offsets ``z`` in mm: the plane is ``n.p = z``.
    """
    a = np.asarray(actions, dtype=np.float64)
    return plane_frames(a)[..., 2, :], a[..., 2].copy()
