"""``grind robot-collect``: the robot experiment's initial data of every seed, through bags.

Per seed, ``robot.n_init`` random cutting surfaces whose removal on the observed scan lies in
``cell_planning.random_volume_range_mm`` (paper, real robot: 60 in [0.1, 2.0]) are ground on
the virtual robot cell in sessions of at most ``robot.init_session_steps`` steps, each on a
fresh workpiece, written as bags into ``--bags-dir`` and ingested; ``--out`` is their step table
(the only thing ``grind robot-mbrl`` reads). The sessions of every seed (``robot.seeds``, or
``--seed``) are independent tasks of the executor (``compute``): session ``k`` of seed ``s``
draws from ``[s, 21, k]`` (the cell) and ``[s, 22, k]`` (the cuts), whoever runs it. The paths
are templates with ``{seed}``; MLflow (one run per seed) is written here once every session
came back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import typer

from pipeline.algorithms.robot_config import RobotConfig
from pipeline.config import load_section
from pipeline.console import console
from pipeline.stages.command import TIMING_HELP, fail_cleanly, records_time
from pipeline.stages.run_paths import check_template, fill

if TYPE_CHECKING:
    import pandas as pd


@dataclass(frozen=True)
class CollectSession:
    """Session ``k`` (of ``steps`` cuts) of one seed: what a worker needs (small, so a task carries it)."""

    params: Path
    clouds_dir: Path
    seed: int
    k: int
    steps: int
    bag: Path


def collect_session(run: CollectSession) -> pd.DataFrame:
    """The ingested step table of one session of random cuts (a task of ``grind robot-collect``)."""
    import numpy as np

    from pipeline.algorithms.cell_session import RandomVolumePolicy
    from pipeline.algorithms.cell_setup import make_lab

    cfg = load_section(run.params, "robot", RobotConfig)
    lab, _, setup = make_lab(run.params, run.clouds_dir, cfg.object, cfg.format)
    obj, volume = setup.obj, setup.planning.random_volume_range_mm
    policy = RandomVolumePolicy(obj.lower, obj.upper, obj.target, volume)
    rng = np.random.default_rng([run.seed, 22, run.k])
    _, table = lab.session(policy, run.steps, [run.seed, 21, run.k], rng, run.bag)
    return table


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
    import pandas as pd

    from pipeline import tracking
    from pipeline.config import as_dict
    from pipeline.executor import ComputeConfig, Task, run_all
    from pipeline.io.atomic import atomic_path
    from pipeline.planning.cell_planner import CellPlanningConfig
    from pipeline.planning.warm_up import warm_kernels
    from pipeline.sim.robot_cell import RobotCellModel

    cfg = load_section(params, "robot", RobotConfig)
    compute = load_section(params, "compute", ComputeConfig)
    planning = load_section(params, "cell_planning", CellPlanningConfig)
    cell = load_section(params, "robot_cell", RobotCellModel)
    config = {"robot": as_dict(cfg), "cell_planning": as_dict(planning), "robot_cell": as_dict(cell)}
    seeds = list(dict.fromkeys(seed or cfg.seeds))
    fields = [{"seed": s} for s in seeds]
    check_template("--bags-dir", bags_dir, ["seed"], fields)
    check_template("--out", out, ["seed"], fields)
    n_sessions = math.ceil(cfg.n_init / cfg.init_session_steps)
    lengths = [
        min(cfg.init_session_steps, cfg.n_init - k * cfg.init_session_steps) for k in range(n_sessions)
    ]
    sessions = [
        CollectSession(params, clouds_dir, s, k, n, fill(bags_dir, f) / f"session_{k:02d}")
        for s, f in zip(seeds, fields, strict=True) for k, n in enumerate(lengths)
    ]  # fmt: skip
    tasks = [Task(f"seed {r.seed} session {r.k + 1}", collect_session, (r,)) for r in sessions]
    tables = run_all(tasks, compute, f"robot-collect {cfg.object}", warm=warm_kernels)
    for s, f in zip(seeds, fields, strict=True):
        data = pd.concat([t for r, t in zip(sessions, tables, strict=True) if r.seed == s], ignore_index=True)
        path = fill(out, f)
        tags = {"object": cfg.object, "seed": str(s), "method": "Random"}
        with tracking.stage_run("robot-collect", f"robot-collect-{cfg.object}-seed{s}", config, tags):
            with atomic_path(path) as tmp:
                data.to_parquet(tmp, index=False)
            usable = int(data["usable"].sum())
            stops = int(data["protective_stop"].sum())
            mlflow.log_metrics({"steps": len(data), "usable": usable, "protective_stops": stops})
        console.print(
            f"robot-collect: {len(data)} random cuts on {cfg.object} in {n_sessions} sessions, "
            f"{usable} usable, {stops} protective stops -> {path} (bags in {fill(bags_dir, f)})"
        )
