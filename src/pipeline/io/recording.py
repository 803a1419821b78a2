"""What a grinding-cell recording holds, in the pipeline's units: the session data types.

:mod:`pipeline.io.bags` reads and writes them (RECORDING.md); everything downstream (the step
table, registration, plane fitting) sees only these, never a ROS message. Millimetres,
degrees, newtons, newton-metres; times are integer nanoseconds of the bag's log time (the
receive time ``rosbag record`` orders by; steps are cut on it). Scans, commands and wrenches
are in the frame their ``frame_id`` names: the reader's target frame (``workpiece``) once the
bag's tf tree has carried them there, or the frame as recorded in a bag without a tf tree (v1).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.io.pointcloud2 import POINTCLOUD2
from pipeline.types import FloatArray, IntArray

POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
WRENCH_STAMPED = "geometry_msgs/msg/WrenchStamped"
BOOL = "std_msgs/msg/Bool"
SAFETY_MODE = "ur_dashboard_msgs/msg/SafetyMode"
"""The Universal Robots driver's safety mode (``/io_and_status_controller/safety_mode``), published
on every change; outside the standard ROS messages, so read from the definition the bag carries."""
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
TF1_MESSAGE = "tf/msg/tfMessage"
"""ROS 1's pre-tf2 ``tf/tfMessage``: the same fields as ``tf2_msgs/TFMessage``, read alike."""

SAFETY_MODES = {
    1: "NORMAL", 2: "REDUCED", 3: "PROTECTIVE_STOP", 4: "RECOVERY", 5: "SAFEGUARD_STOP",
    6: "SYSTEM_EMERGENCY_STOP", 7: "ROBOT_EMERGENCY_STOP", 8: "VIOLATION", 9: "FAULT",
    10: "VALIDATE_JOINT_ID", 11: "UNDEFINED_SAFETY_MODE", 12: "AUTOMATIC_MODE_SAFEGUARD_STOP",
    13: "SYSTEM_THREE_POSITION_ENABLING_STOP",
}  # fmt: skip
"""``ur_dashboard_msgs/msg/SafetyMode`` constants (the UR driver's values)."""
PROTECTIVE_STOP = 3
"""The safety mode in which a step counts as interrupted by protective control."""

SAFETY_MODE_MSG = "\n".join(
    [f"uint8 {name}={value}" for value, name in SAFETY_MODES.items()] + ["", "uint8 mode"]
)
"""The ``.msg`` text of ``ur_dashboard_msgs/msg/SafetyMode``, for writers that must carry it."""


@dataclass(frozen=True)
class RecordingTopics:
    """Topic names of a recording (RECORDING.md defaults; each name is a setting)."""

    scan: str = "/grinding/scan"
    """``sensor_msgs/msg/PointCloud2``: the surface, before the first step and after every step."""
    command: str = "/grinding/command"
    """``geometry_msgs/msg/PoseStamped``: the commanded cutting plane, at the start of each step."""
    wrench: str = "/grinding/wrench"
    """``geometry_msgs/msg/WrenchStamped``: force and torque on the workpiece during contact."""
    protective_stop: str = "/grinding/protective_stop"
    """``std_msgs/msg/Bool`` (``data: true`` when protective control interrupted the step) or
    ``ur_dashboard_msgs/msg/SafetyMode`` (on every change; ``PROTECTIVE_STOP`` interrupts)."""
    tf: str = "/tf"
    """``tf2_msgs/msg/TFMessage``: moving frames (optional: a v1 bag has no tf tree)."""
    tf_static: str = "/tf_static"
    """``tf2_msgs/msg/TFMessage``: fixed frames, holding at all times."""

    def __post_init__(self) -> None:
        names = [self.scan, self.command, self.wrench, self.protective_stop, self.tf, self.tf_static]
        if any(not n for n in names) or len(set(names)) != len(names):
            raise ValueError(f"recording topics must be distinct, non-empty names, got {names}")

    def types(self) -> dict[str, str]:
        """Topic name -> the message type a writer writes on it (scan, command, wrench, stop)."""
        return {
            self.scan: POINTCLOUD2,
            self.command: POSE_STAMPED,
            self.wrench: WRENCH_STAMPED,
            self.protective_stop: BOOL,
        }

    def accepted(self) -> dict[str, tuple[str, ...]]:
        """Topic name -> the message types a reader accepts on it (every topic it reads)."""
        return {
            self.scan: (POINTCLOUD2,),
            self.command: (POSE_STAMPED,),
            self.wrench: (WRENCH_STAMPED,),
            self.protective_stop: (BOOL, SAFETY_MODE),
            self.tf: (TF_MESSAGE, TF1_MESSAGE),
            self.tf_static: (TF_MESSAGE, TF1_MESSAGE),
        }


