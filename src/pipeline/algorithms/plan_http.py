"""``grind serve``'s HTTP API: one :class:`~pipeline.algorithms.plan_service.ScanPlanner` behind
FastAPI, planning the next cut of every scan posted to it.

- ``POST /plan``: the body is a scan, the raw bytes of a PLY or PCD file (``?format=ply|pcd``,
  or sniffed from the file's first bytes), or JSON ``{"bag": "path"}`` naming a bag (or a cloud
  file) on the server's disk, whose last scan is planned with the commands before it, as
  ``grind plan --scan PATH`` does. ``?seed=N`` seeds the planner (default the server's
  ``--seed``, 0, as ``grind plan``'s). The answer is the one JSON line ``grind plan --json``
  prints for the same scan, byte for byte but ``seconds`` (here the time of the request).
- ``GET /health``: the object, the model, the uptime, the plans served.
- ``GET /docs`` and ``/openapi.json``: FastAPI's pages.

A request the server cannot plan is answered with a 4xx status and one line of JSON
``{"error": "..."}``: 400 a body that is no cloud or no JSON it reads, 403 a path outside the
folders the server was started with (``--data-dir``), 404 a missing file, 413 a body over
``--max-body-mib``, 422 a cloud it cannot plan (NaN points, too few points, not in mm, not
registrable). A fault of the server itself is a 500 with the same one line; the traceback goes
to the server's log, never into a response. The planner plans one request at a time (the
others wait); ``/health`` answers meanwhile.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fastapi import FastAPI, Query, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import Response
from pydantic import BaseModel
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException as StarletteHTTPException

from pipeline.algorithms.plan_service import (
    CLOUD_FORMATS,
    NotACloud,
    ScanPlanner,
    read_scan,
    read_scan_bytes,
)
from pipeline.errors import InputError

MIB = 1 << 20


class RequestError(Exception):
    """A request refused with ``status`` and one line of JSON."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status


@dataclass(frozen=True)
class ServeSettings:
    """How ``grind serve`` answers: where it may read and how much it accepts."""

    data_dirs: tuple[Path, ...]
    """The only folders (and below) whose files a request may name."""
    max_body_bytes: int = 64 * MIB
    """Largest request body; a larger one is answered 413 unread."""
    seed: int = 0
    """Seed of a request that names none (``grind plan --seed``'s default too)."""
    model: str = ""
    """The CSDM's URI or folder, as ``/health`` reports it."""


@dataclass
class _Counters:
    started: float = field(default_factory=time.monotonic)
    served: int = 0
    refused: int = 0


class PlanAnswer(BaseModel):
    """The JSON of ``grind plan --json`` (cut values null when the part is finished)."""

    roll_deg: float | None
    pitch_deg: float | None
    z_mm: float | None
    predicted_deviation_mm: float | None
    predicted_deviation_std_mm: float | None
    stop_probability: float | None
    shape_error_now: float
    predicted_shape_error: float
    overcut_safe: bool
    finished: bool
    registration_rmse_mm: float
    seconds: float


class Health(BaseModel):
    status: str
    object: str
    model: str
    uptime_s: float
    plans_served: int
    requests_refused: int


class ErrorAnswer(BaseModel):
    error: str


PLAN_BODY: dict[str, Any] = {
    "required": True,
    "content": {
        "application/octet-stream": {"schema": {"type": "string", "format": "binary"}},
        "application/json": {
            "schema": {
                "type": "object",
                "properties": {
                    "bag": {"type": "string", "description": "A bag (or cloud file) under --data-dir"}
                },
                "required": ["bag"],
            }
        },
    },
}

ERRORS: dict[int | str, dict[str, Any]] = {
    code: {"model": ErrorAnswer, "description": text}
    for code, text in {
        400: "Not a PLY/PCD cloud, or JSON it cannot read",
        403: "A path outside the server's data folders",
        404: "A path that does not exist",
        413: "A body over the size limit",
        422: "A cloud that cannot be planned (NaN or too few points, not in mm, not registrable)",
    }.items()
}


def _error(status: int, message: str) -> Response:
    return Response(json.dumps({"error": message}), status_code=status, media_type="application/json")


def inside(path: Path, folders: tuple[Path, ...]) -> bool:
    """Whether ``path`` (resolved, links followed) lies in one of ``folders`` (resolved)."""
    return any(path == folder or folder in path.parents for folder in folders)


