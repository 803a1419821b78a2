"""``grind planners``: the final shape error of each planner against its sample budget K.

Only the planner varies: every run plans with Proposed-GT's deviation model (the simulator's
true, noise-free one), so a difference is the optimizer's and not the model's. For each
planner (random shooting, CEM, iCEM, MPPI), depth sampling (``fixed`` z or ``surface``
depths) and budget K, ``runs`` episodes of T steps on one object; run ``r`` of every
combination meets the same simulator noise and starts its planner from the same seed (common
random numbers, so the comparison across K and planners is paired). Each episode builds its
own MPC, so no optimizer state (iCEM's shifted elites, MPPI's shifted mean) crosses episodes.
Every combination keeps the ``mpc`` section's cost (stop price, finish rule), so
``random_shooting@fixed`` is the paper's optimizer and sampling, not the paper's whole
planner (that is ``make_mpc(..., paper=True)``).

Writes ``{planner: {K: {final_shape_error_mean, _std, _ci95, runs, seconds_per_plan_mean,
finals}}, "settings": {...}}``: the planner's plain name holds its runs under
``mpc.depth_sampling``, ``<planner>@<sampling>`` those under another sampling.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import typer

from pipeline.config import as_dict, check_range, load_section
from pipeline.console import console, progress
from pipeline.io.prepared import load_prepared
from pipeline.objects.prepared import PreparedObject
from pipeline.planning.mpc_config import MPCConfig
from pipeline.stages.command import TIMING_HELP, fail_cleanly, records_time

if TYPE_CHECKING:
    from pipeline.algorithms.policies import Decision, Policy
    from pipeline.sim.resistance import ResistanceModel
    from pipeline.types import Cloud

PLANNERS = ("random_shooting", "cem", "icem", "mppi")
"""The optimizers compared (:data:`pipeline.planning.optimizers.OPTIMIZERS`)."""
SAMPLINGS = ("fixed", "surface")
"""Depth samplings (:data:`pipeline.planning.mpc.DEPTH_SAMPLINGS`)."""


@dataclass(frozen=True)
class PlannersConfig:
    """params.yaml section ``planners``."""

    object: str = "A"
    """The object planned on."""
    budgets: tuple[int, ...] = (62, 125, 250, 500, 1000)
    """Sample budgets K: candidate sequences per planning step, over all of a planner's iterations."""
    planners: tuple[str, ...] = PLANNERS
    """Planners to compare: a name runs under every sampling of ``depth_samplings``;
    ``name@sampling`` under that sampling only."""
    depth_samplings: tuple[str, ...] = SAMPLINGS
    """Depth samplings a plain planner name runs under."""
    runs: int = 6
    """Runs per planner, sampling and budget."""
    steps: int = 40
    """T."""
    seed: int = 4000
    """Seed of the runs (simulator noise and planning)."""

    def validate(self) -> None:
        if not self.budgets or not self.planners or not self.depth_samplings:
            raise ValueError(
                "planners.budgets, planners.planners and planners.depth_samplings must not be empty"
            )
        for i, k in enumerate(self.budgets):
            check_range(f"planners.budgets[{i}]", k, 2, 1_000_000)
        if len(set(self.budgets)) != len(self.budgets):
            raise ValueError(f"planners.budgets must not repeat, got {list(self.budgets)}")
        bad = [s for s in self.depth_samplings if s not in SAMPLINGS]
        if bad:
            raise ValueError(f"planners.depth_samplings must name only {list(SAMPLINGS)}, got {bad}")
        for entry in self.planners:
            name, _, sampling = entry.partition("@")
            if name not in PLANNERS or (sampling and sampling not in SAMPLINGS):
                raise ValueError(
                    f"planners.planners entries are a planner of {list(PLANNERS)}, optionally "
                    f"@fixed or @surface; got {entry!r}"
                )
        if ("random_shooting", "fixed") not in self.combinations():
            raise ValueError(
                "planners.planners must run random_shooting with fixed sampling (the paper's planner, "
                "the reference)"
            )
        check_range("planners.runs", self.runs, 1, 10_000)
        check_range("planners.steps", self.steps, 1, 10_000)

    def combinations(self) -> list[tuple[str, str]]:
        """``(planner, sampling)`` pairs in the order given, each once."""
        out: list[tuple[str, str]] = []
        for entry in self.planners:
            name, _, sampling = entry.partition("@")
            for s in (sampling,) if sampling else self.depth_samplings:
                if (name, s) not in out:
                    out.append((name, s))
        return out


