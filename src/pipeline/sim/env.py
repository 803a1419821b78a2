"""The grinding simulator as a Gymnasium environment, so any RL library can use it."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from pipeline.sim.resistance import ResistanceModel
from pipeline.sim.simulator import GrindingSimulator
from pipeline.types import Cloud, FloatArray


class GrindingEnv(gym.Env[FloatArray, FloatArray]):
    """Shape a workpiece by grinding: one cutting plane per step.

    Observation: the ``(D, 3)`` scanned surface cloud (mm). Action: ``[roll_deg, pitch_deg,
    z_mm]`` within the object's bounds. Reward: the negative shape error (Chamfer
    discrepancy to the target, mm^2) after the step. An episode ends (truncated) after
    ``max_steps`` steps. ``info`` carries the commanded and actual planes, the deviation,
    the removal features, the forces and the protective-stop and over-cut flags.

    ``reset(seed=...)`` seeds the environment's generator (Gymnasium's ``np_random``), which
    drives the deviation and sensor noise.
    """

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012 - Gymnasium's convention

    def __init__(
        self,
        initial: Cloud,
        target: Cloud,
        model: ResistanceModel,
        lower: FloatArray,
        upper: FloatArray,
        max_steps: int = 40,
    ) -> None:
        super().__init__()
        self.initial = np.asarray(initial, dtype=np.float64)
        self.target = np.asarray(target, dtype=np.float64)
        self.model = model
        self.max_steps = int(max_steps)
        self._box = gym.spaces.Box(
            low=np.asarray(lower, dtype=np.float64),
            high=np.asarray(upper, dtype=np.float64),
            dtype=np.float64,
        )
        self.action_space = self._box
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=self.initial.shape, dtype=np.float64)
        self._sim: GrindingSimulator | None = None
        self._t = 0

    @property
    def sim(self) -> GrindingSimulator:
        """The underlying simulator (after ``reset``)."""
        if self._sim is None:
            raise RuntimeError("call reset() before using the environment")
        return self._sim

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[FloatArray, dict[str, Any]]:
        super().reset(seed=seed)
        self._sim = GrindingSimulator(self.initial, self.target, self.model, self.np_random)
        self._t = 0
        obs = self._sim.observe()
        return obs, {"shape_error": self._sim.shape_error()}

    def step(self, action: FloatArray) -> tuple[FloatArray, float, bool, bool, dict[str, Any]]:
        a = np.clip(np.asarray(action, dtype=np.float64), self._box.low, self._box.high)
        result = self.sim.step(a)
        self._t += 1
        info = {
            "commanded_action": result.commanded,
            "actual_action": result.actual,
            "deviation_mm": result.deviation_mm,
            "features": result.features,
            "normal_force_n": result.normal_force_n,
            "tangential_force_n": result.tangential_force_n,
            "protective_stop": result.protective_stop,
            "overcut": result.overcut,
            "shape_error": result.shape_error,
        }
        truncated = self._t >= self.max_steps
        return self.sim.observe(), -result.shape_error, False, truncated, info
