"""Which stages a DVC experiment ran, from its ``dvc.lock`` beside its baseline's, and what
they wrote: headline folders and stage times.

An experiment run on some stages (``robustness.stages``, :mod:`pipeline.io.robustness_config`)
commits the files of every other stage as its baseline left them. Those measure the default
cell, not the experiment's. A stage ran in the experiment when its ``dvc.lock`` entry (command,
dependencies' hashes, params, outputs' hashes) differs from the baseline's; a stage DVC restored
from its cache, or did not run, keeps the baseline's entry.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from pathlib import PurePosixPath
from typing import Any

ReadFile = Callable[[str, str], str | None]
"""``read(rev, path)``: the text of a repository file at a revision (``"workspace"``: on disk), or None."""


def _lock_stages(read: ReadFile, rev: str) -> dict[str, Any] | None:
    import yaml

    text = read(rev, "dvc.lock")
    try:
        data = yaml.safe_load(text) if text is not None else None
    except yaml.YAMLError:
        return None
    stages = data.get("stages") if isinstance(data, dict) else None
    return stages if isinstance(stages, dict) else None


def _outs(entry: Mapping[str, Any]) -> list[str]:
    paths = [o.get("path") for o in entry.get("outs") or [] if isinstance(o, dict)]
    return [str(p).removeprefix("./") for p in paths if p]


def all_stages(read: ReadFile | None, rev: str) -> dict[str, list[str]]:
    """Stage name -> its output paths, for every stage of ``dvc.lock`` at ``rev`` (none where it
    cannot be read)."""
    stages = _lock_stages(read, rev) if read is not None else None
    return {name: _outs(e) for name, e in (stages or {}).items() if isinstance(e, dict)}


def rerun_stages(read: ReadFile | None, rev: str, baseline: str) -> dict[str, list[str]] | None:
    """Stage name -> its output paths, for each stage whose ``dvc.lock`` entry at ``rev``
    differs from the one at ``baseline``; None where either ``dvc.lock`` cannot be read."""
    if read is None:
        return None
    ran, base = _lock_stages(read, rev), _lock_stages(read, baseline)
    if ran is None or base is None:
        return None
    out: dict[str, list[str]] = {}
    for stage, entry in ran.items():
        if isinstance(entry, dict) and entry != base.get(stage):
            out[stage] = _outs(entry)
    return out


def _under(path: str, root: str) -> tuple[str, ...] | None:
    """The parts of ``path`` below ``root``, or None when it is not below it."""
    p, r = PurePosixPath(path), PurePosixPath(root.replace("\\", "/").strip("/"))
    if len(p.parts) > len(r.parts) and p.parts[: len(r.parts)] == r.parts:
        return p.parts[len(r.parts) :]
    return None


def headline_folders(stages: Mapping[str, list[str]], headline_dir: str) -> set[str]:
    """The folders under ``headline_dir`` that these stages write."""
    return {rest[0] for outs in stages.values() for path in outs if (rest := _under(path, headline_dir))}


def stage_times(
    read: ReadFile | None, rev: str, stages: Mapping[str, list[str]], timings_dir: str
) -> dict[str, dict[str, Any]]:
    """Stage name -> ``{"seconds", "workers", "threads_per_worker", "cores"}`` from the timing
    file each of ``stages`` wrote under ``timings_dir`` (``grind <stage> --timing``) at ``rev``;
    a stage without a readable one is left out."""
    times: dict[str, dict[str, Any]] = {}
    if read is None:
        return times
    for stage, outs in stages.items():
        for path in outs:
            if _under(path, timings_dir) is None or not path.endswith(".json"):
                continue
            text = read(rev, path)
            try:
                data = json.loads(text) if text is not None else None
            except json.JSONDecodeError:
                data = None
            if isinstance(data, dict) and isinstance(data.get("seconds"), (int, float)):
                compute = data.get("compute")
                times[stage] = {
                    "seconds": float(data["seconds"]),
                    **(compute if isinstance(compute, dict) else {}),
                }
    return times
