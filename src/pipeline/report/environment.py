"""Where and from what the run came: the git commit, the installed package versions, the interpreter.

Asks git (a subprocess) and the installed distributions' metadata; used by ``grind report``
for its Settings and Package versions sections.
"""

from __future__ import annotations

import datetime as dt
import importlib.metadata
import platform
import subprocess
import sys
from pathlib import Path

from pipeline.report.inputs import Environment

VERSION_PACKAGES = (
    "csa-mbrl-grinding", "numpy", "scipy", "torch", "numba", "scikit-learn", "open3d-cpu", "trimesh",
    "mlflow", "dvc", "pandas", "matplotlib",
)  # fmt: skip
"""Packages whose installed versions the report lists."""


def _git(args: list[str], cwd: Path) -> str | None:
    try:
        out = subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, timeout=20, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def environment(repo: Path) -> Environment:
    """The git commit of ``repo`` (``unknown`` outside a repository), versions, interpreter."""
    commit = _git(["rev-parse", "HEAD"], repo)
    status = _git(["status", "--porcelain", "--untracked-files=no"], repo) if commit else None
    versions = {}
    for name in VERSION_PACKAGES:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return Environment(
        commit=commit or "unknown",
        dirty=None if status is None else bool(status),
        versions=versions,
        python=sys.version.split()[0],
        platform=platform.platform(),
        generated=dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M:%S UTC"),
    )
