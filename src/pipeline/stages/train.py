"""``grind train``: a CSDM from ingested step tables (a real cell's data), logged to MLflow.

``grind train TABLE.parquet... --out DIR`` reads the tables ``grind ingest`` wrote, keeps the
usable steps, fits the CSDM's GP on the steps the protective stop did not interrupt and its
stop model on all of them (exactly as the MBRL loop does on simulated data,
:func:`pipeline.algorithms.mbrl.train_csdm`), and saves it in MLflow's model format at DIR,
where ``grind plan --model DIR`` finds it. ``--register NAME --alias ALIAS`` also registers it.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import typer

from pipeline import tracking
from pipeline.config import as_dict, load_section
from pipeline.console import console
from pipeline.errors import InputError
from pipeline.models.csdm_config import CSDMConfig
from pipeline.stages.command import TIMING_HELP, fail_cleanly, records_time

if TYPE_CHECKING:
    import pandas as pd

    from pipeline.models.csdm import CSDM

REQUIRED = ("session", "step", "usable", "protective_stop", "deviation_mm")
"""Columns of :data:`~pipeline.perception.steps.STEP_TABLE_COLUMNS` a table must have."""


def read_step_tables(paths: list[Path]) -> pd.DataFrame:
    """Step tables of ``grind ingest``, concatenated; a missing or foreign file is one line."""
    import pandas as pd

    tables = []
    for path in paths:
        if not path.is_file():
            raise InputError("step table not found (run `grind ingest` first)", path)
        try:
            table = pd.read_parquet(path)
        except Exception as exc:  # pyarrow raises several types for a corrupt file
            raise InputError(f"not a readable parquet file ({type(exc).__name__})", path) from None
        missing = [c for c in REQUIRED if c not in table.columns]
        if missing:
            raise InputError(f"not a step table of `grind ingest` (no column {missing[0]})", path)
        tables.append(table)
    return pd.concat(tables, ignore_index=True)


def fit_from_tables(
    table: pd.DataFrame, inputs: tuple[str, ...], cfg: CSDMConfig, rng: np.random.Generator, source: Path
) -> tuple[CSDM, pd.DataFrame]:
    """The CSDM of the usable steps of ``table``; returns it and its training data set."""
    from pipeline.algorithms.mbrl import train_csdm
    from pipeline.perception.steps import csdm_table

    data = csdm_table(table, inputs)
    free = int((~data["protective_stop"]).sum())
    if free < 2:
        raise InputError(f"only {free} usable uninterrupted steps: a CSDM needs at least 2", source)
    return train_csdm(data, inputs, cfg.n_restarts, rng, cfg.stop_c), data


@fail_cleanly
@records_time("train")
def command(
    tables: list[Path] = typer.Argument(..., help="Step tables written by `grind ingest`."),
    params: Path = typer.Option(Path("params.yaml"), help="Params file (section `csdm`)."),
    inputs: str | None = typer.Option(
        None, help="Comma-separated CSDM inputs (default: csdm.inputs), e.g. V_geom,w,h,d,roll,pitch."
    ),
    out: Path = typer.Option(Path("models/csdm/robot"), help="Folder to save the CSDM in (MLflow format)."),
    seed: int = typer.Option(0, help="Seed of the GP optimiser's restarts."),
    register: str | None = typer.Option(None, help="Also register the model under this name."),
    alias: str = typer.Option("latest", help="Alias of the registered version."),
    timing: Path | None = typer.Option(None, help=TIMING_HELP),
) -> None:
    """Train a CSDM on ingested recordings and save it for `grind plan`."""
    import mlflow

    from pipeline.models.csdm import INPUT_COLUMNS

    cfg = load_section(params, "csdm", CSDMConfig)
    names = tuple(n.strip() for n in inputs.split(",")) if inputs else cfg.inputs
    unknown = [n for n in names if n not in INPUT_COLUMNS]
    if unknown or not names:
        raise InputError(f"--inputs must name columns of {list(INPUT_COLUMNS)}, got {list(names)}")
    table = read_step_tables(tables)
    with tracking.stage_run(
        "train", f"train-{out.name}",
        {"csdm": as_dict(cfg), "inputs": list(names), "tables": [str(t) for t in tables]},
        {"method": "Proposed", "source": "recordings"},
    ):  # fmt: skip
        csdm, data = fit_from_tables(table, names, cfg, np.random.default_rng(seed), tables[0])
        stops = int(data["protective_stop"].sum())
        mlflow.log_metrics({"data_steps": len(data) - stops, "protective_stops": stops})
        tracking.save_csdm(csdm, out)
        uri = tracking.log_csdm(csdm, "csdm")
        if register:
            version = tracking.register_csdm(uri, register, alias)
            console.print(f"train: registered {register} v{version} as @{alias}")
    skipped = len(table) - len(data)
    console.print(
        f"train: CSDM on {list(names)} from {len(data) - stops} steps ({stops} stops for the stop model, "
        f"{skipped} unusable skipped) -> {out}"
    )
