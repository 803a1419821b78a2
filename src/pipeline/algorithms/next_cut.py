"""The next cut for a scanned workpiece: what an operator asks between two steps.

A scan is registered onto the object's initial CAD surface, thinned to the planner's state
(:mod:`pipeline.perception.state`: both the state and the target restricted to what the
sensor sees, the over-cut check on the whole target), and the MPC plans from it with the
given deviation model. The answer is the next cutting surface and what the model expects of
it. A part whose shape error no plane can lower by more than a threshold is finished.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.geometry import chamfer, overcuts
from pipeline.models.csam import CSAM
from pipeline.models.deviation import DeviationModel
from pipeline.perception.registration import ReferenceSurface, Registration, register_scan
from pipeline.perception.state import state_from_scan
from pipeline.planning.mpc import MPC
from pipeline.types import Cloud, FloatArray

OVERCUT_SAFETY_SIGMAS = 2.0
"""A plan is called safe from over-cutting when the plane cut ``z + dz - 2 sigma`` (two
predictive standard deviations deeper than expected, about 98 % one-sided) still leaves every
target point in place."""


@dataclass(frozen=True)
class Observation:
    """A scan once registered, and the planner's state from it."""

    registration: Registration
    state: Cloud
    """``(D, 3)`` registered scan thinned evenly."""


def observe(
    points: FloatArray, reference: ReferenceSurface, commanded_so_far: FloatArray, n_points: int
) -> Observation:
    """Register a scan ``(N, 3)`` and thin it to the planner's state (ValueError if it cannot)."""
    reg = register_scan(points, reference, np.asarray(commanded_so_far, dtype=np.float64).reshape(-1, 3))
    return Observation(reg, state_from_scan(reg.points, n_points))


@dataclass(frozen=True)
class NextCut:
    """What ``grind plan`` answers."""

    action: FloatArray
    """``(3,)`` ``[roll_deg, pitch_deg, z_mm]`` to command."""
    predicted_deviation_mm: float
    predicted_deviation_std_mm: float
    """Predictive standard deviation of ``dz`` (the model's noise included: the spread of an
    actual cut)."""
    stop_probability: float
    shape_error_now: float
    """``d_CD`` of the state against the visible target, mm^2."""
    predicted_shape_error: float
    """After the cut, as the model predicts it, mm^2."""
    overcut_safe: bool
    """See :data:`OVERCUT_SAFETY_SIGMAS`."""
    finished: bool
    """No plane lowers the shape error by more than the threshold: nothing left to cut."""
    predicted_state: Cloud
    """``(D, 3)`` the state after the cut, as predicted."""

    def as_json(self) -> dict[str, object]:
        """The keys ``grind plan --json`` prints (cut values null when finished)."""
        cut = not self.finished
        return {
            "roll_deg": float(self.action[0]) if cut else None,
            "pitch_deg": float(self.action[1]) if cut else None,
            "z_mm": float(self.action[2]) if cut else None,
            "predicted_deviation_mm": self.predicted_deviation_mm if cut else None,
            "predicted_deviation_std_mm": self.predicted_deviation_std_mm if cut else None,
            "stop_probability": self.stop_probability if cut else None,
            "shape_error_now": self.shape_error_now,
            "predicted_shape_error": self.predicted_shape_error if cut else self.shape_error_now,
            "overcut_safe": self.overcut_safe,
            "finished": self.finished,
        }


def plan_next_cut(
    state: Cloud,
    mpc: MPC,
    deviation: DeviationModel,
    full_target: Cloud,
    finish_improvement: float,
    rng: np.random.Generator,
) -> NextCut:
    """Plan the next plane from a state; ``mpc`` compares with the visible target.

    The part is finished when no evaluated candidate lowers the shape error by more than
    ``finish_improvement`` (mm^2) at any step of its horizon before an over-cut
    (:attr:`pipeline.planning.mpc.Plan.best_improvement`, as the simulation's episodes decide).
    The reported spread of the deviation is that of an actual cut, the model's noise included.
    """
    plan = mpc.plan(state, deviation, rng)
    pred = plan.predicted
    dz, var = float(pred.deviation[0, 0]), float(pred.variance[0, 0])
    spread = getattr(deviation, "observation_variance", None)
    if spread is not None and pred.features[0, 0, 0] > 0.0:
        var = float(spread(pred.features[:, 0], plan.action[None])[0])
    std = float(np.sqrt(max(var, 0.0)))
    deepest = plan.action.copy()
    deepest[2] += dz - OVERCUT_SAFETY_SIGMAS * std
    now = float(chamfer(state, mpc.evaluator.target))
    finished = plan.best_improvement <= finish_improvement
    next_states, _, _ = CSAM(deviation).step(state, plan.action[None])
    return NextCut(
        action=plan.action,
        predicted_deviation_mm=dz,
        predicted_deviation_std_mm=std,
        stop_probability=float(pred.stop[0, 0]),
        shape_error_now=now,
        predicted_shape_error=float(pred.chamfer[0, 0]),
        overcut_safe=not bool(overcuts(full_target, deepest)) and not bool(pred.overcut[0, 0]),
        finished=bool(finished),
        predicted_state=np.asarray(next_states)[0],
    )
