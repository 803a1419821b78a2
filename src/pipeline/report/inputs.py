"""What the report is built from: :class:`ReportInputs`, everything the report stage read
from disk (metrics, curves, runs, renders, settings and the robot experiment's outputs), and
:class:`Environment`, where and from what the run came. Both are plain dataclasses, filled by
:mod:`pipeline.report.loading` and :mod:`pipeline.report.environment` and read by
:func:`pipeline.report.build.build_report`; they are importable from :mod:`pipeline.report.build` too.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import pandas as pd

from pipeline.report.robot import RobotInputs


@dataclass(frozen=True)
class Environment:
    """Where and from what the run came."""

    commit: str
    """``git rev-parse HEAD``, or ``unknown``."""
    dirty: bool | None
    """Tracked files changed since the commit (``None``: unknown)."""
    versions: dict[str, str]
    """Package -> version (``not installed``)."""
    python: str
    platform: str
    generated: str
    """When the report was built (ISO 8601, UTC)."""


@dataclass
class ReportInputs:
    """Everything the report shows, read from disk by the stage."""

    training_object: str
    """``evaluate.object``: the object the CSDM was learned on."""
    objects: tuple[str, ...]
    """Every object the report covers (training object first, then ``generalize.objects``)."""
    alpha: float
    """``evaluate.alpha``: the alpha whose CSDMs Proposed uses."""
    learning: pd.DataFrame
    """Long table ``alpha, seed, episode, shape_error, protective_stops`` (``reports/mbrl``)."""
    metrics: dict[str, dict[str, Any]]
    """Object -> ``reports/metrics/<obj>.json`` (objects whose file exists)."""
    curves: dict[str, pd.DataFrame]
    """Object -> ``reports/curves/<obj>.csv``."""
    runs: dict[str, pd.DataFrame]
    """Object -> ``reports/runs/<obj>.parquet``."""
    first_actions: dict[str, pd.DataFrame] = field(default_factory=dict)
    """Object -> ``reports/first_actions/<obj>.csv``."""
    renders: dict[str, dict[str, bytes]] = field(default_factory=dict)
    """Object -> method -> PNG of the final shape (top and isometric views)."""
    params: dict[str, Any] = field(default_factory=dict)
    environment: Environment | None = None
    timings: dict[str, float] | None = None
    """``reports/timings.json`` (stage -> seconds), ``None`` when not written."""
    stages: tuple[str, ...] = ()
    """Stage names of ``dvc.lock`` (or the pipeline's own list)."""
    steps: int | None = None
    """T of the MBRL episodes, for labels."""
    inputs: list[tuple[str, str, str]] = field(default_factory=list)
    """``(path, required|optional, status)`` of every file the stage looked for."""
    missing: dict[str, list[str]] = field(default_factory=dict)
    """Section id -> lines saying which optional input was not there."""
    notes: dict[str, list[str]] = field(default_factory=dict)
    """Section id -> further lines of plain text (e.g. which renderer drew the shapes)."""
    robot: RobotInputs | None = None
    """The robot experiment's outputs (``None``: the robot stages were not looked for)."""
    planners: dict[str, Any] | None = None
    """``reports/metrics/planners.json`` (``None``: not written)."""
    experiments: dict[str, Any] | None = None
    """``reports/experiments.json``, the collected DVC experiments (``None``: none)."""
    sac_sweep: dict[str, Any] | None = None
    """``reports/sac/sweep.json``, MFRL-SAC's settings compared (``None``: not run)."""
    sac_curve: pd.DataFrame | None = None
    """``reports/sac/learning_curve.csv``, MFRL-SAC's training (``None``: not written)."""
    sac_snapshots: pd.DataFrame | None = None
    """``reports/sac/snapshots.csv``, its snapshot evaluations."""
    directreg: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Variant -> ``reports/directreg/<variant>.json``, DirectReg's validation scores (files that exist)."""
