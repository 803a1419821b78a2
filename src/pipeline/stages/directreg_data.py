"""``grind directreg-data``: one DirectReg variant's training data (issue 10).

For each object of the variant, ``steps`` transitions of the simulator under uniformly random
actions within the object's action bounds, in episodes of T steps from the initial shape
(:mod:`pipeline.directreg.dataset`), written as one compressed ``.npz``
(:mod:`pipeline.directreg.storage`; about 70-80 bytes per step at N = 256). A long variant
with ``directreg.long_runs: false`` gets an empty, switched-off file at once. One MLflow run
in ``grind-directreg-data`` records the size and the time.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING

import typer

from pipeline import tracking
from pipeline.config import as_dict, load_section
from pipeline.console import console, progress
from pipeline.directreg.config import DirectRegConfig, Variant
from pipeline.errors import InputError
from pipeline.io.prepared import load_prepared
from pipeline.stages.command import TIMING_HELP, fail_cleanly, records_time

if TYPE_CHECKING:
    from rich.progress import TaskID

    from pipeline.directreg.dataset import TransitionData
    from pipeline.sim.resistance import ResistanceModel

PROGRESS_EVERY = 500
"""Steps between progress-bar updates (a step takes about 0.3 ms)."""


def variant_of(cfg: DirectRegConfig, name: str, params: Path) -> Variant:
    """The variant ``name`` of the config, a bad one as an InputError naming the params file."""
    try:
        return cfg.variant(name)
    except ValueError as exc:
        raise InputError(str(exc), params) from None


def generate_variant(
    cfg: DirectRegConfig, variant: Variant, sim_cfg: ResistanceModel, clouds_dir: Path
) -> TransitionData:
    """The variant's data set: its objects' transitions, concatenated."""
    from pipeline.directreg.dataset import concatenate, generate

    parts = []
    with progress() as bar:
        for name in variant.objects:
            obj = load_prepared(clouds_dir, name)
            task = bar.add_task(f"directreg-data {variant.name}: {name}", total=variant.steps)

            def on_step(i: int, task: TaskID = task) -> None:
                if i % PROGRESS_EVERY == 0 or i == variant.steps:
                    bar.update(task, completed=i)

            part = generate(
                name, obj.initial, obj.target, obj.lower, obj.upper, sim_cfg, variant.steps,
                cfg.episode_steps, cfg.points, cfg.data_seed, on_step=on_step,
            )  # fmt: skip
            parts.append(part)
    return concatenate(parts)


@fail_cleanly
@records_time("directreg-data")
def command(
    params: Path = typer.Option(Path("params.yaml"), help="Params file."),
    clouds_dir: Path = typer.Option(Path("data/clouds"), help="Output folder of `grind prepare`."),
    variant: str = typer.Option("DirectReg-M", help="Variant of params directreg.variants."),
    out: Path = typer.Option(Path("data/directreg/DirectReg-M.npz"), help="Data set (.npz) to write."),
    timing: Path | None = typer.Option(None, help=TIMING_HELP),
) -> None:
    """Simulate a DirectReg variant's random episodes and store its transitions compactly."""
    import mlflow

    from pipeline.directreg.storage import save_transitions
    from pipeline.sim.resistance import ResistanceModel

    cfg = load_section(params, "directreg", DirectRegConfig)
    sim_cfg = load_section(params, "sim", ResistanceModel)
    v = variant_of(cfg, variant, params)
    if not cfg.enabled(variant):
        save_transitions(out, None, {"variant": variant, "reason": "directreg.long_runs is false"})
        console.print(
            f"directreg-data: {variant} is a long run and directreg.long_runs is false: skipped -> {out}"
        )
        return
    started = time.perf_counter()
    with tracking.stage_run(
        "directreg-data", f"directreg-data-{variant}",
        {"directreg": as_dict(cfg), "sim": as_dict(sim_cfg), "variant": variant},
        {"variant": variant, "objects": ",".join(v.objects), "method": variant},
    ):  # fmt: skip
        data = generate_variant(cfg, v, sim_cfg, clouds_dir)
        seconds = time.perf_counter() - started
        save_transitions(out, data, {"variant": variant})
        size = out.stat().st_size
        mlflow.log_metrics(
            {"steps": len(data), "bytes": size, "bytes_per_step": size / len(data),
             "protective_stops": int(data.stop.sum()), "generation_s": seconds},
        )  # fmt: skip
    console.print(
        f"directreg-data: {variant}: {len(data)} steps of {', '.join(v.objects)} in {seconds:.0f} s, "
        f"{size / 1e3:.0f} KB ({size / len(data):.0f} B per step) -> {out}"
    )
