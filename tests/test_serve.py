"""``grind serve`` as an operator runs it: a real process on a free port of 127.0.0.1, asked over HTTP.

A scratch project (object A prepared small, as in ``tests/test_cell_cli.py``, and a CSDM fitted to
the virtual cell's deviation law on the six robot inputs and saved as ``grind train`` saves one)
serves its planner; a PLY scan posted to it, and a bag named in JSON, get exactly the plan ``grind
plan --json`` prints for the same scan; bad bodies, paths outside the data folder and oversized
bodies get a 4xx and one line of JSON. How fast it answers is measured by
``scripts/bench_plan.py``, never asserted here.
"""

from __future__ import annotations

import http.client
import json
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from pipeline.cli import app

INPUTS = ("V_geom", "w", "h", "d", "roll", "pitch")
MAX_BODY_MIB = 1.0
STARTUP_S = 600.0
"""The first start on a machine compiles the kernels (minutes on 2 cores); later ones load them."""


def run(*args: str, code: int = 0) -> str:
    result = CliRunner().invoke(app, list(args))
    assert result.exit_code == code, result.output
    return result.output


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def request(
    port: int, method: str, path: str, body: bytes | None = None, content_type: str | None = None
) -> tuple[int, str]:
    """``(status, body text)`` of one HTTP request to the server."""
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=120)
    headers = {"Content-Type": content_type} if content_type else {}
    try:
        conn.request(method, path, body=body, headers=headers)
        answer = conn.getresponse()
        return answer.status, answer.read().decode()
    finally:
        conn.close()


def post_json(port: int, spec: object) -> tuple[int, str]:
    return request(port, "POST", "/plan", json.dumps(spec).encode(), "application/json")


def fit_csdm(n: int, rng: np.random.Generator):  # type: ignore[no-untyped-def]
    """A CSDM on the six robot inputs, fitted to the virtual cell's deviation law."""
    from pipeline.models.csdm import CSDM
    from pipeline.models.stop import StopModel
    from pipeline.sim.resistance import ResistanceModel

    v = rng.uniform(0.05, 3.5, n)
    feats = np.stack([v, rng.uniform(5.0, 40.0, n), rng.uniform(5.0, 40.0, n), 1.5 * v], axis=1)
    acts = np.stack([rng.uniform(-25.0, 25.0, n), rng.uniform(-25.0, 25.0, n), np.zeros(n)], axis=1)
    dz, phys = ResistanceModel().sample_deviation(feats, acts, rng)
    x, ok = np.c_[feats, acts[:, :2]], ~phys.protective_stop
    stop = StopModel.fit(x, phys.protective_stop, INPUTS, 10.0)
    return CSDM(INPUTS, n_restarts=0, stop=stop).fit(x[ok], dz[ok], rng)


def one_error_line(status: int, text: str, code: int) -> str:
    assert status == code, (status, text)
    assert "\n" not in text.strip() and "Traceback" not in text, text
    answer = json.loads(text)
    assert list(answer) == ["error"] and answer["error"], text
    return str(answer["error"])


def printed_json(printed: str) -> dict[str, object]:
    return dict(json.loads(printed.strip().splitlines()[-1]))


def assert_same_plan(answer: dict[str, object], expected: dict[str, object]) -> None:
    """The same keys in the same order, the same plane and flags, the same numbers (``seconds``
    aside) to rounding: Open3D's ICP sums in parallel, so a registration of the same scan may end
    in other last digits from one call to the next (about 1e-15 relative)."""
    assert list(answer) == list(expected)
    for key, value in expected.items():
        if key != "seconds":
            exact = not isinstance(value, float) or key in ("roll_deg", "pitch_deg", "z_mm")
            assert answer[key] == (value if exact else pytest.approx(value, rel=1e-9, abs=1e-12)), key


@pytest.fixture(scope="module")
def served(small_cell_project: Any) -> Iterator[tuple[Path, int]]:
    """A scratch project with a scan and a bag under ``data/``, and ``grind serve`` running on it."""
    import trimesh

    from pipeline import tracking
    from pipeline.io.bags import write_session
    from pipeline.io.clouds import write_cloud
    from pipeline.io.recording import CommandMsg, ScanMsg, Session
    from pipeline.sim.scanner import ScannerModel, scan_mesh

    work, _ = small_cell_project("serve")
    mp = pytest.MonkeyPatch()
    mp.chdir(work)
    proc = None
    try:
        run("prepare", "--out-dir", "data/clouds")
        tracking.save_csdm(fit_csdm(40, np.random.default_rng(0)), work / "models/tiny")
        port = free_port()
        log = (work / "serve.log").open("w")
        proc = subprocess.Popen(
            [sys.executable, "-m", "pipeline.cli", "serve", "--object", "A", "--model", "models/tiny",
             "--port", str(port), "--max-body-mib", str(MAX_BODY_MIB), "--log-level", "warning"],
            cwd=work, stdout=log, stderr=subprocess.STDOUT, env={**os.environ, "NO_COLOR": "1"},
        )  # fmt: skip
        # Scans while the server starts: one PLY, one bag (a scan, a plane above the part, a scan).
        mesh = trimesh.load(work / "data/objects/A_initial.stl")
        scans = [scan_mesh(mesh, ScannerModel(), np.random.default_rng(s)).points for s in (1, 2, 3)]
        t1, t2, t3, end = (k * 1_000_000_000 for k in (1, 2, 3, 4))
        for folder in ("data/scans", "data/bags"):
            (work / folder).mkdir(parents=True)
        write_cloud(work / "data/scans/a.ply", scans[0])
        session = Session(
            name="s", sources=(), end_ns=end,
            scans=(ScanMsg(t1, "workpiece", scans[1]), ScanMsg(t3, "workpiece", scans[2])),
            commands=(CommandMsg(t2, "workpiece", np.array([2.0, -3.0, 60.0])),),
            wrench_stamps_ns=np.zeros(0, dtype=np.int64), forces_n=np.zeros((0, 3)),
            torques_nm=np.zeros((0, 3)), wrench_frame_ids=(), stop_stamps_ns=np.zeros(0, dtype=np.int64),
            has_stop_topic=True,
        )  # fmt: skip
        write_session(work / "data/bags/s.bag", session, "ros1")
        deadline = time.monotonic() + STARTUP_S
        while True:
            assert proc.poll() is None, (work / "serve.log").read_text()
            try:
                if request(port, "GET", "/health")[0] == 200:
                    break
            except OSError:
                pass
            assert time.monotonic() < deadline, "grind serve did not answer /health in time"
            time.sleep(0.5)
        yield work, port
    finally:
        if proc is not None:
            proc.terminate()
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        mp.undo()


