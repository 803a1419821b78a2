"""The one exception type that reaches a user as a single line.

Code that detects bad input (a missing or corrupt mesh, NaN in a cloud, a params value out of
range, a foreign ROS bag) raises :class:`InputError` naming the file and the problem. The CLI
prints ``error: <message>`` and exits with status 2, with no traceback.
"""

from __future__ import annotations

from pathlib import Path


class InputError(Exception):
    """Bad input from the user: its message is the whole story, printed on one line."""

    def __init__(self, message: str, path: str | Path | None = None) -> None:
        self.path = None if path is None else Path(path)
        text = f"{self.path}: {message}" if self.path is not None else message
        super().__init__(text.replace("\n", " "))
