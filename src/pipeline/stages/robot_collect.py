"""``grind robot-collect``: the robot experiment's initial data of one seed, through bags.

``robot.n_init`` random cutting surfaces whose removal on the observed scan lies in
``cell_planning.random_volume_range_mm`` (paper, real robot: 60 in [0.1, 2.0]) are ground on
the virtual robot cell in sessions of at most ``robot.init_session_steps`` steps, each on a
fresh workpiece, written as bags into ``--bags-dir`` and ingested; ``--out`` is their step table
(the only thing ``grind robot-mbrl`` reads).
"""

from __future__ import annotations

import math
from pathlib import Path

import typer

from pipeline import tracking
from pipeline.algorithms.cell_setup import make_lab
from pipeline.algorithms.robot_config import RobotConfig
from pipeline.config import as_dict, load_section
from pipeline.console import console, progress
from pipeline.io.atomic import atomic_path
from pipeline.stages.command import TIMING_HELP, fail_cleanly, records_time


@fail_cleanly
@records_time("robot-collect")
def command(
    params: Path = typer.Option(Path("params.yaml"), help="Params file."),
    clouds_dir: Path = typer.Option(Path("data/clouds"), help="Output folder of `grind prepare`."),
    seed: int = typer.Option(0, help="Seed of this initial data set."),
    bags_dir: Path = typer.Option(Path("data/robot/collect/seed0"), help="Folder for the sessions' bags."),
    out: Path = typer.Option(Path("data/robot/collect/seed0.parquet"), help="Step table to write."),
    timing: Path | None = typer.Option(None, help=TIMING_HELP),
) -> None:
    """Record and ingest the random initial cuts of one seed on the virtual robot cell."""
    import mlflow
    import numpy as np
    import pandas as pd

    from pipeline.algorithms.cell_session import RandomVolumePolicy

    cfg = load_section(params, "robot", RobotConfig)
    lab, _, setup = make_lab(params, clouds_dir, cfg.object, cfg.format)
    obj, volume = setup.obj, setup.planning.random_volume_range_mm
    policy = RandomVolumePolicy(obj.lower, obj.upper, obj.target, volume)
    n_sessions = math.ceil(cfg.n_init / cfg.init_session_steps)
    tables = []
    with (
        tracking.stage_run(
            "robot-collect", f"robot-collect-{cfg.object}-seed{seed}",
            {"robot": as_dict(cfg), "cell_planning": as_dict(setup.planning),
             "robot_cell": as_dict(lab.cell_model)},
            {"object": cfg.object, "seed": str(seed), "method": "Random"},
        ),
        progress() as bar,
    ):  # fmt: skip
        task = bar.add_task(f"robot-collect {cfg.object} seed {seed}", total=cfg.n_init)
        done = 0
        for k in range(n_sessions):
            steps = min(cfg.init_session_steps, cfg.n_init - done)

            def on_step(t: int, base: int = done) -> None:
                bar.update(task, completed=base + t)

            rng = np.random.default_rng([seed, 22, k])
            _, table = lab.session(policy, steps, [seed, 21, k], rng, bags_dir / f"session_{k:02d}", on_step)
            tables.append(table)
            done += steps
        data = pd.concat(tables, ignore_index=True)
        with atomic_path(out) as tmp:
            data.to_parquet(tmp, index=False)
        usable = int(data["usable"].sum())
        stops = int(data["protective_stop"].sum())
        mlflow.log_metrics({"steps": len(data), "usable": usable, "protective_stops": stops})
    console.print(
        f"robot-collect: {len(data)} random cuts on {cfg.object} in {n_sessions} sessions, {usable} usable, "
        f"{stops} protective stops -> {out} (bags in {bags_dir})"
    )
