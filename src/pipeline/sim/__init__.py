"""The virtual grinding cell: a grinding-resistance model and a Gymnasium environment."""

from pipeline.sim.resistance import ResistanceModel, StepPhysics
from pipeline.sim.simulator import GrindingSimulator, StepResult

__all__ = ["GrindingSimulator", "ResistanceModel", "StepPhysics", "StepResult"]
