"""What the real-cell stages share (ingest, record, plan, train): the ``recording`` section,
the object's meshes, and how bag paths on the command line group into sessions."""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from pipeline.config import check_range, read_params
from pipeline.errors import InputError
from pipeline.io.recording import RecordingTopics

if TYPE_CHECKING:
    import trimesh

    from pipeline.algorithms.next_cut import CellTargets
    from pipeline.perception.steps import IngestSettings
    from pipeline.planning.mpc import MPC
    from pipeline.sim.scanner import ScannerModel
    from pipeline.stages.shared import MPCConfig, PreparedObject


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


@dataclass(frozen=True)
class ObjectMeshes:
    """An object's two CAD meshes, checked."""

    name: str
    initial: trimesh.Trimesh
    target: trimesh.Trimesh
    initial_path: Path
    target_path: Path


def load_object_meshes(params: Path, name: str) -> ObjectMeshes:
    """The meshes of object ``name`` from the params file's ``objects`` section."""
    from pipeline.io.meshes import load_mesh
    from pipeline.stages.prepare import load_objects

    objects = load_objects(read_params(params), params)
    if name not in objects:
        known = ", ".join(objects) or "none"
        raise InputError(f"no object '{name}' in section 'objects' (known: {known})", params)
    entry = objects[name]
    initial, target = Path(entry.initial), Path(entry.target)
    return ObjectMeshes(name, load_mesh(initial), load_mesh(target), initial, target)


_SPLIT = re.compile(r"^(?P<stem>.+)_(?P<part>\d+)$")
"""``rosbag record --split`` names the parts of one ROS 1 session ``<stem>_<n>.bag``."""


def group_sessions(paths: Sequence[Path]) -> list[list[Path]]:
    """Bag paths grouped into sessions, in the order given.

    A ROS 2 bag folder is one session however many files it was split into; ROS 1 files named
    ``<stem>_0.bag``, ``<stem>_1.bag``, ... in the same folder are the parts of one session
    (``rosbag record --split``); every other path is a session of its own.
    """
    groups: dict[tuple[Path, str], list[Path]] = {}
    for path in paths:
        match = _SPLIT.match(path.stem) if path.suffix == ".bag" else None
        key = (path.parent, match["stem"]) if match else (path, "")
        groups.setdefault(key, []).append(path)
    out = []
    for parts in groups.values():
        out.append(sorted(parts, key=lambda p: int(m["part"]) if (m := _SPLIT.match(p.stem)) else 0))
    return out


@dataclass(frozen=True)
class CellPlanningConfig:
    """params.yaml section ``cell_planning``: planning on a cell (the project page's robot settings)."""

    alpha: float = 12.0
    """Variance scale alpha (paper, real robot: 12)."""
    beta: float = 2.0
    """Variance reduction factor beta (paper, real robot: 2)."""
    steps: int = 30
    """T: steps of a session (paper, real robot: 30)."""
    random_volume_range_mm: tuple[float, float] = (0.1, 2.0)
    """V_geom range of the random planes of initial data (paper, real robot: [0.1, 2.0])."""
    finish_improvement_mm2: float = 0.002
    """A part is finished when no plane lowers its shape error by more than this, mm^2."""
    stop_cost: str = "survival"
    """``constant``: the paper's cost plus ``stop_penalty`` x P(stop) per step; ``expected``: the
    simulation's expected-cost form with ``stop_price``; ``survival``: the expected cost weighed
    over the horizon by the survival probability (:mod:`pipeline.stages.cell_cost`)."""
    stop_penalty: float = 1000.0
    """``constant``: cost per step per unit of predicted stop probability."""
    stop_price: float = 10.0
    """``expected`` and ``survival``: safety price of one protective stop on a cell, in units of
    its shape error (mm^2): about half the visible initial error of object A (17.7 mm^2)."""

    def validate(self) -> None:
        from pipeline.stages.cell_cost import STOP_COSTS

        if self.stop_cost not in STOP_COSTS:
            raise ValueError(
                f"cell_planning.stop_cost must be one of {', '.join(STOP_COSTS)}, got {self.stop_cost!r}"
            )
        check_range("cell_planning.stop_penalty", self.stop_penalty, 0.0)
        check_range("cell_planning.stop_price", self.stop_price, 0.0)
        check_range("cell_planning.alpha", self.alpha, 0.0)
        check_range("cell_planning.beta", self.beta, 0.0, 10.0)
        check_range("cell_planning.steps", self.steps, 1, 10_000)
        lo, hi = self.random_volume_range_mm
        check_range("cell_planning.random_volume_range_mm[0]", lo, 0.0)
        if hi <= lo:
            raise ValueError(
                f"cell_planning.random_volume_range_mm must be [lo, hi] with lo < hi, got {[lo, hi]}"
            )
        check_range("cell_planning.finish_improvement_mm2", self.finish_improvement_mm2, 0.0)


