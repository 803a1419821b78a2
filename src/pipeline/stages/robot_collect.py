"""``grind robot-collect``: the robot experiment's initial data of every seed, through bags.

Per seed, ``robot.n_init`` random cutting surfaces whose removal on the observed scan lies in
``cell_planning.random_volume_range_mm`` (paper, real robot: 60 in [0.1, 2.0]) are ground on
the virtual robot cell in sessions of at most ``robot.init_session_steps`` steps, each on a
fresh workpiece, written as bags into ``--bags-dir`` and ingested; ``--out`` is their step table
(the only thing ``grind robot-mbrl`` reads). The seeds (``robot.seeds``, or ``--seed``) are
independent tasks of the executor (``compute``); the paths are templates with ``{seed}``, and
MLflow (one run per seed) is written here once every seed came back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer

from pipeline.algorithms.robot_config import RobotConfig
from pipeline.config import load_section
from pipeline.console import console
from pipeline.stages.command import TIMING_HELP, fail_cleanly, records_time
from pipeline.stages.run_paths import check_template, fill

if TYPE_CHECKING:
    import pandas as pd


@dataclass(frozen=True)
class CollectRun:
    """One seed's initial data: what a worker needs (small, so a task carries it)."""

    params: Path
    clouds_dir: Path
    seed: int
    bags_dir: Path


def collect_seed(run: CollectRun) -> tuple[pd.DataFrame, int, dict[str, Any]]:
    """The ingested step table of one seed's random cuts, its session count and the settings
    (a task of ``grind robot-collect``, any process)."""
    import numpy as np
    import pandas as pd

    from pipeline.algorithms.cell_session import RandomVolumePolicy
    from pipeline.algorithms.cell_setup import make_lab
    from pipeline.config import as_dict

    cfg = load_section(run.params, "robot", RobotConfig)
    lab, _, setup = make_lab(run.params, run.clouds_dir, cfg.object, cfg.format)
    obj, volume = setup.obj, setup.planning.random_volume_range_mm
    policy = RandomVolumePolicy(obj.lower, obj.upper, obj.target, volume)
    n_sessions = math.ceil(cfg.n_init / cfg.init_session_steps)
    tables, done = [], 0
    for k in range(n_sessions):
        steps = min(cfg.init_session_steps, cfg.n_init - done)
        rng = np.random.default_rng([run.seed, 22, k])
        _, table = lab.session(policy, steps, [run.seed, 21, k], rng, run.bags_dir / f"session_{k:02d}")
        tables.append(table)
        done += steps
    config = {
        "robot": as_dict(cfg),
        "cell_planning": as_dict(setup.planning),
        "robot_cell": as_dict(lab.cell_model),
    }
    return pd.concat(tables, ignore_index=True), n_sessions, config


@fail_cleanly
@records_time("robot-collect")
def command(
    params: Path = typer.Option(Path("params.yaml"), help="Params file."),
    clouds_dir: Path = typer.Option(Path("data/clouds"), help="Output folder of `grind prepare`."),
    seed: list[int] = typer.Option(
        [], help="Seed of an initial data set (repeatable; default: robot.seeds)."
    ),
    bags_dir: Path = typer.Option(
        Path("data/robot/collect/seed{seed}"), help="Folder for each seed's session bags ({seed})."
    ),
    out: Path = typer.Option(Path("data/robot/collect/seed{seed}.parquet"), help="Step table of each seed."),
    timing: Path | None = typer.Option(None, help=TIMING_HELP),
) -> None:
    """Record and ingest the random initial cuts of every seed on the virtual robot cell."""
    import mlflow

    from pipeline import tracking
    from pipeline.executor import ComputeConfig, Task, run_all
    from pipeline.io.atomic import atomic_path
    from pipeline.planning.warm_up import warm_kernels

    cfg = load_section(params, "robot", RobotConfig)
    compute = load_section(params, "compute", ComputeConfig)
    seeds = list(dict.fromkeys(seed or cfg.seeds))
    fields = [{"seed": s} for s in seeds]
    check_template("--bags-dir", bags_dir, ["seed"], fields)
    check_template("--out", out, ["seed"], fields)
    runs = [CollectRun(params, clouds_dir, s, fill(bags_dir, f)) for s, f in zip(seeds, fields, strict=True)]
    tasks = [Task(f"seed {r.seed}", collect_seed, (r,)) for r in runs]
    results = run_all(tasks, compute, f"robot-collect {cfg.object}", warm=warm_kernels)
    for r, f, (data, n_sessions, config) in zip(runs, fields, results, strict=True):
        path = fill(out, f)
        with tracking.stage_run(
            "robot-collect", f"robot-collect-{cfg.object}-seed{r.seed}", config,
            {"object": cfg.object, "seed": str(r.seed), "method": "Random"},
        ):  # fmt: skip
            with atomic_path(path) as tmp:
                data.to_parquet(tmp, index=False)
            usable = int(data["usable"].sum())
            stops = int(data["protective_stop"].sum())
            mlflow.log_metrics({"steps": len(data), "usable": usable, "protective_stops": stops})
        console.print(
            f"robot-collect: {len(data)} random cuts on {cfg.object} in {n_sessions} sessions, "
            f"{usable} usable, {stops} protective stops -> {path} (bags in {r.bags_dir})"
        )
