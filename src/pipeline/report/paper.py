"""The paper's numbers, as data, each with where in the paper it comes from.

Sources: Hachimine, Morimoto and Matsubara, "Learning to Shape by Grinding" (IEEE RA-L,
arXiv 2308.02150), its LaTeX source in ``shared/paper/`` (tables) and its project page's
plots as read off in ``shared/paper/README.md`` (approximate values, marked ``approx``).
Figure and table numbers are the paper's, counted from its LaTeX source.
The report sets our numbers beside these; our simulator is ours, so it compares orderings
and ratios, not absolute values.
"""

from __future__ import annotations

from dataclasses import dataclass, field

PAPER = "Hachimine et al., Learning to Shape by Grinding (IEEE RA-L, arXiv 2308.02150)"


@dataclass(frozen=True)
class Reading:
    """One number of the paper: ``value ± std`` from a table, or a value (or range) read off a plot."""

    value: float
    std: float | None = None
    high: float | None = None
    """Upper end when the plot gives only a range (``value`` is then the lower end)."""
    approx: bool = False
    """Read off a plot rather than printed in a table."""
    printed: str | None = None
    """The table's own text where a float would drop its trailing zeros (``5.10 ± 2.32``)."""

    @property
    def mid(self) -> float:
        """The value, or the middle of the range."""
        return self.value if self.high is None else 0.5 * (self.value + self.high)

    def text(self) -> str:
        """``16.6 ± 2.7``, ``≈0.97`` or ``≈1.2–1.4``."""
        if self.printed is not None:
            return self.printed
        if self.high is not None:
            return f"≈{self.value}–{self.high}"
        if self.approx:
            return f"≈{self.value}"
        return f"{self.value}" if self.std is None else f"{self.value} ± {self.std}"


def _t(value: float, std: float, printed: str | None = None) -> Reading:
    return Reading(value, std, printed=printed)


def _a(value: float, high: float | None = None) -> Reading:
    return Reading(value, None, high, approx=True)


# --- Table I: simulation, Object A, t = 1, six runs each -------------------------------------

SIM_T1_SOURCE = "Table I (simulation, Object A, t = 1, 6 runs, paired t-tests)"
SIM_T1_RATE_PCT: dict[str, Reading] = {
    "Geometric": _t(16.6, 2.7),
    "DirectReg-S": _t(25.1, 2.5),
    "DirectReg-M": _t(20.0, 2.3),
    "DirectReg-L": _t(13.1, 2.2),
    "Proposed": _t(0.16, 0.3),
}
"""Shape-prediction error rate ``|d_CD(s_hat_1, tgt) - d_CD(s_1, tgt)| / d_CD(s_1, tgt) * 100``, %."""
SIM_T1_DEVIATION_MM: dict[str, Reading] = {
    "Geometric": _t(7.0, 1.8),
    "DirectReg-S": _t(5.2, 2.2),
    "DirectReg-M": _t(5.2, 2.7),
    "DirectReg-L": _t(3.5, 1.8),
    "Proposed": _t(2.1, 0.76),
}
"""Cutting-surface deviation ``|dz|`` at t = 1, mm."""

# --- Table III: real robot, Object A, t = 1 (for reference) ----------------------------------

REAL_T1_SOURCE = "Table III (real robot, Object A, t = 1)"
REAL_T1_RATE_PCT: dict[str, Reading] = {
    "Geometric": _t(27.0, 5.37),
    "Proposed": _t(5.10, 2.32, printed="5.10 ± 2.32"),
}
REAL_T1_DEVIATION_MM: dict[str, Reading] = {
    "Geometric": _t(6.85, 1.30, printed="6.85 ± 1.30"),
    "Proposed": _t(1.37, 1.86),
}

# --- Table II: real robot, steps to the reference line ---------------------------------------

REAL_STEPS_SOURCE = "Table II (real robot, steps to the reference line, paired t-tests p < 0.05)"
REAL_STEPS_TO_REFERENCE: dict[str, dict[str, Reading]] = {
    "A": {"Geometric": _t(27.3, 1.9), "Proposed": _t(20.0, 3.1)},
    "B": {"Geometric": _t(16.7, 2.5), "Proposed": _t(13.0, 2.0)},
    "C": {"Geometric": _t(14.0, 2.3), "Proposed": _t(9.7, 1.4)},
}


