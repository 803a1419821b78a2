"""How bag paths on the command line group into recording sessions (RECORDING.md, Containers)."""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

_SPLIT = re.compile(r"^(?P<stem>.+)_(?P<part>\d+)$")
"""``rosbag record --split`` names the parts of one ROS 1 session ``<stem>_<n>.bag``."""


def is_ros2_bag(path: Path) -> bool:
    """A ROS 2 bag folder: a folder with a ``metadata.yaml``."""
    return path.is_dir() and (path / "metadata.yaml").is_file()


def bags_in(folder: Path) -> list[Path]:
    """The bags a folder of sessions holds, in name order: its ``.bag`` files and ROS 2 bag
    folders (hidden entries, such as a writer's temporary folder, left out); not recursive."""
    found = [
        p
        for p in folder.iterdir()
        if not p.name.startswith(".") and ((p.is_file() and p.suffix == ".bag") or is_ros2_bag(p))
    ]
    return sorted(found, key=lambda p: p.name)


def expand_folders(paths: Sequence[Path]) -> list[Path]:
    """Every path as given, except a folder that is not a ROS 2 bag but holds bags (a folder of
    sessions), which becomes its bags in name order. A folder holding no bag stays as given (the
    reader names it)."""
    out: list[Path] = []
    for path in map(Path, paths):
        inner = bags_in(path) if path.is_dir() and not is_ros2_bag(path) else []
        out.extend(inner or [path])
    return out


def group_sessions(paths: Sequence[Path]) -> list[list[Path]]:
    """Bag paths grouped into sessions, in the order given.

    A folder of sessions (:func:`expand_folders`) is its bags, in name order. A ROS 2 bag folder
    is one session however many files it was split into; ROS 1 files named ``<stem>_0.bag``,
    ``<stem>_1.bag``, ... in the same folder are the parts of one session (``rosbag record
    --split``); every other path is a session of its own. A session's name (the step table's
    ``session``) is the bag's name without its extension.
    """
    groups: dict[tuple[Path, str], list[Path]] = {}
    for path in expand_folders(paths):
        match = _SPLIT.match(path.stem) if path.suffix == ".bag" else None
        key = (path.parent, match["stem"]) if match else (path, "")
        groups.setdefault(key, []).append(path)
    out = []
    for parts in groups.values():
        out.append(sorted(parts, key=lambda p: int(m["part"]) if (m := _SPLIT.match(p.stem)) else 0))
    return out