def cell_planner(
    meshes: ObjectMeshes,
    obj: PreparedObject,
    scanner: ScannerModel,
    mpc_cfg: MPCConfig,
    alpha: float,
    beta: float,
    n_points: int,
    stop_price: float | None = None,
    stop_penalty: float | None = None,
    stop_cost: str = "expected",
) -> tuple[MPC, CellTargets]:
    """The MPC of a cell for an object: the Chamfer against the target as the sensor sees it,
    the over-cut check against the whole prepared target (:mod:`pipeline.perception.state`);
    ``stop_price``: the cell's safety price of a stop (default ``mpc.stop_price``); ``stop_cost``:
    the form of the stop term (:mod:`pipeline.stages.cell_cost`), ``stop_penalty`` its constant
    (a given ``stop_penalty`` means ``constant``)."""
    from pipeline.algorithms.next_cut import CellTargets
    from pipeline.geometry import chamfer
    from pipeline.planning.mpc import MPC
    from pipeline.planning.rollout import RolloutEvaluator
    from pipeline.sim.scanner import visible_cloud
    from pipeline.stages.shared import make_optimizer_from, planner_options

    try:
        visible = visible_cloud(meshes.target, scanner, n_points)
        visible_initial = visible_cloud(meshes.initial, scanner, n_points)
    except ValueError as exc:
        raise InputError(
            f"the scanner sees too little of object {meshes.name} ({exc})", meshes.target_path
        ) from None
    targets = CellTargets(visible, obj.target, float(chamfer(visible_initial, visible)))
    price = mpc_cfg.stop_price if stop_price is None else stop_price
    args = (visible, mpc_cfg.overcut_penalty, mpc_cfg.backend)
    from pipeline.stages.cell_cost import ConstantStopEvaluator

    evaluator: RolloutEvaluator
    if stop_penalty is not None:
        evaluator = ConstantStopEvaluator(*args, stop_penalty=stop_penalty, overcut_target=obj.target)
    else:
        evaluator = RolloutEvaluator(*args, stop_price=price, overcut_target=obj.target, stop_cost=stop_cost)
    optimizer = make_optimizer_from(mpc_cfg)
    # A cell's session runs its T steps: `grind plan` reports a finished part itself.
    mpc = MPC(
        evaluator, optimizer, obj.lower, obj.upper, mpc_cfg.horizon, alpha, beta, targets.reference_error,
        **planner_options(mpc_cfg, finish=False),
    )  # fmt: skip
    return mpc, targets


@dataclass(frozen=True)
class CellSetup:
    """Everything ``grind plan`` and ``grind record`` read for one object: the sections
    ``recording``, ``cell_planning``, ``scanner``, ``mpc``, the meshes and the prepared clouds."""

    recording: RecordingConfig
    planning: CellPlanningConfig
    scanner: ScannerModel
    mpc_cfg: MPCConfig
    meshes: ObjectMeshes
    obj: PreparedObject

    @classmethod
    def load(cls, params: Path, clouds_dir: Path, name: str) -> CellSetup:
        from pipeline.config import load_section
        from pipeline.sim.scanner import ScannerModel
        from pipeline.stages.shared import MPCConfig, load_prepared

        return cls(
            load_section(params, "recording", RecordingConfig),
            load_section(params, "cell_planning", CellPlanningConfig),
            load_section(params, "scanner", ScannerModel),
            load_section(params, "mpc", MPCConfig),
            load_object_meshes(params, name),
            load_prepared(clouds_dir, name),
        )

    def planner(self) -> tuple[MPC, CellTargets]:
        """:func:`cell_planner` on these settings."""
        p = self.planning
        return cell_planner(
            self.meshes, self.obj, self.scanner, self.mpc_cfg, p.alpha, p.beta, self.recording.state_points,
            p.stop_price, p.stop_penalty if p.stop_cost == "constant" else None, p.stop_cost,
        )  # fmt: skip
