"""How bag paths on the command line group into recording sessions."""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

_SPLIT = re.compile(r"^(?P<stem>.+)_(?P<part>\d+)$")
"""``rosbag record --split`` names the parts of one ROS 1 session ``<stem>_<n>.bag``."""


def group_sessions(paths: Sequence[Path]) -> list[list[Path]]:
    """Bag paths grouped into sessions, in the order given.

    A ROS 2 bag folder is one session however many files it was split into; ROS 1 files named
    ``<stem>_0.bag``, ``<stem>_1.bag``, ... in the same folder are the parts of one session
    (``rosbag record --split``); every other path is a session of its own.
    """
    groups: dict[tuple[Path, str], list[Path]] = {}
    for path in paths:
        match = _SPLIT.match(path.stem) if path.suffix == ".bag" else None
        key = (path.parent, match["stem"]) if match else (path, "")
        groups.setdefault(key, []).append(path)
    out = []
    for parts in groups.values():
        out.append(sorted(parts, key=lambda p: int(m["part"]) if (m := _SPLIT.match(p.stem)) else 0))
    return out