# --- Figs. 7-10: simulation task performance, read off the project page's plots --------------


@dataclass(frozen=True)
class TaskReadout:
    """One object's simulation task-performance plot, read off by eye (shape error in mm^2)."""

    start: Reading
    reference: Reading
    final: dict[str, Reading] = field(default_factory=dict)
    """Final (t = 40) shape error per method, where the plot lets one read it."""
    notes: dict[str, str] = field(default_factory=dict)
    """What the plot shows for a method whose final value cannot be read."""
    gt_steps_to_reference: Reading | None = None


SIM_TASK_SOURCE = (
    "Figs. 7-9 as plotted on the project page (simulation, 40 steps; read off by eye, shared/paper/README.md)"
)
SIM_TASK: dict[str, TaskReadout] = {
    "A": TaskReadout(
        start=_a(1.49),
        reference=_a(1.0),
        final={
            "Proposed-GT": _a(0.91),
            "Proposed": _a(0.97),
            "Geometric": _a(1.2, 1.4),
            "Random": _a(1.2, 1.4),
            "DirectReg-S": _a(1.2, 1.4),
            "DirectReg-M": _a(1.2, 1.4),
        },
        notes={
            "DirectReg-L": "between DirectReg-M and Proposed",
            "MFRL-SAC": "between DirectReg-M and Proposed",
        },
        gt_steps_to_reference=_a(20.0),
    ),
    "B": TaskReadout(
        start=_a(2.33),
        reference=_a(1.71),
        final={"Proposed-GT": _a(1.60), "Proposed": _a(1.69)},
        notes={"Geometric": "stays near the start for 17 steps (protective stops)"},
    ),
    "C": TaskReadout(
        start=_a(2.03),
        reference=_a(1.56),
        final={"Proposed-GT": _a(1.48), "Proposed": _a(1.53)},
        notes={"Geometric": "barely moves from the start"},
    ),
}

FIRST_ACTION_SOURCE = "Fig. 14 (real robot, Object A, 600 plannings of the first step)"
FIRST_ACTION_CLAIM = "Proposed selects a smaller depth z and larger roll and pitch than Geometric"
LEARNING_SOURCE = "Fig. 6 (simulation, Object A, mean and std over 3 initial data sets)"
LEARNING_CLAIM = "the shape error after T steps falls over the episodes (alpha = 3.0)"
PROPOSED_NEAR_GT_FRACTION = 0.10
"""Proposed's final error within this fraction of Proposed-GT's: the paper's plots give
+6.6 % (A), +5.6 % (B), +3.4 % (C)."""

# --- Section VII: the real robot (Figs. 10-13 and the project page's plot) ------------------

REAL_STEPS_NOTE = "Geometric and Proposed only; 6 runs per object"
REAL_T1_NOTE = "6 runs per method from the same initial shape"
REAL_TASK_SOURCE = (
    "Fig. 11 (a) as plotted on the project page (real robot, Object A, 30 steps; read off by eye, "
    "shared/paper/README.md)"
)
REAL_TASK: dict[str, TaskReadout] = {
    "A": TaskReadout(
        start=_a(3.5),
        reference=_a(1.68),
        final={"Proposed": _a(1.35), "Geometric": _a(1.45), "Random": _a(2.1)},
    ),
}
"""The real robot's task performance (shape error as the sensor sees it, mm^2); B and C
(Figs. 12-13) are not read off."""
REAL_LEARNING_SOURCE = "Fig. 10 (real robot, Object A, mean and std over 3 initial data sets, alpha = 12)"
REAL_INPUTS = ("V_geom", "w", "h", "d", "roll", "pitch")
"""The robot CSDM's inputs (section VII-B): removal volume, the removal shape's bounding box, roll, pitch."""
REAL_REFERENCE_MARGIN = 0.15
"""The reference line lies 15 % above Proposed's mean final error (section VII-C: no ground truth)."""
