"""Configs and builders the method stages share (collect, mbrl, evaluate, generalize).

Each params section is a frozen dataclass with a docstring per field; the builders turn a
config plus prepared data into runtime objects (simulator, MPC), in the CLI layer only.

The configs are imported by every method stage to build its ``--help``: the builders import
what they build (scikit-learn, torch, numba, SciPy) inside, when a command runs.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from pipeline.config import check_range
from pipeline.errors import InputError
from pipeline.io.clouds import read_cloud
from pipeline.io.metadata import read_meta
from pipeline.types import Cloud, FloatArray

if TYPE_CHECKING:
    from pipeline.planning.mpc import MPC
    from pipeline.planning.rollout import RolloutEvaluator
    from pipeline.sim.resistance import ResistanceModel
    from pipeline.sim.simulator import GrindingSimulator


@dataclass(frozen=True)
class MPCConfig:
    """params.yaml section ``mpc``."""

    optimizer: str = "random_shooting"
    """``random_shooting`` (the paper) or ``cem``."""
    n_samples: int = 1000
    """K: candidate sequences per planning step."""
    horizon: int = 5
    """H: planning horizon."""
    overcut_penalty: float = 1000.0
    """Cost of a step whose predicted plane cuts the target."""
    stop_penalty: float = 1000.0
    """Cost of a step per unit of predicted protective-stop probability (ours; 0 turns it off)."""
    beta: float = 0.0
    """Variance reduction factor of eta (paper, eq. 7)."""
    cem_iterations: int = 4
    """CEM: populations per planning step."""
    cem_elite_frac: float = 0.1
    """CEM: fraction of each population kept as elites."""
    backend: str = "auto"
    """Cost implementation: ``auto``, ``fast`` (compiled CPU) or ``torch`` (brute force, GPU)."""

    def validate(self) -> None:
        if self.optimizer not in ("random_shooting", "cem"):
            raise ValueError(f"mpc.optimizer must be random_shooting or cem, got {self.optimizer!r}")
        if self.backend not in ("auto", "fast", "torch"):
            raise ValueError(f"mpc.backend must be auto, fast or torch, got {self.backend!r}")
        check_range("mpc.n_samples", self.n_samples, 2, 1_000_000)
        check_range("mpc.horizon", self.horizon, 1, 100)
        check_range("mpc.overcut_penalty", self.overcut_penalty, 0.0)
        check_range("mpc.stop_penalty", self.stop_penalty, 0.0)
        check_range("mpc.cem_iterations", self.cem_iterations, 1, 100)
        check_range("mpc.cem_elite_frac", self.cem_elite_frac, 1e-6, 1.0)


def _default_stop_c() -> float:
    """:data:`pipeline.models.stop.DEFAULT_C`, read when a config is built (that module imports
    scikit-learn, which ``--help`` must not)."""
    from pipeline.models.stop import DEFAULT_C

    return DEFAULT_C


@dataclass(frozen=True)
class CSDMConfig:
    """params.yaml section ``csdm``."""

    inputs: tuple[str, ...] = ("V_geom", "roll")
    """Input columns: simulation ``[V_geom, roll]``; real robot ``[V_geom, w, h, d, roll, pitch]``."""
    n_restarts: int = 1
    """Restarts of the GP marginal-likelihood optimiser per fit."""
    stop_c: float = field(default_factory=_default_stop_c)
    """Inverse L2 strength of the logistic protective-stop model (larger: a sharper boundary
    from fewer stops)."""

    def validate(self) -> None:
        from pipeline.models.csdm import INPUT_COLUMNS

        bad = [name for name in self.inputs if name not in INPUT_COLUMNS]
        if bad or not self.inputs:
            raise ValueError(
                f"csdm.inputs must name columns of {list(INPUT_COLUMNS)}, got {list(self.inputs)}"
            )
        check_range("csdm.n_restarts", self.n_restarts, 0, 50)
        check_range("csdm.stop_c", self.stop_c, 1e-6, 1e6)


@dataclass(frozen=True)
class PreparedObject:
    """An object's clouds and action bounds, as ``grind prepare`` wrote them."""

    name: str
    initial: Cloud
    target: Cloud
    lower: FloatArray
    upper: FloatArray
    meta: dict[str, Any]

    @property
    def initial_error(self) -> float:
        """``d_CD(initial, target)``, mm^2."""
        from pipeline.geometry import chamfer

        return float(chamfer(self.initial, self.target))


def load_prepared(clouds_dir: Path, name: str) -> PreparedObject:
    """Read ``<clouds_dir>/<name>/{initial.ply, target.ply, meta.json}``."""
    folder = Path(clouds_dir) / name
    meta = read_meta(folder / "meta.json")
    try:
        lower = np.asarray(meta["action_bounds"]["lower"], dtype=np.float64)
        upper = np.asarray(meta["action_bounds"]["upper"], dtype=np.float64)
    except (KeyError, TypeError, ValueError):
        raise InputError("no valid action_bounds (re-run `grind prepare`)", folder / "meta.json") from None
    if lower.shape != (3,) or upper.shape != (3,) or not np.all(lower < upper):
        raise InputError("action_bounds must be two lists of 3 with lower < upper", folder / "meta.json")
    initial = read_cloud(folder / "initial.ply")
    target = read_cloud(folder / "target.ply")
    return PreparedObject(name, initial, target, lower, upper, meta)


def make_simulator(
    obj: PreparedObject, model: ResistanceModel, rng: np.random.Generator
) -> GrindingSimulator:
    from pipeline.sim.simulator import GrindingSimulator

    return GrindingSimulator(obj.initial, obj.target, model, rng)


def make_evaluator(cfg: MPCConfig, obj: PreparedObject) -> RolloutEvaluator:
    """The cost of the MPC for an object's target."""
    from pipeline.planning.rollout import RolloutEvaluator

    return RolloutEvaluator(obj.target, cfg.overcut_penalty, cfg.backend, stop_penalty=cfg.stop_penalty)


def make_mpc(
    cfg: MPCConfig,
    obj: PreparedObject,
    alpha: float,
    reference_error: float,
    evaluator: RolloutEvaluator | None = None,
) -> MPC:
    """The MPC for an object; ``reference_error`` is d_CD(s_L_init, s_L_target) of the CSDM's shape."""
    from pipeline.planning.mpc import MPC
    from pipeline.planning.optimizers import make_optimizer

    optimizer = make_optimizer(cfg.optimizer, cfg.n_samples, cfg.cem_iterations, cfg.cem_elite_frac)
    ev = evaluator or make_evaluator(cfg, obj)
    return MPC(ev, optimizer, obj.lower, obj.upper, cfg.horizon, alpha, cfg.beta, reference_error)


def generators(seed: int | tuple[int, ...] | list[int], n: int) -> list[np.random.Generator]:
    """``n`` independent generators from one seed (numpy's SeedSequence.spawn)."""
    return [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(n)]


def run_tag(seed: int, alpha: float) -> str:
    """``seed0-alpha3.0``: the folder name of one (seed, alpha) pair, as dvc.yaml writes it."""
    return f"seed{seed}-alpha{float(alpha)}"


def registry_alias(seed: int, alpha: float) -> str:
    """``seed0-alpha3p0``: :func:`run_tag` as an MLflow alias (letters, digits, ``_``, ``-``)."""
    return run_tag(seed, alpha).replace(".", "p")
