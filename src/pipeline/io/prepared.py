"""Reading a prepared object back: ``<clouds_dir>/<name>/{initial.ply, target.ply, meta.json}``."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.errors import InputError
from pipeline.io.clouds import read_cloud
from pipeline.io.metadata import read_meta
from pipeline.objects.prepared import PreparedObject


def load_prepared(clouds_dir: Path, name: str) -> PreparedObject:
    """Read ``<clouds_dir>/<name>/{initial.ply, target.ply, meta.json}``."""
    folder = Path(clouds_dir) / name
    meta = read_meta(folder / "meta.json")
    try:
        lower = np.asarray(meta["action_bounds"]["lower"], dtype=np.float64)
        upper = np.asarray(meta["action_bounds"]["upper"], dtype=np.float64)
    except (KeyError, TypeError, ValueError):
        raise InputError("no valid action_bounds (re-run `grind prepare`)", folder / "meta.json") from None
    if lower.shape != (3,) or upper.shape != (3,) or not np.all(lower < upper):
        raise InputError("action_bounds must be two lists of 3 with lower < upper", folder / "meta.json")
    initial = read_cloud(folder / "initial.ply")
    target = read_cloud(folder / "target.ply")
    return PreparedObject(name, initial, target, lower, upper, meta)
