"""``grind collect``: the initial random data of one seed (Algorithm 1, lines 4-11)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import typer

from pipeline import tracking
from pipeline.algorithms.mbrl_config import CollectConfig
from pipeline.config import as_dict, load_section
from pipeline.console import console, progress
from pipeline.io.atomic import atomic_path
from pipeline.io.prepared import load_prepared
from pipeline.seeds import generators
from pipeline.sim.simulator import make_simulator
from pipeline.stages.command import TIMING_HELP, fail_cleanly, records_time

if TYPE_CHECKING:
    import pandas as pd

    from pipeline.sim.resistance import ResistanceModel


def run(cfg: CollectConfig, sim_cfg: ResistanceModel, clouds_dir: Path, seed: int) -> pd.DataFrame:
    """Collect the initial data set of one seed; returns its table (``episode = 0``)."""
    from pipeline.algorithms.mbrl import collect_initial

    obj = load_prepared(clouds_dir, cfg.object)
    sim_rng, draw_rng = generators([seed, 1], 2)
    sim = make_simulator(obj, sim_cfg, sim_rng)
    with progress() as bar:
        task = bar.add_task(f"collect {cfg.object} seed {seed}", total=cfg.n_init)
        data = collect_initial(
            sim, cfg.n_init, cfg.volume_range_mm, obj.lower, obj.upper, draw_rng,
            on_step=lambda i: bar.update(task, completed=i),
        )  # fmt: skip
    data.insert(0, "seed", seed)
    data.insert(0, "object", cfg.object)
    return data


@fail_cleanly
@records_time("collect")
def command(
    params: Path = typer.Option(Path("params.yaml"), help="Params file."),
    clouds_dir: Path = typer.Option(Path("data/clouds"), help="Output folder of `grind prepare`."),
    seed: int = typer.Option(0, help="Seed of this initial data set."),
    out: Path = typer.Option(Path("data/collect/seed0.parquet"), help="Parquet file to write."),
    timing: Path | None = typer.Option(None, help=TIMING_HELP),
) -> None:
    """Execute N_init random cutting surfaces on a fresh workpiece and save them."""
    import mlflow

    from pipeline.sim.resistance import ResistanceModel

    cfg = load_section(params, "collect", CollectConfig)
    sim_cfg = load_section(params, "sim", ResistanceModel)
    with tracking.stage_run(
        "collect",
        f"collect-{cfg.object}-seed{seed}",
        {"collect": as_dict(cfg), "sim": as_dict(sim_cfg), "seed": seed},
        {"object": cfg.object, "seed": str(seed), "method": "Random"},
    ):
        data = run(cfg, sim_cfg, clouds_dir, seed)
        with atomic_path(out) as tmp:
            data.to_parquet(tmp, index=False)
        tracking.log_curve("shape_error", data["shape_error"], start=1)
        mlflow.log_metrics({"n_samples": len(data), "protective_stops": int(data["protective_stop"].sum())})
    stops = int(data["protective_stop"].sum())
    console.print(f"collect: {len(data)} random cuts on {cfg.object} ({stops} protective stops) -> {out}")