def resolve_request_path(name: object, folders: tuple[Path, ...]) -> Path:
    """The file a request names (relative to the server's working folder), refused with 403
    outside ``folders`` and 404 when missing; folders outside are refused before a look."""
    if not isinstance(name, str) or not name or "\x00" in name:
        raise RequestError(400, 'the JSON body must be {"bag": "path"} with a path string')
    try:
        path = (Path.cwd() / Path(name).expanduser()).resolve()
    except (OSError, RuntimeError) as exc:
        raise RequestError(400, f"{name[:200]}: not a usable path ({type(exc).__name__})") from None
    if not inside(path, folders):
        shown = ", ".join(str(f) for f in folders)
        raise RequestError(403, f"{name}: outside the folders this server reads ({shown})")
    if not path.exists():
        raise RequestError(404, f"{name}: no such file or folder")
    return path


async def read_body(request: Request, limit: int) -> bytes:
    """The request body, refused with 413 when it is (or claims to be) over ``limit`` bytes."""
    claimed = request.headers.get("content-length")
    if claimed is not None and claimed.isdigit() and int(claimed) > limit:
        raise RequestError(413, f"the body has {int(claimed)} bytes, over the limit of {limit}")
    chunks, size = [], 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > limit:
            raise RequestError(413, f"the body is over the limit of {limit} bytes")
        chunks.append(chunk)
    return b"".join(chunks)


def create_app(planner: ScanPlanner, settings: ServeSettings) -> FastAPI:
    """The FastAPI app of ``grind serve`` around a built (and warmed-up) planner."""
    folders = tuple(d.resolve() for d in settings.data_dirs)
    counters = _Counters()
    app = FastAPI(
        title="grind serve",
        summary="The next cutting surface for a scanned workpiece (grind plan, kept warm).",
        version="1",
    )

    @app.exception_handler(RequestError)
    async def _refused(request: Request, exc: RequestError) -> Response:
        counters.refused += 1
        return _error(exc.status, str(exc))

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> Response:
        return _error(exc.status_code, str(exc.detail))

    @app.exception_handler(RequestValidationError)
    async def _invalid(request: Request, exc: RequestValidationError) -> Response:
        first = exc.errors()[0] if exc.errors() else {}
        where = ".".join(str(p) for p in first.get("loc", ()))
        return _error(400, f"{where}: {first.get('msg', 'invalid request')}")

    @app.exception_handler(Exception)
    async def _fault(request: Request, exc: Exception) -> Response:
        return _error(500, f"the server failed ({type(exc).__name__}); see its log")

    def plan_cloud(data: bytes, fmt: str | None, seed: int) -> dict[str, object]:
        points = read_scan_bytes(data, fmt, planner.setup.recording)
        return planner.plan(points, points[:0], seed).answer()

    def plan_path(path: Path, seed: int) -> dict[str, object]:
        points, done = read_scan(path, planner.setup.recording)
        return planner.plan(points, done, seed, source=path).answer()

    @app.post(
        "/plan",
        response_model=PlanAnswer,
        responses=ERRORS,
        openapi_extra={"requestBody": PLAN_BODY},
        summary="Plan the next cut of a scan (the JSON of grind plan --json)",
    )
    async def plan(
        request: Request,
        format: str | None = Query(None, pattern="^(ply|pcd)$", description="The body's cloud format."),
        seed: int | None = Query(None, ge=0, description="Seed of the planner's draws (default --seed)."),
    ) -> Response:
        started = time.perf_counter()
        body = await read_body(request, settings.max_body_bytes)
        draw = settings.seed if seed is None else seed
        kind = request.headers.get("content-type", "").split(";")[0].strip().lower()
        try:
            if kind == "application/json" or (kind != "application/octet-stream" and body[:1] == b"{"):
                try:
                    spec = json.loads(body)
                except (UnicodeDecodeError, json.JSONDecodeError) as exc:
                    raise RequestError(400, f"the body is not JSON ({exc})") from None
                if not isinstance(spec, dict) or set(spec) != {"bag"}:
                    raise RequestError(400, 'the JSON body must be {"bag": "path"}')
                path = resolve_request_path(spec["bag"], folders)
                answer = await run_in_threadpool(plan_path, path, draw)
            else:
                fmt = format if format in CLOUD_FORMATS else None
                answer = await run_in_threadpool(plan_cloud, body, fmt, draw)
        except InputError as exc:
            raise RequestError(400 if isinstance(exc, NotACloud) else 422, str(exc)) from None
        answer["seconds"] = round(time.perf_counter() - started, 3)
        counters.served += 1
        return Response(json.dumps(answer), media_type="application/json")

    @app.get("/health", response_model=Health, summary="Whether the planner is up, and what it serves")
    def health() -> Health:
        return Health(
            status="ok",
            object=planner.setup.meshes.name,
            model=settings.model,
            uptime_s=round(time.monotonic() - counters.started, 3),
            plans_served=counters.served,
            requests_refused=counters.refused,
        )

    return app
