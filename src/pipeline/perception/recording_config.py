"""params.yaml section ``recording``: how a cell's recordings are read (RECORDING.md)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from pipeline.config import check_range
from pipeline.io.recording import RecordingTopics

if TYPE_CHECKING:
    from pipeline.io.recording import Session
    from pipeline.perception.steps import IngestSettings


@dataclass(frozen=True)
class RecordingConfig:
    """params.yaml section ``recording``: how a cell's recordings are read (RECORDING.md)."""

    scan_topic: str = "/grinding/scan"
    """``sensor_msgs/msg/PointCloud2``: the workpiece's surface, before the first step and after each."""
    command_topic: str = "/grinding/command"
    """``geometry_msgs/msg/PoseStamped``: the commanded cutting plane, at the start of each step."""
    wrench_topic: str = "/grinding/wrench"
    """``geometry_msgs/msg/WrenchStamped``: force and torque on the workpiece during contact."""
    stop_topic: str = "/grinding/protective_stop"
    """``std_msgs/msg/Bool`` (``data: true`` when protective control interrupted the step) or
    ``ur_dashboard_msgs/msg/SafetyMode`` (the UR driver's ``/io_and_status_controller/safety_mode``;
    ``PROTECTIVE_STOP`` at any moment of a step interrupted it)."""
    tf_topic: str = "/tf"
    """``tf2_msgs/msg/TFMessage``: the moving frames (the robot's ``tool0`` carrying the part)."""
    tf_static_topic: str = "/tf_static"
    """``tf2_msgs/msg/TFMessage``: the fixed frames (the clamp, the camera and its optical frame)."""
    frame_id: str = "workpiece"
    """The frame every scan, command and wrench is carried into by the bag's tf tree (the object
    frame, as calibrated); in a bag without a tf tree, the frame every scan and command must be in."""
    tf_tolerance_s: float = 0.1
    """How far outside a moving transform's samples a message's stamp may lie (the nearest sample
    then holds); farther out its step is unusable, s."""
    force_limit_n: float = 45.0
    """Where a session has no stop topic, a step whose peak normal force exceeds this was stopped, N."""
    min_scan_points: int = 500
    """Fewest valid points of a usable scan."""
    state_points: int = 1024
    """D: a registered scan is thinned to this many points (the planner's state; the removal
    features are computed on it)."""

    def validate(self) -> None:
        for key in (
            "scan_topic",
            "command_topic",
            "wrench_topic",
            "stop_topic",
            "tf_topic",
            "tf_static_topic",
        ):
            if not getattr(self, key).startswith("/"):
                raise ValueError(
                    f"recording.{key} must be an absolute topic name, got {getattr(self, key)!r}"
                )
        if not self.frame_id:
            raise ValueError("recording.frame_id must not be empty")
        self.topics  # noqa: B018  (raises ValueError where two topics share a name)
        check_range("recording.tf_tolerance_s", self.tf_tolerance_s, 0.0, 60.0)
        check_range("recording.force_limit_n", self.force_limit_n, 1e-6)
        check_range("recording.min_scan_points", self.min_scan_points, 10, 10_000_000)
        check_range("recording.state_points", self.state_points, 16, 1_000_000)

    @property
    def topics(self) -> RecordingTopics:
        return RecordingTopics(
            self.scan_topic, self.command_topic, self.wrench_topic, self.stop_topic,
            self.tf_topic, self.tf_static_topic,
        )  # fmt: skip

    def read_session(self, paths: Sequence[str | Path] | str | Path) -> Session:
        """One session read with these topics, carried into ``frame_id`` (RECORDING.md)."""
        from pipeline.io.bags import read_session

        return read_session(paths, self.topics, frame_id=self.frame_id, tf_tolerance_s=self.tf_tolerance_s)

    @property
    def settings(self) -> IngestSettings:
        from pipeline.perception.steps import IngestSettings

        return IngestSettings(self.frame_id, self.force_limit_n, self.min_scan_points, self.state_points)
