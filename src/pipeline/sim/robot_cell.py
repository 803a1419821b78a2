"""A second virtual grinding cell, after the paper's robot experiment (section VII).

The workpiece is an exact solid (manifold3d, :mod:`pipeline.sim.workpiece`), cut each step by
the plane actually ground. The removal of a commanded plane is measured exactly on the solid:
its volume, the contact area (the cross-section of the solid by the plane: the face the belt
touches) and its bounding box in the plane frame. The grinding force grows with the mean
removal depth and with the contact area, since more grains engage over a larger contact (the
paper's reason for six CSDM inputs on the robot):

``F_n = (k / S_g) V (1 + gamma V) (A / A_ref) ** zeta``, ``F_t = lambda F_n``

with ``V = volume / A`` (mm) and ``A`` the contact area (mm^2). The robot yields along the belt
normal with a stiffness that depends on roll and pitch (different joints take the load),
``K = K0 exp(kappa_r sin roll + kappa_p sin pitch)``. The belt pushes on what is actually cut,
not on what was commanded: the robot settles where its spring force balances the grinding force
of the actual cut, ``K dz = F_n(removal at z + dz)`` (:meth:`RobotCell.settle`; one root in
``[0, d]``, since the force falls as the cut gets shallower), plus noise. So a deeper command
still removes more, a larger contact area deviates more at the same depth, and every contact
removes something. If the force on the way to that balance exceeds the limit, the protective
control interrupts the motion: ``dz = (1 - stop_residual) d``. No contact, no force, ``dz = 0``.
The F/T sensor records the wrench of each step at its rate.

Calibration on Object A (defaults, roll = pitch = 0): the flat 24 x 24 mm material top
commanded 1 mm deep settles at dz = 0.53 mm (F_n 6.1 N), 2.5 mm deep at dz = 1.37 mm (15.8 N);
3.5 mm deep it would settle above the 20 N limit: a stop. Cut straight down to the dome's crown
(5 mm) it stops, and the deviation is 4.9 mm. The softest posture (roll = pitch = -25 deg) is 1.7 times
softer, the stiffest 1.7 times stiffer. Softer than the first cell (K0 20 N/mm there), as the
paper's robot, which deviates by several mm on a naive deep cut (its Table III: 6.85 mm).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.optimize import brentq

from pipeline.config import check_range
from pipeline.geometry.planes import plane_frames
from pipeline.objects.sampling import sample_surface_even
from pipeline.sim.scanner import Scan, ScannerModel, scan_mesh
from pipeline.sim.workpiece import Removal, Workpiece
from pipeline.types import Cloud, FloatArray

__all__ = ["SETTLE_TOL_MM", "CellStep", "Removal", "RobotCell", "RobotCellModel", "Workpiece", "Wrench"]
"""``Removal`` and ``Workpiece`` live in :mod:`pipeline.sim.workpiece`; importable here too."""

SETTLE_TOL_MM = 1e-4
"""The force balance of a step is solved to this deviation, mm: a thousandth of the cell's
0.1 mm deviation noise."""


@dataclass(frozen=True)
class Wrench:
    """What the F/T sensor records during one step, workpiece frame (empty without contact)."""

    t_s: FloatArray
    """``(M,)`` stamps from the start of the contact, s."""
    force_n: FloatArray
    """``(M, 3)`` force on the workpiece, N: ``-|F_n| n`` (the belt pushes the part back out of the
    cut) plus ``+|F_t| e1`` (the belt runs along ``e1``), plus sensor noise."""
    torque_nm: FloatArray
    """``(M, 3)`` torque about the workpiece origin, N m: ``r x F`` with ``r`` the centroid of the cut
    face (mm, hence the 1e-3), plus sensor noise."""


@dataclass(frozen=True)
class RobotCellModel:
    """Constants of the robot cell (a params.yaml section of its own when a stage uses it)."""

    specific_energy: float = 120.0
    """k: specific grinding energy of the material, N per mm of removal depth at 1 m/s of belt
    (a PLA-like 3D-printing polymer on a WA#80 belt, as in the first cell)."""
    belt_speed_mps: float = 12.0
    """S_g: belt speed, m/s (the paper's BDS-100 belt grinder)."""
    force_ratio: float = 0.6
    """lambda: tangential over normal grinding force, F_t / F_n."""
    clogging_per_mm: float = 0.15
    """gamma: super-linear growth of the force with depth (friction heat, belt clogging), 1/mm."""
    contact_area_ref_mm2: float = 400.0
    """A_ref: contact area at which the area factor is 1, mm^2 (a 20 x 20 mm face)."""
    contact_area_exponent: float = 0.5
    """zeta: the force grows as A ** zeta: more grains engage over a larger contact, sub-linearly
    because the belt's contact pressure spreads over it."""
    stiffness_n_per_mm: float = 11.5
    """K0: robot stiffness along the belt normal at roll = pitch = 0, N/mm; a UR5e holding a part at
    arm's length is soft. With k / S_g = 10 N/mm it makes dz = 1 mm at V = 1 mm, A = A_ref."""
    stiffness_roll_gain: float = 0.8
    """kappa_r: the wrist joints take a rolled load, K grows by exp(0.8 sin roll): x1.40 at +25 deg."""
    stiffness_pitch_gain: float = 0.5
    """kappa_p: the elbow and shoulder take a pitched load, x1.24 at +25 deg."""
    noise_std_mm: float = 0.1
    """Standard deviation of the Gaussian deviation noise on an uninterrupted contact, mm."""
    force_limit_n: float = 20.0
    """Protective stop above this normal force, N: the flat 24 x 24 mm top of A commanded 3 mm deep
    settles at 19 N, just below it; 3.5 mm deep trips it (a UR5e's protective stop is set per
    task; a low limit protects a 3D-printed part and the belt)."""
    stop_residual: float = 0.02
    """Fraction of the commanded depth still removed when the protective stop interrupts."""
    stop_overshoot: float = 1.05
    """On a stop the force rises to this multiple of the limit before the motion halts."""
    wrench_rate_hz: float = 500.0
    """F/T sensor rate, Hz (a UR5e's built-in sensor streams at 500 Hz)."""
    contact_duration_s: float = 1.5
    """Length of one grinding pass, s."""
    ramp_s: float = 0.3
    """Raised-cosine ramp of the force as the part enters and leaves the belt, s."""
    force_noise_n: float = 0.2
    """Standard deviation of the F/T sensor's force noise per axis, N."""
    torque_noise_nm: float = 0.005
    """Standard deviation of its torque noise per axis, N m."""

    def validate(self) -> None:
        """Raise ValueError for constants outside their physical range."""
        for name in ("specific_energy", "force_ratio", "clogging_per_mm", "noise_std_mm"):
            check_range(f"robot_cell.{name}", getattr(self, name), 0.0)
        for name in ("belt_speed_mps", "contact_area_ref_mm2", "stiffness_n_per_mm", "force_limit_n"):
            check_range(f"robot_cell.{name}", getattr(self, name), 1e-6)
        check_range("robot_cell.contact_area_exponent", self.contact_area_exponent, 0.0, 1.0)
        check_range("robot_cell.stiffness_roll_gain", self.stiffness_roll_gain, -5.0, 5.0)
        check_range("robot_cell.stiffness_pitch_gain", self.stiffness_pitch_gain, -5.0, 5.0)
        check_range("robot_cell.stop_residual", self.stop_residual, 0.0, 1.0)
        check_range("robot_cell.stop_overshoot", self.stop_overshoot, 1.0)
        check_range("robot_cell.wrench_rate_hz", self.wrench_rate_hz, 1.0)
        check_range("robot_cell.ramp_s", self.ramp_s, 1e-6, self.contact_duration_s / 2.0)
        check_range("robot_cell.force_noise_n", self.force_noise_n, 0.0)
        check_range("robot_cell.torque_noise_nm", self.torque_noise_nm, 0.0)

    def normal_force(self, v: FloatArray, area: FloatArray) -> FloatArray:
        """F_n in N for mean depth ``v`` (mm) over contact area ``area`` (mm^2), any shape."""
        v, a = np.asarray(v, dtype=np.float64), np.asarray(area, dtype=np.float64)
        scale = (np.maximum(a, 0.0) / self.contact_area_ref_mm2) ** self.contact_area_exponent
        return self.specific_energy / self.belt_speed_mps * v * (1.0 + self.clogging_per_mm * v) * scale

    def stiffness(self, roll_deg: FloatArray, pitch_deg: FloatArray) -> FloatArray:
        """K(roll, pitch) in N/mm, any shape."""
        gain = self.stiffness_roll_gain * np.sin(np.deg2rad(roll_deg))
        gain = gain + self.stiffness_pitch_gain * np.sin(np.deg2rad(pitch_deg))
        return self.stiffness_n_per_mm * np.exp(gain)

    def wrench(
        self, f_n: float, stop: bool, frame: FloatArray, point: FloatArray, rng: np.random.Generator
    ) -> Wrench:
        """The F/T samples of one contact: ramp up, plateau at the normal force ``f_n``, ramp down.

        On a stop the samples end when the force reaches ``min(F_n, stop_overshoot * limit)``.
        ``frame`` is the ``(3, 3)`` plane frame (rows e1, e2, n), ``point`` the ``(3,)`` contact
        centroid, mm. Draws ``(M, 3)`` force noise then ``(M, 3)`` torque noise from ``rng``.
        """
        dt = 1.0 / self.wrench_rate_hz
        t: FloatArray
        if f_n <= 0.0:
            t = np.zeros(0)
        elif stop:
            peak = min(f_n, self.stop_overshoot * self.force_limit_n) / f_n
            t_end = self.ramp_s * math.acos(1.0 - 2.0 * peak) / math.pi
            t = np.arange(math.ceil(t_end / dt), dtype=np.float64) * dt
            t = np.append(t[t < t_end - 1e-12], t_end)  # the last sample is the one that trips
        else:
            t = np.arange(round(self.contact_duration_s / dt) + 1, dtype=np.float64) * dt
        ramp = np.clip(np.minimum(t, self.contact_duration_s - t) / self.ramp_s, 0.0, 1.0)
        f = f_n * 0.5 * (1.0 - np.cos(np.pi * ramp))
        force = f[:, None] * (self.force_ratio * frame[0] - frame[2])
        force += rng.normal(0.0, self.force_noise_n, size=force.shape)
        torque = 1e-3 * np.cross(np.asarray(point, dtype=np.float64), force)
        torque += rng.normal(0.0, self.torque_noise_nm, size=torque.shape)
        return Wrench(t_s=t, force_n=force, torque_nm=torque)


@dataclass(frozen=True)
class CellStep:
    """What one step of the robot cell did."""

    commanded: FloatArray
    """``(3,)`` commanded ``[roll, pitch, z]``."""
    actual: FloatArray
    """``(3,)`` plane actually cut, ``[roll, pitch, z + dz]``."""
    deviation_mm: float
    """``dz``, positive: a shallower cut (SPEC.md)."""
    true_features: FloatArray
    """``(5,)`` ``[V, A, w, h, d]`` of the commanded plane on the solid before the step."""
    normal_force_n: float
    tangential_force_n: float
    protective_stop: bool
    overcut: bool
    """The actual plane has a target-mesh vertex strictly on its removed side."""
    overcut_depth_mm: float
    """How far the actual plane went into the target: ``max(0, max_j n.t_j - z_actual)`` over
    the target mesh's vertices, mm (0 without an over-cut)."""
    wrench_t_s: FloatArray
    """``(M,)`` F/T stamps from the step start, s (M = 0 without contact)."""
    wrench_force_n: FloatArray
    """``(M, 3)`` N, workpiece frame (:class:`Wrench`)."""
    wrench_torque_nm: FloatArray
    """``(M, 3)`` N m about the workpiece origin."""


class RobotCell:
    """The robot cell: a solid workpiece, its grinding physics and its 3D sensor.

    Parameters
    ----------
    initial_mesh, target_mesh : trimesh.Trimesh
        Watertight CAD meshes of the object, mm, workpiece frame.
    model : RobotCellModel
    scanner : ScannerModel
    rng : np.random.Generator
        The only source of randomness (deviation, F/T and scan noise); same seed, same run.
    """

    def __init__(
        self,
        initial_mesh: trimesh.Trimesh,
        target_mesh: trimesh.Trimesh,
        model: RobotCellModel,
        scanner: ScannerModel,
        rng: np.random.Generator,
    ) -> None:
        model.validate()
        scanner.validate()
        self.workpiece = Workpiece(initial_mesh)
        self.target_vertices = np.asarray(target_mesh.vertices, dtype=np.float64)
        self.model, self.scanner, self.rng = model, scanner, rng

    def reset(self, rng: np.random.Generator | None = None) -> Scan:
        """A fresh workpiece; returns its first scan (the one before the first step)."""
        if rng is not None:
            self.rng = rng
        self.workpiece.reset()
        return self.scan()

    def mesh(self) -> trimesh.Trimesh:
        """The true current shape."""
        return self.workpiece.mesh()

    def scan(self) -> Scan:
        """What the 3D sensor sees of the current shape (noise and pose error from ``rng``)."""
        return scan_mesh(self.mesh(), self.scanner, self.rng)

    def true_cloud(self, n_points: int, rng: np.random.Generator) -> Cloud:
        """``(n_points, 3)`` even sample of the whole true surface (for the truth's shape error)."""
        return sample_surface_even(self.mesh(), n_points, rng, oversample=4)

    def settle(self, commanded: FloatArray, removal: Removal) -> tuple[float, float]:
        """Where the robot comes to rest on a commanded plane: ``(dz, F_n)``, noise-free.

        The spring force ``K dz`` balances the grinding force of the plane actually cut,
        ``F_n(removal at z + dz)``; ``K dz - F_n`` rises from ``-F_n(z) < 0`` at ``dz = 0`` to
        ``K d > 0`` at ``dz = d`` (nothing left to cut), so Brent's method finds the one root to
        :data:`SETTLE_TOL_MM`. No contact: ``(0, 0)``.
        """
        if not removal.contact:
            return 0.0, 0.0
        k = float(self.model.stiffness(commanded[0], commanded[1]))

        def force(dz: float) -> float:
            cut = commanded.copy()
            cut[2] += dz
            r = self.workpiece.removal(cut)
            if not r.contact:
                return 0.0
            return float(self.model.normal_force(np.asarray(r.mean_depth_mm), np.asarray(r.contact_area_mm2)))

        dz = float(brentq(lambda x: k * x - force(x), 0.0, removal.depth_mm, xtol=SETTLE_TOL_MM))
        return dz, k * dz

    def step(self, action: FloatArray) -> CellStep:
        """Grind the commanded plane ``action = [roll, pitch, z]`` (shape ``(3,)``)."""
        commanded = np.asarray(action, dtype=np.float64).reshape(3)
        if not np.isfinite(commanded).all():
            raise ValueError(f"action must be finite, got {commanded}")
        frame = plane_frames(commanded)
        removal = self.workpiece.removal(commanded)
        features = removal.features
        dz, f_n = self.settle(commanded, removal)
        stop = f_n > self.model.force_limit_n
        if stop:
            dz = (1.0 - self.model.stop_residual) * removal.depth_mm
        elif removal.contact:
            dz += float(self.rng.normal(0.0, self.model.noise_std_mm))
        actual = commanded.copy()
        actual[2] += dz
        self.workpiece.cut(actual)
        wrench = self.model.wrench(f_n, stop, frame, removal.contact_centroid_mm, self.rng)
        support = float((self.target_vertices @ frame[2]).max())
        return CellStep(
            commanded=commanded,
            actual=actual,
            deviation_mm=dz,
            true_features=features,
            normal_force_n=f_n,
            tangential_force_n=self.model.force_ratio * f_n,
            protective_stop=stop,
            overcut=bool(support > actual[2]),
            overcut_depth_mm=max(0.0, support - float(actual[2])),
            wrench_t_s=wrench.t_s,
            wrench_force_n=wrench.force_n,
            wrench_torque_nm=wrench.torque_nm,
        )
