"""``grind generalize``: the CSDM learned on the training object, used unchanged on others.

Proposed and Proposed-paper use the final-episode CSDM of each seed, twice each (6 runs);
Random, Geometric and Proposed-GT run beside them, T steps, with the same curves, reference line, steps to
reference and paired t-tests as ``evaluate``. Writes ``<metrics-dir>/<object>.json`` with the
keys of ``A.json``, ``<curves-dir>/<object>.csv`` and ``<runs-dir>/<object>.parquet``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import typer

from pipeline.config import as_dict, check_range, load_section
from pipeline.constants import OVERCUT_TOLERANCE_MM
from pipeline.stages.common import TIMING_HELP, fail_cleanly, records_time
from pipeline.stages.evaluate import (
    LEARNED,
    all_methods,
    evaluate_object,
    load_trained,
    mlflow_record,
    print_summary,
    write_outputs,
)
from pipeline.stages.mbrl import MBRLConfig
from pipeline.stages.shared import MPCConfig, load_prepared


@dataclass(frozen=True)
class GeneralizeConfig:
    """params.yaml section ``generalize``."""

    objects: tuple[str, ...] = ("B", "C")
    """Objects the CSDM never saw."""
    alpha: float = 3.0
    """Which alpha's CSDMs Proposed uses."""
    steps: int = 40
    """T."""
    runs_per_model: int = 2
    """Runs per seed's final CSDM (paper: 3 seeds x 2 runs = 6)."""
    reference_margin: float = 0.15
    """Reference line this fraction above Proposed-GT's mean final error."""
    seed: int = 2000
    """Seed of the runs."""
    methods: tuple[str, ...] = field(default_factory=all_methods)
    """Methods to compare."""
    overcut_tolerance_mm: float = OVERCUT_TOLERANCE_MM
    """An executed plane that goes at most this far into the target is counted as an over-cut
    but not as ruining the part: it lies within a 3D printer's layer and is sanded away."""

    def validate(self) -> None:
        from pipeline.algorithms.policies import METHODS

        if not self.objects:
            raise ValueError("generalize.objects must not be empty")
        check_range("generalize.overcut_tolerance_mm", self.overcut_tolerance_mm, 0.0, 100.0)
        check_range("generalize.steps", self.steps, 1, 10_000)
        check_range("generalize.runs_per_model", self.runs_per_model, 1, 1000)
        check_range("generalize.reference_margin", self.reference_margin, 0.0, 10.0)
        bad = [m for m in self.methods if m not in METHODS]
        if bad or "Proposed-GT" not in self.methods:
            raise ValueError(
                f"generalize.methods must include Proposed-GT and name only {list(METHODS)}, "
                f"got {list(self.methods)}"
            )


@fail_cleanly
@records_time("generalize")
def command(
    params: Path = typer.Option(Path("params.yaml"), help="Params file."),
    object_names: list[str] = typer.Option(
        [], "--object", help="Object(s) to run (default: generalize.objects of the params)."
    ),
    clouds_dir: Path = typer.Option(Path("data/clouds"), help="Output folder of `grind prepare`."),
    models_dir: Path = typer.Option(
        Path("models/csdm/A"), help="Folder of the mbrl outputs of the training object."
    ),
    metrics_dir: Path = typer.Option(Path("reports/metrics"), help="Folder for <object>.json."),
    curves_dir: Path = typer.Option(Path("reports/curves"), help="Folder for <object>.csv."),
    runs_dir: Path = typer.Option(Path("reports/runs"), help="Folder for <object>.parquet."),
    shapes_dir: Path = typer.Option(Path("reports/shapes"), help="Folder for <object>/<method>.ply."),
    headline_dir: Path | None = typer.Option(
        None, help="Folder for <object>/<method>.json, the headline metrics (for DVC)."
    ),
    timing: Path | None = typer.Option(None, help=TIMING_HELP),
) -> None:
    """Use the training object's CSDM unchanged on other objects, beside the other methods."""
    from pipeline.sim.resistance import ResistanceModel

    cfg = load_section(params, "generalize", GeneralizeConfig)
    mbrl_cfg = load_section(params, "mbrl", MBRLConfig)
    mpc_cfg = load_section(params, "mpc", MPCConfig)
    sim_cfg = load_section(params, "sim", ResistanceModel)
    objects = [load_prepared(clouds_dir, name) for name in (object_names or cfg.objects)]
    runs = cfg.runs_per_model * len(mbrl_cfg.seeds)
    csdms = []
    if set(LEARNED) & set(cfg.methods):
        finals = load_trained(models_dir, mbrl_cfg.seeds, cfg.alpha, 1)
        csdms = [c for c in finals for _ in range(cfg.runs_per_model)]
    config = {
        "generalize": as_dict(cfg),
        "mpc": as_dict(mpc_cfg),
        "sim": as_dict(sim_cfg),
        "mbrl.seeds": mbrl_cfg.seeds,
    }
    for obj in objects:
        started = time.perf_counter()
        metrics, curves, table, episodes = evaluate_object(
            obj, cfg.methods, mpc_cfg, sim_cfg, csdms, runs, cfg.steps, cfg.alpha, cfg.seed,
            cfg.reference_margin, "generalize", mlflow_record("generalize", obj.name, config, cfg.seed),
            overcut_tolerance_mm=cfg.overcut_tolerance_mm,
        )  # fmt: skip
        metrics["elapsed_s"] = round(time.perf_counter() - started, 1)
        write_outputs(
            metrics, curves, table, episodes,
            metrics_dir / f"{obj.name}.json", curves_dir / f"{obj.name}.csv",
            runs_dir / f"{obj.name}.parquet", shapes_dir / obj.name,
        )  # fmt: skip
        if headline_dir is not None:
            from pipeline.io.headline import write_headline

            write_headline(headline_dir / obj.name, metrics)
        print_summary(metrics)
