"""``grind directreg-train``: train one DirectReg variant and register it in MLflow.

Reads the variant's data set (``grind directreg-data``), trains the auto-encoder and then the
latent transition (:mod:`pipeline.directreg.training`) on the GPU when there is one, and
writes into ``--out-dir`` (replaced whole, atomically): the model in MLflow's pytorch flavour
(``model/``), ``history.csv`` (one row per epoch) and ``directreg.json`` (its registered name,
version and alias, the data, the time). One MLflow run in ``grind-directreg-train`` holds the
per-epoch losses as they come and the logged model, registered as ``directreg-<objects>`` with
the variant's alias (``directreg-A@S``, ``@M``, ``@L``; ``directreg-AB@M``, ``directreg-AC@M``);
the evaluations load it by that name (:func:`pipeline.directreg.policy.load_variant`). A long
variant with ``directreg.long_runs: false`` gets a folder holding only ``skipped.json``.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

import typer

from pipeline import tracking
from pipeline.config import as_dict, load_section
from pipeline.console import console, progress
from pipeline.directreg.config import DirectRegConfig
from pipeline.errors import InputError
from pipeline.io.atomic import atomic_dir, write_json_atomic
from pipeline.stages.command import TIMING_HELP, fail_cleanly, records_time
from pipeline.stages.directreg_data import variant_of


def _write_skipped(out_dir: Path, variant: str, metrics: Path | None) -> None:
    note = {"variant": variant, "skipped": True, "reason": "directreg.long_runs is false"}
    with atomic_dir(out_dir) as tmp:
        (tmp / "skipped.json").write_text(json.dumps(note, indent=2) + "\n", encoding="utf-8")
    if metrics is not None:
        write_json_atomic(metrics, note)


@fail_cleanly
@records_time("directreg-train")
def command(
    params: Path = typer.Option(Path("params.yaml"), help="Params file."),
    variant: str = typer.Option("DirectReg-M", help="Variant of params directreg.variants."),
    data: Path = typer.Option(
        Path("data/directreg/DirectReg-M.npz"), help="Its data set (`grind directreg-data`)."
    ),
    out_dir: Path = typer.Option(Path("models/directreg/DirectReg-M"), help="Model folder to write."),
    metrics: Path | None = typer.Option(None, help="Final losses and times as JSON."),
    timing: Path | None = typer.Option(None, help=TIMING_HELP),
) -> None:
    """Train a DirectReg variant (auto-encoder, then latent transition) and register it."""
    cfg = load_section(params, "directreg", DirectRegConfig)
    v = variant_of(cfg, variant, params)
    if not cfg.enabled(variant):
        _write_skipped(out_dir, variant, metrics)
        console.print(f"directreg-train: {variant} is a long run and directreg.long_runs is false: skipped")
        return

    import mlflow
    import pandas as pd
    import torch

    from pipeline.directreg.storage import load_transitions as load_data
    from pipeline.directreg.storage import log_model, register_model, save_model
    from pipeline.directreg.training import train_directreg

    started = time.perf_counter()
    transitions = load_data(data)
    if transitions is None:
        raise InputError(
            f"data set is switched off but {variant} is on (re-run `grind directreg-data`)", data
        )
    if transitions.objects != v.objects or transitions.n_points != cfg.points:
        raise InputError(
            f"data set holds {list(transitions.objects)} at N = {transitions.n_points}; "
            f"{variant} needs {list(v.objects)} at N = {cfg.points} (re-run `grind directreg-data`)",
            data,
        )
    transitions = transitions.head(v.steps)
    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device.type == "cpu":
        torch.set_num_threads(max(1, min(cfg.threads, os.cpu_count() or 1)))
    config = {"directreg": as_dict(cfg), "variant": {**as_dict(v), "name": variant}, "device": device.type}
    history: list[dict[str, Any]] = []
    with (
        tracking.stage_run(
            "directreg-train", f"directreg-train-{variant}", config,
            {"variant": variant, "objects": ",".join(v.objects), "method": variant},
        ) as run,
        atomic_dir(out_dir) as tmp,
        progress() as bar,
    ):  # fmt: skip
        tasks = {
            "ae": bar.add_task(f"{variant}: auto-encoder epochs", total=v.ae_epochs),
            "transition": bar.add_task(f"{variant}: transition epochs", total=v.transition_epochs),
        }
        done = {"ae": 0, "transition": 0}

        def on_batch(phase: str, b: int, total: int) -> None:
            bar.update(tasks[phase], completed=done[phase] + b / total)

        def on_epoch(row: dict[str, Any]) -> None:
            phase, epoch = row["phase"], int(row["epoch"])
            done[phase] = epoch
            bar.update(tasks[phase], completed=epoch)
            for key, value in row.items():
                if key not in ("phase", "epoch"):
                    tracking.log_step(f"{phase}_{key}", float(value), epoch)
            history.append(row)

        result = train_directreg(transitions, cfg.architecture(), cfg.schedule(v), device, on_epoch, on_batch)
        seconds = time.perf_counter() - started
        metadata = {
            "variant": variant, "objects": list(v.objects), "steps_per_object": v.steps,
            "n_points": cfg.points, "latent": cfg.latent, "overcut": cfg.overcut,
            "overcut_tolerance_mm": cfg.overcut_tolerance_mm,
        }  # fmt: skip
        save_model(result.net, tmp / "model", metadata)
        pd.DataFrame(history).to_csv(tmp / "history.csv", index=False)
        uri = log_model(result.net, "directreg", metadata)
        version = register_model(uri, v.registered_name, v.alias)
        final = {f"{r['phase']}_{k}": r[k] for r in history for k in r if k not in ("phase", "epoch")}
        info = {
            **metadata, "registered_name": v.registered_name, "version": version, "alias": v.alias,
            "run_id": run.info.run_id, "train_rows": result.train_rows, "val_rows": result.val_rows,
            "device": device.type, "train_s": round(seconds, 1), "final": final,
        }  # fmt: skip
        (tmp / "directreg.json").write_text(json.dumps(info, indent=2) + "\n", encoding="utf-8")
        mlflow.log_metric("train_s", seconds)
    if metrics is not None:
        write_json_atomic(
            metrics, {k: info[k] for k in ("variant", "objects", "steps_per_object", "train_s", "final")}
        )
    console.print(
        f"directreg-train: {variant} on {len(transitions)} steps in {seconds:.0f} s ({device.type}); "
        f"registered {v.registered_name} v{version} as @{v.alias}; model in {out_dir}"
    )
