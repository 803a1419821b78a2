"""``grind robot-evaluate``: the paper's robot evaluation (section VII) on the virtual robot cell.

On the training object: Random, Geometric and Proposed (the last two episodes' six-input CSDM
of each seed), and Proposed-2in (the same with the two-input CSDM, ours); on another object
the final CSDM of each seed, twice. Every run is a session on a fresh workpiece, written as a
bag and ingested; the shape error is measured from the scans (the registered scan against the
target as the sensor sees it) and the deviations come from the ingested step table. Run ``r``
of every method meets the same cell noise. The reference line lies ``robot.reference_margin``
above Proposed's mean final error (a real cell has no ground truth, so no Proposed-GT).
Writes the metrics (same per-method keys as the simulation's, plus ``protective_stops_mean``
and the cell's truth ``true_final_shape_error_mean``), curves, every step of every run, and the
final state of each method's first run with the visible target. The runs are independent
tasks of the executor (``compute``), handed out slowest method first; each (method, run) is one
MLflow run, written here once every run came back (each curve in one request).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer

from pipeline.algorithms.robot_config import RobotConfig
from pipeline.algorithms.robot_evaluation import RobotEvaluation, robot_metrics, robot_run
from pipeline.config import as_dict, load_section
from pipeline.console import console
from pipeline.io.atomic import atomic_path, write_json_atomic
from pipeline.io.clouds import write_cloud
from pipeline.stages.command import TIMING_HELP, fail_cleanly, records_time

if TYPE_CHECKING:
    pass

SLOWEST_FIRST = ("Proposed", "Proposed-2in", "Proposed-paper", "Geometric", "Random")
"""The order the sessions are handed to the workers: the methods that plan with a GP first, so
that the short sessions fill the workers' last gaps (the results are gathered in run order)."""


@fail_cleanly
@records_time("robot-evaluate")
def command(
    params: Path = typer.Option(Path("params.yaml"), help="Params file."),
    object_name: str = typer.Option("A", "--object", help="Object to evaluate on."),
    clouds_dir: Path = typer.Option(Path("data/clouds"), help="Output folder of `grind prepare`."),
    models_dir: Path = typer.Option(Path("models/robot/A"), help="Folder of the robot-mbrl outputs."),
    bags_dir: Path = typer.Option(Path("data/robot/eval/A"), help="Folder for the runs' bags."),
    metrics_out: Path = typer.Option(Path("reports/metrics/robot-A.json"), help="Metrics JSON."),
    curves_out: Path = typer.Option(Path("reports/curves/robot-A.csv"), help="Per-step mean/std curves."),
    runs_out: Path = typer.Option(Path("reports/runs/robot-A.parquet"), help="Every step of every run."),
    shapes_dir: Path = typer.Option(
        Path("reports/shapes/robot-A"), help="Final state per method, visible target."
    ),
    headline_dir: Path | None = typer.Option(None, help="Headline metrics, one JSON per method (for DVC)."),
    timing: Path | None = typer.Option(None, help=TIMING_HELP),
) -> None:
    """Compare Random, Geometric, Proposed and Proposed-2in on the virtual robot cell."""
    import pandas as pd

    from pipeline import tracking
    from pipeline.executor import ComputeConfig, Task, run_all
    from pipeline.planning.warm_up import warm_kernels

    started = time.perf_counter()
    cfg = load_section(params, "robot", RobotConfig)
    compute = load_section(params, "compute", ComputeConfig)
    evaluation = RobotEvaluation(params, clouds_dir, models_dir, object_name)
    lab, setup, policies, data_steps = evaluation.build()
    config = {"robot": as_dict(cfg), "cell_planning": as_dict(setup.planning), "mpc": as_dict(setup.mpc_cfg)}
    order = list(policies)  # each method's planning stream is its place here
    rank = {m: i for i, m in enumerate(SLOWEST_FIRST)}
    keys = [(m, r) for m in sorted(policies, key=lambda m: rank.get(m, -1)) for r in range(len(policies[m]))]
    tasks = [
        Task(
            f"{m} run {r + 1}",
            robot_run,
            (evaluation, m, r, cfg.seed, 1 + order.index(m), bags_dir / f"{m}-run{r}"),
        )
        for m, r in keys
    ]
    results = run_all(tasks, compute, f"robot-evaluate {object_name}", warm=warm_kernels)
    episode_of = dict(zip(keys, results, strict=True))
    episodes: dict[str, list[Any]] = {m: [] for m in policies}
    for m, runs in policies.items():  # recorded once every run came back, in run order
        for r in range(len(runs)):
            tags = {"object": object_name, "method": m, "run": str(r)}
            with tracking.stage_run(
                "robot-evaluate", f"robot-evaluate-{object_name}-{m}-run{r}", config, tags
            ):
                tracking.log_curve("shape_error", episode_of[(m, r)].errors)  # from the session's scans
            episodes[m].append(episode_of[(m, r)])
    out = robot_metrics(episodes, cfg.reference_margin, data_steps, cfg.overcut_tolerance_mm, cfg.seed)
    metrics = out["metrics"]
    metrics.update(object=object_name, initial_shape_error=float(episodes[cfg.methods[0]][0].errors[0]),
                   elapsed_s=round(time.perf_counter() - started, 1))  # fmt: skip
    for m, eps in episodes.items():
        write_cloud(shapes_dir / f"{m}.ply", eps[0].final_cloud)
    write_cloud(shapes_dir / "target.ply", lab.targets.visible)
    with atomic_path(curves_out) as tmp:
        out["curves"].to_csv(tmp, index=False)
    table = out["table"]
    with atomic_path(runs_out) as tmp:
        pd.DataFrame(table).to_parquet(tmp, index=False)
    write_json_atomic(metrics_out, metrics)
    if headline_dir is not None:
        from pipeline.io.headline import write_headline

        write_headline(headline_dir, metrics)
    print_robot_summary(metrics)


def _fmt(value: float | None, spec: str) -> str:
    return "—" if value is None else format(value, spec)


def print_robot_summary(metrics: dict[str, Any]) -> None:
    """The headline numbers, one line per method (Table II's steps, Table III's t = 1 numbers)."""
    console.print(
        f"robot {metrics['object']}: reference line {metrics['reference_line']:.4f} "
        f"(start {metrics['initial_shape_error']:.4f})"
    )
    for m, v in metrics.items():
        if isinstance(v, dict):
            console.print(
                f"  {m:12s} final {_fmt(v['final_shape_error_mean'], '.4f')}"
                f"  steps-to-ref {_fmt(v['steps_to_reference_mean'], '.1f')}"
                f" (p {_fmt(v['p_value_steps_vs_proposed'], '.2g')})"
                f"  t1 rate {_fmt(v['t1_prediction_error_rate_pct_mean'], '.2f')} %"
                f"  t1 |dz| {_fmt(v['t1_deviation_mm_mean'], '.2f')} mm"
                f"  stops {v['protective_stops_mean']:.1f}"
                f"  true final {v['true_final_shape_error_mean']:.4f}",
                soft_wrap=True,
            )
