"""How long an operator waits for the next cut: a fresh ``grind plan`` process against a warm
``grind serve`` answering ``POST /plan``, on a scan of about 10K points. Prints one JSON line.

    .venv/bin/python scripts/bench_plan.py                    # tests/test_serve.py's tiny setup
    .venv/bin/python scripts/bench_plan.py --profile default  # params.yaml: D = 1024, K = 1000, H = 5

It builds a scratch project (object A prepared, a CSDM fitted to the virtual cell's deviation law
on the six robot inputs, saved as ``grind train`` saves one; the scan of the initial part by the
virtual scanner), runs ``grind plan`` once untimed (so the compiled kernels are in the cache, as
on an operator's machine after the first call), then times ``--fresh`` fresh processes, starts
``grind serve``, and times ``--warm`` requests from the client's side. Measured here, never
asserted in a test.
"""

from __future__ import annotations

import argparse
import http.client
import json
import os
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
INPUTS = ("V_geom", "w", "h", "d", "roll", "pitch")
TINY = {
    "prepare": {"n_points": 512, "oversample": 8},
    "recording": {"state_points": 512},
    "mpc": {"n_samples": 64, "horizon": 2},
}
"""The tiny setup of ``tests/test_cell_cli.py`` and ``tests/test_serve.py``."""


def grind() -> list[str]:
    script = Path(sys.executable).with_name("grind")
    return [str(script)] if script.is_file() else [sys.executable, "-m", "pipeline.cli"]


def build_project(work: Path, profile: str) -> dict[str, int]:
    """Object A prepared, a CSDM at ``models/bench`` and ``data/scans/scan.ply`` in ``work``."""
    import trimesh

    from pipeline import tracking
    from pipeline.io.clouds import write_cloud
    from pipeline.models.csdm import CSDM
    from pipeline.models.stop import StopModel
    from pipeline.sim.resistance import ResistanceModel
    from pipeline.sim.scanner import ScannerModel, scan_mesh

    shutil.copytree(ROOT / "data/objects", work / "data/objects", dirs_exist_ok=True)
    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    params["objects"] = {"A": params["objects"]["A"]}
    if profile == "tiny":
        for section, values in TINY.items():
            params[section].update(values)
    (work / "params.yaml").write_text(yaml.safe_dump(params))
    subprocess.run(
        [*grind(), "prepare", "--out-dir", "data/clouds"], cwd=work, check=True, capture_output=True
    )
    rng = np.random.default_rng(0)
    n = 60
    v = rng.uniform(0.05, 3.5, n)
    feats = np.stack([v, rng.uniform(5.0, 40.0, n), rng.uniform(5.0, 40.0, n), 1.5 * v], axis=1)
    acts = np.stack([rng.uniform(-25.0, 25.0, n), rng.uniform(-25.0, 25.0, n), np.zeros(n)], axis=1)
    dz, phys = ResistanceModel().sample_deviation(feats, acts, rng)
    x, ok = np.c_[feats, acts[:, :2]], ~phys.protective_stop
    stop = StopModel.fit(x, phys.protective_stop, INPUTS, 10.0)
    tracking.save_csdm(CSDM(INPUTS, n_restarts=0, stop=stop).fit(x[ok], dz[ok], rng), work / "models/bench")
    mesh = trimesh.load(work / "data/objects/A_initial.stl")
    scan = scan_mesh(mesh, ScannerModel(), np.random.default_rng(1)).points
    (work / "data/scans").mkdir(parents=True, exist_ok=True)
    write_cloud(work / "data/scans/scan.ply", scan)
    return {
        "scan_points": len(scan),
        "state_points": int(params["recording"]["state_points"]),
        "K": int(params["mpc"]["n_samples"]),
        "H": int(params["mpc"]["horizon"]),
    }


def plan_once(work: Path) -> tuple[float, float]:
    """Wall time of one fresh ``grind plan --json`` process, and the command's own ``seconds``."""
    args = [*grind(), "plan", "--scan", "data/scans/scan.ply", "--object", "A", "--model", "models/bench"]
    started = time.perf_counter()
    out = subprocess.run([*args, "--json"], cwd=work, check=True, capture_output=True, text=True)
    wall = time.perf_counter() - started
    return wall, float(json.loads(out.stdout.strip().splitlines()[-1])["seconds"])


def post(port: int, body: bytes) -> float:
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=600)
    started = time.perf_counter()
    try:
        conn.request("POST", "/plan", body=body, headers={"Content-Type": "application/octet-stream"})
        answer = conn.getresponse()
        text = answer.read()
    finally:
        conn.close()
    if answer.status != 200:
        raise RuntimeError(f"POST /plan answered {answer.status}: {text[:300]!r}")
    return time.perf_counter() - started


def serve_and_time(work: Path, requests: int) -> tuple[float, list[float]]:
    """Seconds until ``grind serve`` answers ``/health``, and the wall time of each request."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = int(s.getsockname()[1])
    args = [
        "serve",
        "--object",
        "A",
        "--model",
        "models/bench",
        "--port",
        str(port),
        "--log-level",
        "warning",
    ]
    started = time.perf_counter()
    proc = subprocess.Popen([*grind(), *args], cwd=work, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        while True:
            if proc.poll() is not None:
                raise RuntimeError(
                    f"grind serve exited: {proc.stderr.read().decode()[-2000:] if proc.stderr else ''}"
                )
            try:
                conn = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
                conn.request("GET", "/health")
                if conn.getresponse().status == 200:
                    break
            except OSError:
                time.sleep(0.2)
        ready = time.perf_counter() - started
        body = (work / "data/scans/scan.ply").read_bytes()
        return ready, [post(port, body) for _ in range(requests)]
    finally:
        proc.terminate()
        proc.wait(timeout=60)


def summary(values: list[float]) -> dict[str, float]:
    return {
        "median": round(statistics.median(values), 3),
        "min": round(min(values), 3),
        "max": round(max(values), 3),
        "n": len(values),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--profile", choices=("tiny", "default"), default="tiny")
    parser.add_argument("--fresh", type=int, default=3, help="Fresh `grind plan` processes to time.")
    parser.add_argument("--warm", type=int, default=10, help="Warm POST /plan requests to time.")
    parser.add_argument("--workdir", type=Path, help="Build the scratch project here (kept).")
    args = parser.parse_args()
    work = args.workdir or Path(tempfile.mkdtemp(prefix="bench-plan-"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        setup = build_project(work, args.profile)
        plan_once(work)  # untimed: the kernels compile into the cache at most once
        fresh = [plan_once(work) for _ in range(args.fresh)]
        ready, warm = serve_and_time(work, args.warm)
    finally:
        if args.workdir is None:
            shutil.rmtree(work, ignore_errors=True)
    record = {
        "profile": args.profile,
        **setup,
        "fresh_plan_s": summary([w for w, _ in fresh]),
        "fresh_plan_command_s": summary([c for _, c in fresh]),
        "serve_ready_s": round(ready, 3),
        "warm_plan_s": summary(warm),
        "cpus": os.cpu_count(),
        "load_avg_1min": round(os.getloadavg()[0], 2),
    }
    print(json.dumps(record))


if __name__ == "__main__":
    main()
