"""The grinding simulator on point clouds: the GCM applied with the true deviation."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from pipeline.geometry import action_to_plane, chamfer, psi_s, removal_features
from pipeline.sim.resistance import ResistanceModel
from pipeline.types import Cloud, FloatArray

if TYPE_CHECKING:
    from pipeline.objects.prepared import PreparedObject


@dataclass(frozen=True)
class StepResult:
    """What one grinding step did."""

    cloud: Cloud
    """``(D, 3)`` true workpiece surface after the step."""
    commanded: FloatArray
    """``(3,)`` commanded action ``[roll, pitch, z]``."""
    actual: FloatArray
    """``(3,)`` plane actually cut: ``[roll, pitch, z + dz]``."""
    deviation_mm: float
    """``dz``: the actual plane lies this far above (shallower than) the commanded one."""
    features: FloatArray
    """``(4,)`` removal features ``[V_geom, w, h, d]`` of the commanded plane on the state."""
    normal_force_n: float
    tangential_force_n: float
    protective_stop: bool
    overcut: bool
    """The plane actually cut has a target point on its removed side."""
    overcut_depth_mm: float
    """How far the plane actually cut went into the target: ``max(0, max_j n.t_j - z_actual)``
    over the target points, mm (0 without an over-cut)."""
    shape_error: float
    """Chamfer discrepancy of the new surface against the target, mm^2."""


def overcut_depth(target: Cloud, actual: FloatArray) -> float:
    """How far the plane ``actual = [roll, pitch, z]`` reaches into ``target`` (``(Dt, 3)``), mm:
    ``max(0, max_j n.t_j - z)``; positive exactly where :func:`pipeline.geometry.overcuts` is true."""
    normal, offset = action_to_plane(np.asarray(actual, dtype=np.float64).reshape(1, 3))
    support = float((normal @ np.asarray(target, dtype=np.float64).T).max())  # as overcuts computes it
    return max(0.0, support - float(offset[0]))


class GrindingSimulator:
    """A workpiece on the belt: ``step`` grinds one plane and reports what happened.

    Parameters
    ----------
    initial : (D, 3) float
        Initial surface cloud (``prepare``'s ``initial.ply``).
    target : (Dt, 3) float
        Target surface cloud.
    model : ResistanceModel
        The cell's constants.
    rng : np.random.Generator
        Source of the deviation and sensor noise; the same seed gives the same run.
    """

    def __init__(
        self, initial: Cloud, target: Cloud, model: ResistanceModel, rng: np.random.Generator
    ) -> None:
        self.initial = np.asarray(initial, dtype=np.float64)
        self.target = np.asarray(target, dtype=np.float64)
        self.model = model
        self.rng = rng
        self.cloud = self.initial.copy()

    def reset(self, rng: np.random.Generator | None = None) -> Cloud:
        """Start again from a fresh workpiece; return the observed cloud."""
        if rng is not None:
            self.rng = rng
        self.cloud = self.initial.copy()
        return self.observe()

    def observe(self) -> Cloud:
        """The scanned cloud: the true surface plus optional sensor noise."""
        if self.model.sensor_noise_mm <= 0.0:
            return self.cloud.copy()
        return self.cloud + self.rng.normal(0.0, self.model.sensor_noise_mm, size=self.cloud.shape)

    def shape_error(self) -> float:
        """Chamfer discrepancy of the true surface against the target, mm^2."""
        return float(chamfer(self.cloud, self.target))

    def step(self, action: FloatArray) -> StepResult:
        """Grind the commanded plane ``action = [roll, pitch, z]`` (shape ``(3,)``)."""
        commanded = np.asarray(action, dtype=np.float64).reshape(3)
        if not np.isfinite(commanded).all():
            raise ValueError(f"action must be finite, got {commanded}")
        features = removal_features(self.cloud, commanded)
        dz, phys = self.model.sample_deviation(features, commanded, self.rng)
        actual = commanded.copy()
        actual[2] += float(dz)
        self.cloud = psi_s(self.cloud, actual)
        depth = overcut_depth(self.target, actual)
        return StepResult(
            cloud=self.cloud.copy(),
            commanded=commanded,
            actual=actual,
            deviation_mm=float(dz),
            features=features,
            normal_force_n=float(phys.normal_force_n),
            tangential_force_n=float(phys.tangential_force_n),
            protective_stop=bool(phys.protective_stop),
            overcut=depth > 0.0,
            overcut_depth_mm=depth,
            shape_error=self.shape_error(),
        )


def make_simulator(
    obj: PreparedObject, model: ResistanceModel, rng: np.random.Generator
) -> GrindingSimulator:
    """The simulator of a prepared object: its initial cloud ground towards its target."""
    return GrindingSimulator(obj.initial, obj.target, model, rng)
