"""``grind evaluate``: every method on the training object from the same initial shape.

Proposed, Proposed-surface (depths sampled from the surface) and Proposed-paper (the paper's
planner and cost) use the last two episodes' CSDM of each seed (6 runs); Random, Geometric and
Proposed-GT run 6 times too; run r of every method meets the same simulator noise. Writes
``reports/metrics/<object>.json`` (``dvc metrics show``), the mean/std curves as CSV
(``dvc plots show``) and every step of every run as parquet (for the report). Each (method,
run) is one MLflow run, open while its episode runs, its shape error logged step by step.
"""

from __future__ import annotations

import contextlib
import json
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import typer

from pipeline import tracking
from pipeline.config import as_dict, check_range, load_section
from pipeline.constants import OVERCUT_TOLERANCE_MM
from pipeline.errors import InputError
from pipeline.io.atomic import atomic_path, write_json_atomic
from pipeline.io.clouds import write_cloud
from pipeline.stages.common import TIMING_HELP, console, fail_cleanly, progress, records_time
from pipeline.stages.mbrl import MBRLConfig
from pipeline.stages.shared import (
    MPCConfig,
    PreparedObject,
    load_prepared,
    make_evaluator,
    make_mpc,
    make_simulator,
    run_tag,
)

if TYPE_CHECKING:
    import pandas as pd

    from pipeline.algorithms.episode import Episode
    from pipeline.algorithms.policies import Policy
    from pipeline.models.csdm import CSDM
    from pipeline.sim.resistance import ResistanceModel
    from pipeline.sim.simulator import GrindingSimulator

LogMetric = Callable[[str, float, int], None]
"""``log(name, value, step)``: one metric of one step, recorded as it happens."""

EpisodeRecord = Callable[[str, int], contextlib.AbstractContextManager[LogMetric]]
"""``record(method, r)`` opens the record of run ``r`` of a method (in the commands, an MLflow
run) for as long as its episode runs, and gives the :data:`LogMetric` into it."""


@contextlib.contextmanager
def no_record(method: str, r: int) -> Iterator[LogMetric]:
    """An :data:`EpisodeRecord` that keeps nothing (the default, for tests and notebooks)."""
    yield lambda name, value, step: None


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
class LoadedCSDM:
    model: CSDM
    source: str
    data_steps: int
    reference_error: float


def load_trained(
    models_dir: Path, seeds: tuple[int, ...], alpha: float, episodes_back: int
) -> list[LoadedCSDM]:
    """The CSDMs of the last ``episodes_back`` episodes of each seed.

    The final episode's comes from the MLflow registry by name and version (as
    ``grind mbrl`` recorded them); earlier ones from the local model folders. If the
    registry is unreachable the local copy of the final one is used, and that is said.
    """
    out = []
    for seed in seeds:
        folder = models_dir / run_tag(seed, alpha)
        info_path = folder / "registered.json"
        if not info_path.is_file():
            raise InputError("no trained CSDM here (run `grind mbrl` for this seed and alpha)", folder)
        info = json.loads(info_path.read_text(encoding="utf-8"))
        final = int(info["episode"])
        for episode in range(final - episodes_back + 1, final + 1):
            local = folder / f"episode_{episode:02d}"
            if not local.is_dir():
                raise InputError("CSDM model folder missing", local)
            source = str(local)
            if episode == final:
                uri = f"models:/{info['name']}/{info['version']}"
                try:
                    model = tracking.load_csdm(uri)
                    source = uri
                except Exception as exc:  # registry gone or moved: the local copy is the same model
                    console.print(f"evaluate: {uri} not loadable ({type(exc).__name__}); using {local}")
                    model = tracking.load_csdm(local)
            else:
                model = tracking.load_csdm(local)
            steps = int(info["data_steps"]) if episode == final else -1
            out.append(LoadedCSDM(model, source, steps, float(info["reference_error"])))
    return out


