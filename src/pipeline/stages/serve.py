"""``grind serve``: ``grind plan`` kept running, answering over HTTP.

``grind serve --object NAME --model URI_OR_FOLDER`` loads the CSDM, builds the cell's setup and
the MPC once, plans a warm-up scan (the compiled kernels load once), and then answers
``POST /plan`` (a PLY/PCD scan's bytes, or JSON ``{"bag": "path"}``) with the JSON of ``grind
plan --json`` for that scan, ``GET /health`` and FastAPI's ``/docs`` and ``/openapi.json``
(:mod:`pipeline.algorithms.plan_http`). It binds 127.0.0.1 unless told otherwise and reads
files only under its ``--data-dir`` folders (default ``data/``). Stop it with Ctrl-C (SIGINT)
or SIGTERM.
"""

from __future__ import annotations

import time
from pathlib import Path

import typer

from pipeline.console import console
from pipeline.errors import InputError
from pipeline.stages.command import fail_cleanly

LOG_LEVELS = ("critical", "error", "warning", "info", "debug", "trace")


@fail_cleanly
def command(
    object_name: str = typer.Option(..., "--object", help="The workpiece (params.yaml `objects`)."),
    model: str = typer.Option(..., help="The CSDM: models:/NAME@ALIAS or a model folder."),
    params: Path = typer.Option(
        Path("params.yaml"), help="Params file (objects, mpc, cell_planning, scanner, recording)."
    ),
    clouds_dir: Path = typer.Option(Path("data/clouds"), help="Output folder of `grind prepare`."),
    host: str = typer.Option("127.0.0.1", help="Address to bind (0.0.0.0 exposes it to the network)."),
    port: int = typer.Option(8765, help="TCP port."),
    data_dir: list[Path] = typer.Option(
        [Path("data")], help="A folder whose files (bags, scans) requests may name; repeat for more."
    ),
    max_body_mib: float = typer.Option(64.0, help="Largest request body, MiB (larger: 413)."),
    seed: int = typer.Option(0, min=0, help="Seed of a request that names none (as `grind plan --seed`)."),
    log_level: str = typer.Option("info", help="uvicorn's log level (warning: no access log)."),
) -> None:
    """Keep the planner of `grind plan` running and answer POST /plan over HTTP."""
    from pipeline.algorithms.plan_http import MIB, ServeSettings, create_app
    from pipeline.algorithms.plan_service import ScanPlanner

    if log_level.lower() not in LOG_LEVELS:
        raise InputError(f"--log-level must be one of {', '.join(LOG_LEVELS)}, got {log_level!r}")
    if not 0 < port < 65536:
        raise InputError(f"--port must be 1 to 65535, got {port}")
    if max_body_mib <= 0:
        raise InputError(f"--max-body-mib must be positive, got {max_body_mib}")
    missing = [d for d in data_dir if not d.is_dir()]
    if missing:
        raise InputError("no such folder (--data-dir)", missing[0])
    started = time.perf_counter()
    planner = ScanPlanner.load(params, clouds_dir, object_name, model)
    loaded = time.perf_counter()
    planner.warm_up()
    settings = ServeSettings(tuple(data_dir), int(max_body_mib * MIB), seed, model)
    app = create_app(planner, settings)
    console.print(
        f"serve: {object_name} with {model}: loaded in {loaded - started:.2f} s, warm-up plan "
        f"{time.perf_counter() - loaded:.2f} s; http://{host}:{port} (POST /plan, GET /health, /docs), "
        f"reading under {', '.join(str(d) for d in data_dir)}"
    )
    import uvicorn

    uvicorn.run(app, host=host, port=port, log_level=log_level.lower())
