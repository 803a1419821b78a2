"""params.yaml sections ``evaluate`` and ``generalize``: which methods run, how often, how long.

The configs are imported by the stages to build their ``--help``: the method list is read from
:mod:`pipeline.algorithms.policies` (which imports torch) only when a config is built.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from pipeline.config import check_range
from pipeline.constants import OVERCUT_TOLERANCE_MM

LEARNED = ("Proposed", "Proposed-surface", "Proposed-paper")
"""The methods that plan with the CSDMs learned by MBRL (they differ only in the planner)."""


def all_methods() -> tuple[str, ...]:
    """:data:`pipeline.algorithms.policies.METHODS`, read when a config is built (that module
    imports torch, which ``--help`` must not)."""
    from pipeline.algorithms.policies import METHODS

    return METHODS


@dataclass(frozen=True)
class EvaluateConfig:
    """params.yaml section ``evaluate``."""

    object: str = "A"
    """The object the CSDM was trained on."""
    alpha: float = 3.0
    """Which alpha's CSDMs Proposed uses."""
    steps: int = 40
    """T."""
    runs: int = 6
    """Runs per method (Proposed: 2 CSDMs x 3 seeds)."""
    reference_margin: float = 0.15
    """Reference line this fraction above Proposed-GT's mean final error."""
    seed: int = 1000
    """Seed of the evaluation runs."""
    methods: tuple[str, ...] = field(default_factory=all_methods)
    """Methods to compare."""
    first_step_plannings: int = 600
    """Plannings from the initial shape whose first plane the report's distribution shows
    (Geometric against Proposed; paper: 600). 0 skips it."""
    overcut_tolerance_mm: float = OVERCUT_TOLERANCE_MM
    """An executed plane that goes at most this far into the target is counted as an over-cut
    but not as ruining the part: it lies within a 3D printer's layer and is sanded away."""

    def validate(self) -> None:
        from pipeline.algorithms.policies import METHODS

        check_range("evaluate.first_step_plannings", self.first_step_plannings, 0, 100_000)
        check_range("evaluate.overcut_tolerance_mm", self.overcut_tolerance_mm, 0.0, 100.0)
        check_range("evaluate.steps", self.steps, 1, 10_000)
        check_range("evaluate.runs", self.runs, 2, 10_000)
        check_range("evaluate.reference_margin", self.reference_margin, 0.0, 10.0)
        bad = [m for m in self.methods if m not in METHODS]
        if bad or "Proposed-GT" not in self.methods:
            raise ValueError(
                f"evaluate.methods must include Proposed-GT and name only {list(METHODS)}, "
                f"got {list(self.methods)}"
            )


@dataclass(frozen=True)
class GeneralizeConfig:
    """params.yaml section ``generalize``."""

    objects: tuple[str, ...] = ("B", "C")
    """Objects the CSDM never saw."""
    alpha: float = 3.0
    """Which alpha's CSDMs Proposed uses."""
    steps: int = 40
    """T."""
    runs_per_model: int = 2
    """Runs per seed's final CSDM (paper: 3 seeds x 2 runs = 6)."""
    reference_margin: float = 0.15
    """Reference line this fraction above Proposed-GT's mean final error."""
    seed: int = 2000
    """Seed of the runs."""
    methods: tuple[str, ...] = field(default_factory=all_methods)
    """Methods to compare."""
    overcut_tolerance_mm: float = OVERCUT_TOLERANCE_MM
    """An executed plane that goes at most this far into the target is counted as an over-cut
    but not as ruining the part: it lies within a 3D printer's layer and is sanded away."""

    def validate(self) -> None:
        from pipeline.algorithms.policies import METHODS

        if not self.objects:
            raise ValueError("generalize.objects must not be empty")
        check_range("generalize.overcut_tolerance_mm", self.overcut_tolerance_mm, 0.0, 100.0)
        check_range("generalize.steps", self.steps, 1, 10_000)
        check_range("generalize.runs_per_model", self.runs_per_model, 1, 1000)
        check_range("generalize.reference_margin", self.reference_margin, 0.0, 10.0)
        bad = [m for m in self.methods if m not in METHODS]
        if bad or "Proposed-GT" not in self.methods:
            raise ValueError(
                f"generalize.methods must include Proposed-GT and name only {list(METHODS)}, "
                f"got {list(self.methods)}"
            )