def build_policies(
    methods: tuple[str, ...],
    obj: PreparedObject,
    mpc_cfg: MPCConfig,
    sim_cfg: ResistanceModel,
    csdms: list[LoadedCSDM],
    runs: int,
    alpha: float,
) -> dict[str, list[Policy]]:
    """One policy per run and method; they share one cost evaluator (the target is the same)."""
    from pipeline.algorithms.policies import MPCPolicy, RandomPolicy
    from pipeline.models.deviation import TrueDeviation, ZeroDeviation

    evaluator = make_evaluator(mpc_cfg, obj)
    own = make_mpc(mpc_cfg, obj, alpha, obj.initial_error, evaluator)
    policies: dict[str, list[Policy]] = {}
    for m in methods:
        if m == "Random":
            policies[m] = [RandomPolicy(obj.lower, obj.upper, obj.target)] * runs
        elif m == "Geometric":
            policies[m] = [MPCPolicy(m, own, ZeroDeviation())] * runs
        elif m == "Proposed-GT":
            policies[m] = [MPCPolicy(m, own, TrueDeviation(sim_cfg))] * runs
        elif m in LEARNED:
            if len(csdms) != runs:
                raise InputError(f"{m} needs {runs} CSDMs, found {len(csdms)}")
            paper, sampling = m == "Proposed-paper", ("surface" if m == "Proposed-surface" else None)
            policies[m] = [
                MPCPolicy(
                    m, make_mpc(mpc_cfg, obj, alpha, c.reference_error, evaluator, paper, sampling), c.model
                )
                for c in csdms
            ]
    return policies


def evaluate_object(
    obj: PreparedObject,
    methods: tuple[str, ...],
    mpc_cfg: MPCConfig,
    sim_cfg: ResistanceModel,
    csdms: list[LoadedCSDM],
    runs: int,
    steps: int,
    alpha: float,
    seed: int,
    margin: float,
    label: str,
    record: EpisodeRecord = no_record,
    overcut_tolerance_mm: float = OVERCUT_TOLERANCE_MM,
) -> tuple[dict[str, Any], Any, Any, dict[str, list[Episode]]]:
    """Run all methods on one object and summarise; returns (metrics, curves, steps, episodes).

    Run ``r`` of every method meets simulator ``r``'s noise. Each run is recorded by
    ``record(method, r)`` while it runs: ``shape_error`` at t = 0..T as each step ends, then
    ``final_shape_error`` and ``protective_stops``. Over-cuts deeper than
    ``overcut_tolerance_mm`` count as ruining the part.
    """
    from pipeline.algorithms.episode import run_episode
    from pipeline.algorithms.evaluation import summarize

    policies = build_policies(methods, obj, mpc_cfg, sim_cfg, csdms, runs, alpha)

    def make_sim(r: int):
        return make_simulator(obj, sim_cfg, np.random.default_rng([seed, r]))

    def plan_rng(method: str, r: int) -> np.random.Generator:
        return np.random.default_rng([seed, r, 1 + methods.index(method)])

    total = sum(len(p) for p in policies.values()) * steps
    episodes: dict[str, list[Episode]] = {m: [] for m in policies}
    with progress() as bar:
        task = bar.add_task(f"{label} {obj.name}", total=total)
        done = 0
        for method, policy_runs in policies.items():
            for r, policy in enumerate(policy_runs):
                bar.update(task, description=f"{label} {obj.name}: {method} run {r + 1}")
                sim = make_sim(r)
                with record(method, r) as log:
                    log("shape_error", sim.shape_error(), 0)

                    def on_step(
                        t: int, base: int = done, sim: GrindingSimulator = sim, log: LogMetric = log
                    ) -> None:
                        bar.update(task, completed=base + t)
                        log("shape_error", sim.shape_error(), t)  # = the step's own, just computed

                    e = run_episode(sim, policy, steps, plan_rng(method, r), on_step)
                    log("final_shape_error", float(e.errors[-1]), 0)
                    log("protective_stops", float(e.steps["protective_stop"].sum()), 0)
                episodes[method].append(e)
                done += steps
    learned = max((c.data_steps for c in csdms), default=0)
    data_steps = dict.fromkeys(LEARNED, learned)
    metrics, curves, table = summarize(
        episodes, margin, data_steps, overcut_tolerance_mm=overcut_tolerance_mm, seed=seed
    )
    metrics["object"] = obj.name
    metrics["initial_shape_error"] = float(episodes[methods[0]][0].errors[0])
    return metrics, curves, table, episodes


