"""Commanded cutting planes <-> ``geometry_msgs/msg/Pose`` (RECORDING.md, ``/grinding/command``).

An action ``[roll_deg, pitch_deg, z_mm]`` is the plane ``n . p = z`` with ``n = R e_z`` and
``R = Rx(roll) @ Ry(pitch)`` (yaw 0):

    R = [[ cp,     0,   sp    ],
         [ sr sp,  cr, -sr cp ],
         [-cr sp,  sr,  cr cp ]],

so ``pitch = asin(R[0, 2])`` and ``roll = atan2(-R[1, 2], R[2, 2])``. A pose carries R as a
quaternion ``(x, y, z, w)`` and the plane's point nearest the origin, ``z n``, in metres; a
reader takes ``z = position . n``, which any point of the plane gives alike.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from pipeline.types import FloatArray

YAW_TOL_DEG = 0.1
"""A command's yaw must be 0 within this. An orientation computed in float64 has a yaw of
about 1e-14 deg, one rounded through float32 about 1e-5 deg; a yaw that someone commanded
is degrees."""

QUATERNION_NORM_TOL = 1e-3
"""A command's quaternion must have unit norm within this. float32-rounded quaternions are
unit to about 1e-7; an unset orientation (all zeros) or an unnormalised one is far off."""


def quaternion_to_matrix(quaternion: FloatArray) -> FloatArray:
    """``(4,)`` unit quaternion ``(x, y, z, w)`` -> ``(3, 3)`` rotation matrix."""
    x, y, z, w = (float(v) for v in quaternion)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def action_to_pose(action: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The pose that commands ``action``.

    Parameters
    ----------
    action : (3,) float ``[roll_deg, pitch_deg, z_mm]``

    Returns
    -------
    position_m : (3,) float, the plane's point nearest the origin, ``z n``, in metres
    quaternion : (4,) float ``(x, y, z, w)`` of ``Rx(roll) @ Ry(pitch)``
    """
    roll, pitch = math.radians(float(action[0])), math.radians(float(action[1]))
    z_m = float(action[2]) / 1000.0
    normal = np.array([math.sin(pitch), -math.sin(roll) * math.cos(pitch), math.cos(roll) * math.cos(pitch)])
    sr, cr = math.sin(roll / 2), math.cos(roll / 2)
    sp, cp = math.sin(pitch / 2), math.cos(pitch / 2)
    # (sr, 0, 0, cr) * (0, sp, 0, cp), Hamilton product
    quaternion = np.array([sr * cp, cr * sp, sr * sp, cr * cp])
    return z_m * normal, quaternion


def pose_to_action(position: FloatArray, quaternion: FloatArray) -> tuple[FloatArray, str]:
    """The action a pose commands, and what is wrong with the pose.

    Parameters
    ----------
    position : (3,) float, metres: any point of the plane (written as ``z n``)
    quaternion : (4,) float ``(x, y, z, w)``

    Returns
    -------
    action : (3,) float ``[roll_deg, pitch_deg, z_mm]``; all NaN where the pose has no
        rotation (a zero or non-finite quaternion) or no finite position
    problem : "" or one line: a non-unit quaternion, a yaw, a non-finite position
    """
    q = np.asarray(quaternion, dtype=np.float64).reshape(4)
    p = np.asarray(position, dtype=np.float64).reshape(3)
    norm = float(np.linalg.norm(q))
    nan = np.full(3, np.nan)
    if not np.isfinite(q).all() or norm == 0.0:
        return nan, f"not a unit quaternion (norm {norm:.3g})"
    if not np.isfinite(p).all():
        return nan, "position is not finite"
    rot = quaternion_to_matrix(q / norm)
    pitch = math.asin(min(1.0, max(-1.0, rot[0, 2])))
    roll = math.atan2(-rot[1, 2], rot[2, 2])
    yaw = math.degrees(math.atan2(-rot[0, 1], rot[0, 0]))  # R = Rx Ry Rz: R01 = -cp sy, R00 = cp cy
    z_mm = float(p @ rot[:, 2]) * 1000.0
    action = np.array([math.degrees(roll), math.degrees(pitch), z_mm])
    problems = []
    if abs(norm - 1.0) > QUATERNION_NORM_TOL:
        problems.append(f"not a unit quaternion (norm {norm:.3g})")
    if abs(yaw) > YAW_TOL_DEG:
        problems.append(f"orientation has a yaw of {yaw:.1f} deg (must be 0)")
    return action, "; ".join(problems)


def optical_frame_pose(
    position_mm: FloatArray | Sequence[float],
    look_at_mm: FloatArray | Sequence[float],
    up: FloatArray | Sequence[float],
) -> FloatArray:
    """The pose of a camera's optical frame, looking from ``position_mm`` at ``look_at_mm``.

    An optical frame (ROS camera convention) has z forward along the optical axis, x to the right
    of the image and y down it; ``up`` is the direction that appears upward in the image. These
    are the pixel axes of :func:`pipeline.sim.scanner.ray_directions` (column 0 left, row 0 top).

    Returns
    -------
    pose : (4, 4) float
        Homogeneous ``[[R, t], [0, 1]]`` carrying optical-frame points into the frame of the
        arguments, in metres: the columns of R are x (right), y (down), z (forward), t is
        ``position_mm / 1000``.
    """
    eye = np.asarray(position_mm, dtype=np.float64) / 1000.0
    forward = np.asarray(look_at_mm, dtype=np.float64) / 1000.0 - eye
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, np.asarray(up, dtype=np.float64))
    right /= np.linalg.norm(right)
    pose = np.eye(4)
    pose[:3, :3] = np.stack([right, np.cross(forward, right), forward], axis=1)
    pose[:3, 3] = eye
    return pose
