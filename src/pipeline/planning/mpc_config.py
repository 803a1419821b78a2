"""params.yaml section ``mpc`` and the MPC built from it for one object.

The config is imported by every method stage to build its ``--help``: the builders import what
they build (numba, torch, SciPy) inside, when a command runs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from pipeline.config import check_range

if TYPE_CHECKING:
    from pipeline.objects.prepared import PreparedObject
    from pipeline.planning.mpc import MPC
    from pipeline.planning.optimizers import Optimizer
    from pipeline.planning.rollout import RolloutEvaluator


@dataclass(frozen=True)
class MPCConfig:
    """params.yaml section ``mpc``."""

    optimizer: str = "random_shooting"
    """``random_shooting`` (the paper), ``cem``, ``icem`` or ``mppi``."""
    n_samples: int = 1000
    """K: candidate sequences per planning step."""
    horizon: int = 5
    """H: planning horizon."""
    overcut_penalty: float = 1000.0
    """Cost of a step whose predicted plane cuts the target."""
    stop_price: float = 1.0
    """Safety price of one protective stop, in units of the shape error (mm^2; ours), paid once
    per expected stop (:mod:`pipeline.planning.cost`)."""
    stop_cost: str = "survival"
    """How the expected stop cost weighs the horizon: ``survival`` (a step counts with the
    probability that no stop came before it, a stopped branch holds its shape) or ``expected``
    (each step priced alone, the later steps assuming the cut went through)."""
    execute_first_cut: bool = True
    """Execute the best sequence from its first plane that removes material (ours; the paper
    executes its first plane, which may touch nothing)."""
    depth_sampling: str = "fixed"
    """``fixed``: a candidate's third component is z, drawn from the object's z range (the
    paper); ``surface`` (ours): a fraction of the way from the current or predicted shape's
    highest point along the plane normal down to ``depth_margin_mm`` below the target's, so
    every plane touches material and none is drawn where it can only over-cut."""
    depth_margin_mm: float = 0.5
    """``surface`` only: how far below the target's highest point along the normal a plane may
    be commanded, mm, as ``prepare.z_margin_mm`` extends the fixed range below the deepest plane
    touching the target. 3 mm (the largest deviation below the default cell's force limit) drew
    two thirds of the late candidates where they over-cut, and ended 10 % higher (Proposed-GT)."""
    finish_improvement_mm2: float = 0.002
    """The part is finished when no candidate lowers the predicted shape error by more (mm^2)."""
    beta: float = 0.0
    """Variance reduction factor of eta (paper, eq. 7)."""
    cem_iterations: int = 4
    """CEM: populations per planning step."""
    cem_elite_frac: float = 0.1
    """CEM: fraction of each population kept as elites."""
    icem_iterations: int = 4
    """iCEM: populations per planning step (sizes shrinking by ``icem_decay``, summing to K)."""
    icem_elite_frac: float = 0.1
    """iCEM: elites as a fraction of the first population."""
    icem_keep_elites_frac: float = 0.3
    """iCEM: fraction of the elites carried to the next iteration and, shifted, to the next step."""
    icem_noise_beta: float = 2.0
    """iCEM: colour of the sampling noise along the horizon, power ~ 1 / f^beta (0 white, 2 red)."""
    icem_decay: float = 1.25
    """iCEM: population decay gamma, population i ~ gamma^-i."""
    mppi_iterations: int = 2
    """MPPI: weighted-mean updates per planning step (K - 1 candidates split over them)."""
    mppi_temperature: float = 1.0
    """MPPI: lambda in units of the population's cost spread (10th percentile above the minimum)."""
    mppi_noise_std_frac: float = 0.25
    """MPPI: std of the Gaussian perturbations as a fraction of the bounds' width."""
    backend: str = "auto"
    """Cost implementation: ``auto``, ``fast`` (compiled CPU) or ``torch`` (brute force, GPU)."""

    def validate(self) -> None:
        if self.optimizer not in ("random_shooting", "cem", "icem", "mppi"):
            raise ValueError(
                f"mpc.optimizer must be random_shooting, cem, icem or mppi, got {self.optimizer!r}"
            )
        if self.backend not in ("auto", "fast", "torch"):
            raise ValueError(f"mpc.backend must be auto, fast or torch, got {self.backend!r}")
        check_range("mpc.n_samples", self.n_samples, 2, 1_000_000)
        check_range("mpc.horizon", self.horizon, 1, 100)
        check_range("mpc.overcut_penalty", self.overcut_penalty, 0.0)
        check_range("mpc.stop_price", self.stop_price, 0.0)
        if self.stop_cost not in ("expected", "survival"):
            raise ValueError(f"mpc.stop_cost must be expected or survival, got {self.stop_cost!r}")
        if self.depth_sampling not in ("fixed", "surface"):
            raise ValueError(f"mpc.depth_sampling must be fixed or surface, got {self.depth_sampling!r}")
        check_range("mpc.depth_margin_mm", self.depth_margin_mm, 0.0, 100.0)
        check_range("mpc.finish_improvement_mm2", self.finish_improvement_mm2, 0.0)
        check_range("mpc.cem_iterations", self.cem_iterations, 1, 100)
        check_range("mpc.cem_elite_frac", self.cem_elite_frac, 1e-6, 1.0)
        check_range("mpc.icem_iterations", self.icem_iterations, 1, 100)
        check_range("mpc.icem_elite_frac", self.icem_elite_frac, 1e-6, 1.0)
        check_range("mpc.icem_keep_elites_frac", self.icem_keep_elites_frac, 0.0, 1.0)
        check_range("mpc.icem_noise_beta", self.icem_noise_beta, 0.0, 10.0)
        check_range("mpc.icem_decay", self.icem_decay, 1.0, 10.0)
        check_range("mpc.mppi_iterations", self.mppi_iterations, 1, 100)
        check_range("mpc.mppi_temperature", self.mppi_temperature, 1e-6, 1e6)
        check_range("mpc.mppi_noise_std_frac", self.mppi_noise_std_frac, 1e-6, 10.0)


def make_evaluator(cfg: MPCConfig, obj: PreparedObject) -> RolloutEvaluator:
    """The cost of the MPC for an object's target."""
    from pipeline.planning.rollout import RolloutEvaluator

    return RolloutEvaluator(
        obj.target, cfg.overcut_penalty, cfg.backend, stop_price=cfg.stop_price, stop_cost=cfg.stop_cost
    )


def planner_options(
    cfg: MPCConfig, paper: bool = False, finish: bool = True, sampling: str | None = None
) -> dict[str, Any]:
    """The MPC's keyword options from the ``mpc`` section; ``paper``: the paper's planner and
    cost exactly (z from the fixed range, no stop term, never finished, the first plane
    executed), whatever the section says; ``finish=False``: never call a part finished (a cell's
    session runs its T steps); ``sampling``: this depth sampling instead of the section's."""
    if paper:
        return {
            "depth_sampling": "fixed",
            "price_stops": False,
            "finish_improvement": None,
            "first_cut": False,
        }
    return {
        "depth_sampling": sampling or cfg.depth_sampling,
        "depth_margin": cfg.depth_margin_mm,
        "price_stops": True,
        "finish_improvement": cfg.finish_improvement_mm2 if finish else None,
        "first_cut": cfg.execute_first_cut,
    }


def make_optimizer_from(cfg: MPCConfig, paper: bool = False) -> Optimizer:
    """The ``mpc`` section's optimizer at its budget; ``paper``: random shooting (the paper's)."""
    from pipeline.planning.optimizers import make_optimizer

    return make_optimizer(
        "random_shooting" if paper else cfg.optimizer, cfg.n_samples, cfg.cem_iterations, cfg.cem_elite_frac,
        icem_iterations=cfg.icem_iterations, icem_elite_frac=cfg.icem_elite_frac,
        icem_keep_elites_frac=cfg.icem_keep_elites_frac, icem_noise_beta=cfg.icem_noise_beta,
        icem_decay=cfg.icem_decay, mppi_iterations=cfg.mppi_iterations,
        mppi_temperature=cfg.mppi_temperature, mppi_noise_std_frac=cfg.mppi_noise_std_frac,
    )  # fmt: skip


def make_mpc(
    cfg: MPCConfig,
    obj: PreparedObject,
    alpha: float,
    reference_error: float,
    evaluator: RolloutEvaluator | None = None,
    paper: bool = False,
    sampling: str | None = None,
) -> MPC:
    """The MPC for an object; ``reference_error`` is d_CD(s_L_init, s_L_target) of the CSDM's
    shape; ``paper``: the paper's planner and cost (:func:`planner_options`, random shooting);
    ``sampling``: a depth sampling other than the section's."""
    from pipeline.planning.mpc import MPC

    ev = evaluator or make_evaluator(cfg, obj)
    return MPC(
        ev, make_optimizer_from(cfg, paper), obj.lower, obj.upper, cfg.horizon, alpha, cfg.beta,
        reference_error, **planner_options(cfg, paper, sampling=sampling),
    )  # fmt: skip