def result_key(planner: str, sampling: str, default_sampling: str) -> str:
    """``planner`` under the default sampling, else ``planner@sampling``."""
    return planner if sampling == default_sampling else f"{planner}@{sampling}"


def summarize_finals(finals: np.ndarray, seconds_per_plan: float, rng: np.random.Generator) -> dict[str, Any]:
    """One (planner, K) entry from its runs' final shape errors ``(runs,)``; ``rng`` draws the
    bootstrap of the mean's 95 % interval (:func:`pipeline.algorithms.statistics.bootstrap_ci`)."""
    from pipeline.algorithms.statistics import bootstrap_ci

    x = np.asarray(finals, dtype=np.float64)
    ok = x[np.isfinite(x)]
    ci = bootstrap_ci(x, rng)
    return {
        "final_shape_error_mean": float(ok.mean()) if ok.size else None,
        "final_shape_error_std": float(ok.std(ddof=1)) if ok.size > 1 else None,
        "final_shape_error_ci95": None if ci is None else [ci[0], ci[1]],
        "runs": int(x.size),
        "seconds_per_plan_mean": float(seconds_per_plan),
        "finals": [float(v) for v in x],
    }


class _TimedPolicy:
    """A policy that adds the wall time of each ``act`` to a running total."""

    def __init__(self, inner: Policy) -> None:
        self.inner = inner
        self.name = inner.name
        self.seconds = 0.0
        self.calls = 0

    def reset(self) -> None:
        self.inner.reset()

    def act(self, state: Cloud, rng: np.random.Generator) -> Decision:
        started = time.perf_counter()
        decision = self.inner.act(state, rng)
        self.seconds += time.perf_counter() - started
        self.calls += 1
        return decision


def compare_planners(
    obj: PreparedObject,
    cfg: PlannersConfig,
    mpc_cfg: MPCConfig,
    sim_cfg: ResistanceModel,
    on_episode: Callable[[str, int, int, float], None] | None = None,
) -> dict[str, Any]:
    """Run every (planner, sampling, K) ``cfg.runs`` times and summarise (the module's JSON).

    Run ``r`` meets simulator noise ``[seed, r]`` and plans from ``[seed, r, 1]`` whatever the
    planner. ``on_episode(key, K, r, final_error)`` is called as each episode ends.
    """
    from pipeline.algorithms import statistics
    from pipeline.algorithms.episode import run_episode
    from pipeline.algorithms.policies import MPCPolicy
    from pipeline.models.deviation import TrueDeviation
    from pipeline.planning.mpc_config import make_evaluator, make_mpc
    from pipeline.sim.simulator import make_simulator

    evaluator = make_evaluator(mpc_cfg, obj)
    deviation = TrueDeviation(sim_cfg)
    out: dict[str, Any] = {
        "settings": {
            "object": obj.name,
            "depth_sampling": mpc_cfg.depth_sampling,
            "reference": result_key("random_shooting", "fixed", mpc_cfg.depth_sampling),
            "runs": cfg.runs,
            "steps": cfg.steps,
            "budgets": list(cfg.budgets),
            "seed": cfg.seed,
            "horizon": mpc_cfg.horizon,
            "initial_shape_error": obj.initial_error,
        }
    }
    for planner, sampling in cfg.combinations():
        key = result_key(planner, sampling, mpc_cfg.depth_sampling)
        out[key] = {}
        for k in cfg.budgets:
            run_cfg = replace(mpc_cfg, optimizer=planner, n_samples=k, depth_sampling=sampling)
            finals, seconds, plans = [], 0.0, 0
            for r in range(cfg.runs):
                # A fresh MPC and optimizer per episode: nothing of one episode reaches the next.
                mpc = make_mpc(run_cfg, obj, 0.0, obj.initial_error, evaluator)  # alpha: no variance here
                policy = _TimedPolicy(MPCPolicy("Proposed-GT", mpc, deviation))
                sim = make_simulator(obj, sim_cfg, np.random.default_rng([cfg.seed, r]))
                episode = run_episode(sim, policy, cfg.steps, np.random.default_rng([cfg.seed, r, 1]))
                finals.append(float(episode.errors[-1]))
                seconds, plans = seconds + policy.seconds, plans + policy.calls
                if on_episode is not None:
                    on_episode(key, k, r, finals[-1])
            ci_rng = statistics.ci_rng(cfg.seed, key, str(k))  # independent of the order of the runs
            out[key][str(k)] = summarize_finals(np.asarray(finals), seconds / max(plans, 1), ci_rng)
    return out