def test_a_posted_ply_scan_gets_the_plan_grind_plan_prints(served: tuple[Path, int]) -> None:
    work, port = served
    body = (work / "data/scans/a.ply").read_bytes()
    status, text = request(port, "POST", "/plan", body, "application/octet-stream")
    assert status == 200, text
    assert "\n" not in text.strip()
    answer = json.loads(text)
    printed = run("plan", "--scan", "data/scans/a.ply", "--object", "A", "--model", "models/tiny", "--json")
    assert_same_plan(answer, printed_json(printed))
    assert answer["finished"] is False and answer["z_mm"] is not None
    # The format named, not sniffed; the same seed again: the same plan (no state kept between plans).
    status, again = request(port, "POST", "/plan?format=ply&seed=0", body, "application/octet-stream")
    assert status == 200
    assert_same_plan(json.loads(again), answer)
    health = json.loads(request(port, "GET", "/health")[1])
    assert health["object"] == "A" and health["model"] == "models/tiny"
    assert health["plans_served"] >= 2 and health["uptime_s"] > 0


def test_a_bag_named_in_json_gets_the_plan_grind_plan_prints(served: tuple[Path, int]) -> None:
    _, port = served
    status, text = post_json(port, {"bag": "data/bags/s.bag"})
    assert status == 200, text
    printed = run("plan", "--scan", "data/bags/s.bag", "--object", "A", "--model", "models/tiny", "--json")
    assert_same_plan(json.loads(text), printed_json(printed))


def test_bad_bodies_get_a_4xx_and_one_line_of_json(served: tuple[Path, int]) -> None:
    from pipeline.io.clouds import write_cloud

    work, port = served
    assert "not a PLY or PCD" in one_error_line(*request(port, "POST", "/plan", b"hello, no cloud"), 400)
    points = np.random.default_rng(0).uniform(0.0, 30.0, (800, 3))
    points[::7] = np.nan
    write_cloud(work / "nan.ply", points)
    nan = (work / "nan.ply").read_bytes()
    assert "NaN" in one_error_line(*request(port, "POST", "/plan", nan, "application/octet-stream"), 422)
    write_cloud(work / "few.ply", points[1:40:7])
    few = (work / "few.ply").read_bytes()
    assert "points" in one_error_line(*request(port, "POST", "/plan?format=ply", few), 422)
    one_error_line(*request(port, "POST", "/plan", b"{not json", "application/json"), 400)
    one_error_line(*post_json(port, {"bag": 3}), 400)
    one_error_line(*request(port, "POST", "/plan?format=obj", nan), 400)
    assert "no such file" in one_error_line(*post_json(port, {"bag": "data/bags/missing.bag"}), 404)
    one_error_line(*request(port, "GET", "/plan"), 405)


def test_paths_outside_the_data_folders_are_refused(served: tuple[Path, int]) -> None:
    work, port = served
    for outside in ("/etc/hostname", "params.yaml", "data/../params.yaml", str(work / "models/tiny/MLmodel")):
        assert "outside" in one_error_line(*post_json(port, {"bag": outside}), 403), outside
    (work / "data/link").symlink_to(work / "models")
    one_error_line(*post_json(port, {"bag": "data/link/tiny/MLmodel"}), 403)


def test_an_oversized_body_gets_413(served: tuple[Path, int]) -> None:
    _, port = served
    body = b"ply\n" + b"\0" * int(1.5 * MAX_BODY_MIB * 2**20)
    assert "limit" in one_error_line(*request(port, "POST", "/plan", body, "application/octet-stream"), 413)
    # Still serving afterwards.
    assert request(port, "GET", "/health")[0] == 200


def test_the_api_is_described(served: tuple[Path, int]) -> None:
    _, port = served
    status, text = request(port, "GET", "/openapi.json")
    spec = json.loads(text)
    assert status == 200 and {"/plan", "/health"} <= set(spec["paths"])
    assert "application/octet-stream" in spec["paths"]["/plan"]["post"]["requestBody"]["content"]
    assert request(port, "GET", "/docs")[0] == 200