def first_actions(
    policies: dict[str, list[Policy]], obj: PreparedObject, n: int, seed: int, methods: tuple[str, ...]
) -> pd.DataFrame:
    """The first plane chosen in ``n`` independent plannings from the initial shape.

    Proposed cycles through its CSDMs. Returns columns ``method, roll, pitch, z``.
    """
    import pandas as pd

    rows = []
    chosen = [m for m in methods if m in policies and m in ("Geometric", "Proposed")]
    with progress() as bar:
        task = bar.add_task(f"first-step plannings on {obj.name}", total=n * len(chosen))
        for m in chosen:
            for i in range(n):
                policy = policies[m][i % len(policies[m])]
                policy.reset()  # independent plannings: no warm start from the last one
                a = policy.act(obj.initial, np.random.default_rng([seed, 7, i])).action
                rows.append({"method": m, "roll": a[0], "pitch": a[1], "z": a[2]})
                bar.advance(task)
    return pd.DataFrame(rows, columns=["method", "roll", "pitch", "z"])


def mlflow_record(stage: str, obj_name: str, config: dict[str, Any], seed: int) -> EpisodeRecord:
    """An :data:`EpisodeRecord` that makes each (method, run) an MLflow run of the stage's
    experiment, open while its episode runs."""

    @contextlib.contextmanager
    def record(method: str, r: int) -> Iterator[LogMetric]:
        tags = {"object": obj_name, "method": method, "seed": str(seed + r), "run": str(r)}
        with tracking.stage_run(stage, f"{stage}-{obj_name}-{method}-run{r}", config, tags):
            yield tracking.log_step

    return record


def write_outputs(
    metrics: dict[str, Any],
    curves: Any,
    table: Any,
    episodes: dict[str, list[Episode]],
    metrics_out: Path,
    curves_out: Path,
    runs_out: Path,
    shapes_dir: Path,
) -> None:
    """Curves CSV, runs parquet, the first run's final cloud per method, then the metrics."""
    for method, eps in episodes.items():
        write_cloud(shapes_dir / f"{method}.ply", eps[0].final_cloud)
    with atomic_path(curves_out) as tmp:
        curves.to_csv(tmp, index=False)
    with atomic_path(runs_out) as tmp:
        table.to_parquet(tmp, index=False)
    write_json_atomic(metrics_out, metrics)


def print_summary(metrics: dict[str, Any]) -> None:
    """The headline numbers, one line per method."""
    console.print(
        f"{metrics['object']}: reference line {metrics['reference_line']:.4f} "
        f"(start {metrics['initial_shape_error']:.4f})"
    )
    for m, v in metrics.items():
        if not isinstance(v, dict):
            continue
        p, w = v["p_value_vs_proposed"], v["p_value_wilcoxon_vs_proposed"]
        rate = v["t1_prediction_error_rate_pct_mean"]
        console.print(
            f"  {m:12s} final {v['final_shape_error_mean']:.4f} ± {v['final_shape_error_std'] or 0:.4f}"
            f"  steps-to-ref {v['steps_to_reference_mean']:.1f}"
            f"  p={'—' if p is None else f'{p:.2g}'} (Wilcoxon {'—' if w is None else f'{w:.2g}'})"
            f"  t1 rate {'—' if rate is None else f'{rate:.2f} %'}"
            f"  t1 |dz| {v['t1_deviation_mm_mean']:.2f} mm  data {v['data_steps']}",
            soft_wrap=True,
        )