def _number(value: float | None) -> str:
    return "—" if value is None else f"{value:.4f}"


def print_summary(data: dict[str, Any]) -> None:
    """Mean final error per planner and K, one line per planner."""
    settings = data["settings"]
    console.print(f"planners on {settings['object']}: mean final shape error (mm^2) by K")
    for key, by_k in data.items():
        if key == "settings":
            continue
        cells = "  ".join(f"K={k}: {_number(v['final_shape_error_mean'])}" for k, v in by_k.items())
        console.print(f"  {key:24s} {cells}", soft_wrap=True)


@fail_cleanly
@records_time("planners")
def command(
    params: Path = typer.Option(Path("params.yaml"), help="Params file."),
    clouds_dir: Path = typer.Option(Path("data/clouds"), help="Output folder of `grind prepare`."),
    out: Path = typer.Option(
        Path("reports/metrics/planners.json"), help="Final errors by planner and K (JSON)."
    ),
    timing: Path | None = typer.Option(None, help=TIMING_HELP),
) -> None:
    """Final shape error against the sample budget K for each planner, with Proposed-GT's model."""
    from pipeline import tracking
    from pipeline.io.atomic import write_json_atomic
    from pipeline.sim.resistance import ResistanceModel

    started = time.perf_counter()
    cfg = load_section(params, "planners", PlannersConfig)
    mpc_cfg = load_section(params, "mpc", MPCConfig)
    sim_cfg = load_section(params, "sim", ResistanceModel)
    obj = load_prepared(clouds_dir, cfg.object)
    config = {"planners": as_dict(cfg), "mpc": as_dict(mpc_cfg), "sim": as_dict(sim_cfg)}
    combos = cfg.combinations()
    with (
        tracking.stage_run("planners", f"planners-{obj.name}", config, {"object": obj.name}),
        progress() as bar,
    ):
        task = bar.add_task(f"planners {obj.name}", total=len(combos) * len(cfg.budgets) * cfg.runs)

        def on_episode(key: str, k: int, r: int, final: float) -> None:
            bar.update(task, advance=1, description=f"planners {obj.name}: {key} K={k} run {r + 1}")

        data = compare_planners(obj, cfg, mpc_cfg, sim_cfg, on_episode)
        for key, by_k in data.items():
            if key == "settings":
                continue
            for k, entry in by_k.items():
                mean = entry["final_shape_error_mean"]
                if mean is not None:  # one metric per planner, K as its step
                    tracking.log_step(f"final_shape_error_{key.replace('@', '_')}", mean, int(k))
    data["settings"]["elapsed_s"] = round(time.perf_counter() - started, 1)
    write_json_atomic(out, data)
    print_summary(data)
