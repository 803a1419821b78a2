"""What a grinding-cell recording holds, in the pipeline's units: the session data types.

:mod:`pipeline.io.bags` reads and writes them (RECORDING.md); everything downstream (the step
table, registration, plane fitting) sees only these, never a ROS message. Millimetres,
degrees, newtons, newton-metres; times are integer nanoseconds of the bag's log time.
"""

from __future__ import annotations

from dataclasses import dataclass

from pipeline.io.pointcloud2 import POINTCLOUD2
from pipeline.types import FloatArray, IntArray

POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
WRENCH_STAMPED = "geometry_msgs/msg/WrenchStamped"
BOOL = "std_msgs/msg/Bool"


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
    """``std_msgs/msg/Bool``: ``data: true`` when protective control interrupted the step."""

    def __post_init__(self) -> None:
        names = [self.scan, self.command, self.wrench, self.protective_stop]
        if any(not n for n in names) or len(set(names)) != len(names):
            raise ValueError(f"recording topics must be distinct, non-empty names, got {names}")

    def types(self) -> dict[str, str]:
        """Topic name -> the message type it must carry."""
        return {
            self.scan: POINTCLOUD2,
            self.command: POSE_STAMPED,
            self.wrench: WRENCH_STAMPED,
            self.protective_stop: BOOL,
        }


@dataclass(frozen=True, eq=False)
class ScanMsg:
    """One scan. ``eq=False``: it holds an array, which has no truth value to compare by."""

    stamp_ns: int
    """Bag log time."""
    frame_id: str
    points_mm: FloatArray | None
    """``(N, 3)`` float, mm, NaN points dropped; None when the message could not be decoded."""
    problem: str = ""
    """Empty, or why the message could not be decoded."""


@dataclass(frozen=True, eq=False)
class CommandMsg:
    """One commanded cutting plane."""

    stamp_ns: int
    """Bag log time."""
    frame_id: str
    action: FloatArray
    """``(3,)`` float ``[roll_deg, pitch_deg, z_mm]``."""
    problem: str = ""
    """Empty, or what is wrong with the pose (a yaw, a non-unit quaternion)."""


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
    """``(M, 3)`` float, N."""
    torques_nm: FloatArray
    """``(M, 3)`` float, N m."""
    wrench_frame_ids: tuple[str, ...]
    """The distinct frame ids seen on the wrench topic, in order of first appearance."""
    stop_stamps_ns: IntArray
    """``(S,)`` int, log times of protective-stop messages with ``data == true``."""
    has_stop_topic: bool
    """Whether the bag records the protective-stop topic at all (even with no messages)."""
    end_ns: int
    """Log time of the last message in the session, on any topic."""