@fail_cleanly
@records_time("evaluate")
def command(
    params: Path = typer.Option(Path("params.yaml"), help="Params file."),
    clouds_dir: Path = typer.Option(Path("data/clouds"), help="Output folder of `grind prepare`."),
    models_dir: Path = typer.Option(
        Path("models/csdm/A"), help="Folder of the mbrl outputs (one per seed and alpha)."
    ),
    metrics_out: Path = typer.Option(Path("reports/metrics/A.json"), help="Metrics JSON."),
    curves_out: Path = typer.Option(Path("reports/curves/A.csv"), help="Per-step mean/std curves."),
    runs_out: Path = typer.Option(Path("reports/runs/A.parquet"), help="Every step of every run."),
    shapes_dir: Path = typer.Option(Path("reports/shapes/A"), help="Final cloud of each method (first run)."),
    first_actions_out: Path = typer.Option(
        Path("reports/first_actions/A.csv"), help="First planes of repeated plannings from the initial shape."
    ),
    headline_dir: Path | None = typer.Option(None, help="Headline metrics, one JSON per method (for DVC)."),
    timing: Path | None = typer.Option(None, help=TIMING_HELP),
) -> None:
    """Compare Random, Geometric, Proposed, Proposed-paper and Proposed-GT on the training object."""
    from pipeline.sim.resistance import ResistanceModel

    started = time.perf_counter()
    cfg = load_section(params, "evaluate", EvaluateConfig)
    mbrl_cfg = load_section(params, "mbrl", MBRLConfig)
    mpc_cfg = load_section(params, "mpc", MPCConfig)
    sim_cfg = load_section(params, "sim", ResistanceModel)
    obj = load_prepared(clouds_dir, cfg.object)
    per_seed = max(1, cfg.runs // len(mbrl_cfg.seeds))
    learned = set(LEARNED) & set(cfg.methods)
    if learned and (cfg.runs % len(mbrl_cfg.seeds) or per_seed > mbrl_cfg.n_episodes):
        raise InputError(
            f"evaluate.runs = {cfg.runs} must be a multiple of the {len(mbrl_cfg.seeds)} seeds of "
            f"mbrl.seeds and at most {len(mbrl_cfg.seeds)} x mbrl.n_episodes = "
            f"{len(mbrl_cfg.seeds) * mbrl_cfg.n_episodes} "
            "(Proposed uses the last runs / seeds episodes' CSDMs of each seed)",
            params,
        )
    csdms = load_trained(models_dir, mbrl_cfg.seeds, cfg.alpha, per_seed) if learned else []
    config = {
        "evaluate": as_dict(cfg),
        "mpc": as_dict(mpc_cfg),
        "sim": as_dict(sim_cfg),
        "mbrl.seeds": mbrl_cfg.seeds,
    }
    metrics, curves, table, episodes = evaluate_object(
        obj, cfg.methods, mpc_cfg, sim_cfg, csdms, cfg.runs, cfg.steps, cfg.alpha, cfg.seed,
        cfg.reference_margin, "evaluate", mlflow_record("evaluate", obj.name, config, cfg.seed),
        overcut_tolerance_mm=cfg.overcut_tolerance_mm,
    )  # fmt: skip
    if cfg.first_step_plannings:
        policies = build_policies(cfg.methods, obj, mpc_cfg, sim_cfg, csdms, cfg.runs, cfg.alpha)
        table_first = first_actions(policies, obj, cfg.first_step_plannings, cfg.seed, cfg.methods)
        with atomic_path(first_actions_out) as tmp:
            table_first.to_csv(tmp, index=False)
    metrics["elapsed_s"] = round(time.perf_counter() - started, 1)
    write_outputs(metrics, curves, table, episodes, metrics_out, curves_out, runs_out, shapes_dir)
    if headline_dir is not None:
        from pipeline.io.headline import write_headline

        write_headline(headline_dir, metrics)
    print_summary(metrics)
