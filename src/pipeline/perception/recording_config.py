"""params.yaml section ``recording``: how a cell's recordings are read (RECORDING.md)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from pipeline.config import check_range
from pipeline.io.recording import RecordingTopics

if TYPE_CHECKING:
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
    """``std_msgs/msg/Bool``: ``data: true`` when protective control interrupted the step."""
    frame_id: str = "workpiece"
    """The frame every scan and command must be in (the object frame, as calibrated)."""
    force_limit_n: float = 45.0
    """Where a session has no stop topic, a step whose peak normal force exceeds this was stopped, N."""
    min_scan_points: int = 500
    """Fewest valid points of a usable scan."""
    state_points: int = 1024
    """D: a registered scan is thinned to this many points (the planner's state; the removal
    features are computed on it)."""

    def validate(self) -> None:
        for key in ("scan_topic", "command_topic", "wrench_topic", "stop_topic"):
            if not getattr(self, key).startswith("/"):
                raise ValueError(
                    f"recording.{key} must be an absolute topic name, got {getattr(self, key)!r}"
                )
        if not self.frame_id:
            raise ValueError("recording.frame_id must not be empty")
        check_range("recording.force_limit_n", self.force_limit_n, 1e-6)
        check_range("recording.min_scan_points", self.min_scan_points, 10, 10_000_000)
        check_range("recording.state_points", self.state_points, 16, 1_000_000)

    @property
    def topics(self) -> RecordingTopics:
        return RecordingTopics(self.scan_topic, self.command_topic, self.wrench_topic, self.stop_topic)

    @property
    def settings(self) -> IngestSettings:
        from pipeline.perception.steps import IngestSettings

        return IngestSettings(self.frame_id, self.force_limit_n, self.min_scan_points, self.state_points)
