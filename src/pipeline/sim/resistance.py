"""A virtual grinding-resistance model: how far the cut plane deviates from the command.

The paper gives no formula (section VI-A); this one is ours, grounded in the grinding-force
relations the paper cites (Tang et al. 2009; Rowe 2013):

``F_n = (k / S_g) V (1 + gamma V)``, ``F_t = lambda F_n``

with ``k`` the specific grinding energy of the material (as N per mm of removal depth at a
belt speed of 1 m/s), ``S_g`` the belt speed, ``V`` the removal (``V_geom``, the mean depth of
the removed points below the commanded plane, mm) and ``gamma`` a super-linear term for
friction heat and belt clogging. The robot yields to the normal force through its stiffness
along the belt normal, which depends on its posture: the wrist rolls the workpiece, and the
arm is stiffer rolled one way than the other,

``K(roll) = K0 exp(kappa sin(roll))``.

The plane actually cut lies ``dz = F_n / K(roll) + noise`` above the commanded one (a shallower
cut; SPEC.md, Units). Above the force limit the robot's protective control interrupts the
motion: the cut stops just below the highest point, so next to nothing is removed
(``dz = (1 - stop_residual) d``, ``d`` the commanded removal depth). No contact, no force: a
plane that removes nothing deviates by 0.

The model is non-linear in V (gamma, the stop) and in roll (K), smooth below the stop, and
depends only on ``V_geom`` and roll, the simulation inputs of the paper's CSDM.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.config import check_range
from pipeline.types import BoolArray, FloatArray


@dataclass(frozen=True)
class ResistanceModel:
    """Constants of the virtual grinding cell (params.yaml section ``sim``)."""

    specific_energy: float = 120.0
    """k: specific grinding energy of the material, N per mm of removal depth at 1 m/s of belt
    (a PLA-like 3D-printing polymer on a WA#80 belt)."""
    belt_speed_mps: float = 12.0
    """S_g: belt speed, m/s (a BDS-100-class belt grinder runs at 10-20 m/s)."""
    force_ratio: float = 0.6
    """lambda: tangential over normal grinding force, F_t / F_n."""
    clogging_per_mm: float = 0.15
    """gamma: super-linear growth of the force with removal depth (friction heat, belt
    clogging), 1/mm."""
    stiffness_n_per_mm: float = 20.0
    """K0: robot stiffness along the belt normal at zero roll, N/mm."""
    stiffness_roll_gain: float = 0.8
    """kappa: posture dependence, K(roll) = K0 exp(kappa sin(roll)); 0.8 gives a factor of 2
    between roll = -25 and +25 deg."""
    noise_std_mm: float = 0.05
    """Standard deviation of the Gaussian deviation noise, mm (repeatability of the cell)."""
    force_limit_n: float = 45.0
    """Protective stop above this normal force, N (reached at V_geom of about 3 mm)."""
    stop_residual: float = 0.02
    """Fraction of the commanded depth still removed when the protective stop interrupts."""
    sensor_noise_mm: float = 0.0
    """Gaussian noise on the observed cloud, mm (off by default; the state itself is exact)."""

    def validate(self) -> None:
        """Raise ValueError for constants outside their physical range."""
        check_range("sim.specific_energy", self.specific_energy, 0.0)
        check_range("sim.belt_speed_mps", self.belt_speed_mps, 1e-6)
        check_range("sim.force_ratio", self.force_ratio, 0.0)
        check_range("sim.clogging_per_mm", self.clogging_per_mm, 0.0)
        check_range("sim.stiffness_n_per_mm", self.stiffness_n_per_mm, 1e-6)
        check_range("sim.stiffness_roll_gain", self.stiffness_roll_gain, -5.0, 5.0)
        check_range("sim.noise_std_mm", self.noise_std_mm, 0.0)
        check_range("sim.force_limit_n", self.force_limit_n, 1e-6)
        check_range("sim.stop_residual", self.stop_residual, 0.0, 1.0)
        check_range("sim.sensor_noise_mm", self.sensor_noise_mm, 0.0)

    def normal_force(self, v_geom: FloatArray) -> FloatArray:
        """F_n in N for removal ``v_geom`` in mm, any shape."""
        v = np.asarray(v_geom, dtype=np.float64)
        return self.specific_energy / self.belt_speed_mps * v * (1.0 + self.clogging_per_mm * v)

    def stiffness(self, roll_deg: FloatArray) -> FloatArray:
        """K(roll) in N/mm, any shape."""
        roll = np.deg2rad(np.asarray(roll_deg, dtype=np.float64))
        return self.stiffness_n_per_mm * np.exp(self.stiffness_roll_gain * np.sin(roll))

    def physics(self, features: FloatArray, actions: FloatArray) -> StepPhysics:
        """Noise-free forces and deviation for commanded planes.

        Parameters
        ----------
        features : (K, 4) or (4,) float
            Removal features ``[V_geom, w, h, d]`` under the commanded planes.
        actions : (K, 3) or (3,) float
            Commanded ``[roll, pitch, z]``.

        Returns
        -------
        StepPhysics with arrays of shape (K,) (or scalars for a single step).
        """
        f = np.asarray(features, dtype=np.float64)
        a = np.asarray(actions, dtype=np.float64)
        v, depth = f[..., 0], f[..., 3]
        f_n = self.normal_force(v)
        stop = f_n > self.force_limit_n
        contact = v > 0.0
        dz = np.where(contact, f_n / self.stiffness(a[..., 0]), 0.0)
        dz = np.where(stop, (1.0 - self.stop_residual) * depth, dz)
        return StepPhysics(
            normal_force_n=f_n,
            tangential_force_n=self.force_ratio * f_n,
            protective_stop=stop,
            deviation_mm=dz,
        )

    def mean_deviation(self, features: FloatArray, actions: FloatArray) -> FloatArray:
        """The true, noise-free ``dz`` in mm, ``(K,)``: what Proposed-GT plans with."""
        return self.physics(features, actions).deviation_mm

    def sample_deviation(
        self, features: FloatArray, actions: FloatArray, rng: np.random.Generator
    ) -> tuple[FloatArray, StepPhysics]:
        """The deviation the cell actually makes: the mean plus Gaussian noise.

        Noise applies to a contact that the protective stop did not interrupt.
        Returns ``(dz, physics)``; ``dz`` has the shape of ``physics.deviation_mm``.
        """
        phys = self.physics(features, actions)
        noise = rng.normal(0.0, self.noise_std_mm, size=np.shape(phys.deviation_mm))
        active = (np.asarray(features)[..., 0] > 0.0) & ~phys.protective_stop
        return phys.deviation_mm + np.where(active, noise, 0.0), phys


@dataclass(frozen=True)
class StepPhysics:
    """Forces and deviation of one or K grinding steps (noise-free)."""

    normal_force_n: FloatArray
    tangential_force_n: FloatArray
    protective_stop: BoolArray
    deviation_mm: FloatArray