@dataclass(frozen=True, eq=False)
class ScanMsg:
    """One scan. ``eq=False``: it holds an array, which has no truth value to compare by."""

    stamp_ns: int
    """Bag log time."""
    frame_id: str
    points_mm: FloatArray | None
    """``(N, 3)`` float, mm, NaN points dropped, in ``frame_id``; None when the message could not be
    decoded or not be carried into the reader's frame."""
    problem: str = ""
    """Empty, or why the message could not be decoded."""
    tf_problem: str = ""
    """Empty, or why the tf tree could not carry the scan into the reader's frame at its
    ``header.stamp`` (``frame_id`` is then the frame as recorded); names the frame and the time."""


@dataclass(frozen=True, eq=False)
class CommandMsg:
    """One commanded cutting plane."""

    stamp_ns: int
    """Bag log time."""
    frame_id: str
    action: FloatArray
    """``(3,)`` float ``[roll_deg, pitch_deg, z_mm]``, the plane in ``frame_id``."""
    problem: str = ""
    """Empty, or what is wrong with the pose (a yaw, a non-unit quaternion), as recorded."""
    tf_problem: str = ""
    """Empty, or why the tf tree could not carry the plane into the reader's frame at its
    ``header.stamp`` (the action is then NaN, ``frame_id`` the frame as recorded)."""


@dataclass(frozen=True, eq=False)
class Session:
    """One recorded session, in recording (log time) order, in mm, degrees and ns."""

    name: str
    """The bag's name: the file stem or folder name (the common stem of split files)."""
    sources: tuple[str, ...]
    """The files or folders read."""
    scans: tuple[ScanMsg, ...]
    commands: tuple[CommandMsg, ...]
    wrench_stamps_ns: IntArray
    """``(M,)`` int, log times of the wrench messages."""
    forces_n: FloatArray
    """``(M, 3)`` float, N, in the frame of ``wrench_frame_ids``; NaN where the tf tree could not
    carry the sample into the reader's frame (``wrench_problems`` says why)."""
    torques_nm: FloatArray
    """``(M, 3)`` float, N m, about the origin of that frame."""
    wrench_frame_ids: tuple[str, ...]
    """The distinct frame ids of the wrench samples, in order of first appearance: the frames as
    recorded in a bag without a tf tree, the reader's frame once the tree has carried them there."""
    stop_stamps_ns: IntArray
    """``(S,)`` int, log times of ``std_msgs/msg/Bool`` protective-stop messages with ``data == true``."""
    has_stop_topic: bool
    """Whether the bag records the protective-stop topic at all (even with no messages)."""
    end_ns: int
    """Log time of the last message in the session, on any topic."""
    stop_intervals_ns: IntArray = field(default_factory=lambda: np.zeros((0, 2), dtype=np.int64))
    """``(K, 2)`` int, ``[start, end)`` log times during which a ``ur_dashboard_msgs/msg/SafetyMode``
    stop topic said ``PROTECTIVE_STOP`` (from the message entering it to the next message leaving it,
    or past ``end_ns`` where none does)."""
    wrench_problems: tuple[tuple[int, str], ...] = ()
    """``(log time, problem)`` of every wrench sample the tf tree could not carry into the reader's
    frame (its force is NaN); the problem names the frame and the time."""
