"""The console every command and the report speak on, and its progress bars.

Progress and status go to stderr, so stdout stays clean for JSON (``grind bench``, ``grind plan
--json``). Nothing printed is wrapped, whatever the terminal's width (``soft_wrap``): a problem or
an error is one line a log can be grepped for (RECORDING.md), and :func:`line` prints text that
is not ours (a file name, a frame id, a rosbags message) as such, without rich markup.
"""

from __future__ import annotations

import re

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

console = Console(stderr=True, highlight=False, soft_wrap=True)
"""Progress and status go to stderr, so stdout stays clean for JSON (``grind bench``)."""

_BREAKS = re.compile(r"\s*[\r\n]+\s*")


def one_line(text: str) -> str:
    """``text`` with its line breaks (and the blanks around them) collapsed into one space."""
    return _BREAKS.sub(" ", text).strip()


def line(text: str) -> None:
    """Print ``text`` on stderr as one line: never wrapped, no markup, line breaks collapsed."""
    console.print(one_line(text), soft_wrap=True, markup=False, highlight=False)


class _Progress(Progress):
    """rich's progress, less the blank line it prints on stopping in a file or pipe when no bar
    was ever added (a command that failed before its first bar)."""

    def stop(self) -> None:
        if self.tasks or self.disable:
            super().stop()
            return
        self.live.transient = True
        self.live.stop()


def progress() -> Progress:
    """A rich progress bar with counts and times, drawn on stderr."""
    return _Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=console,
        transient=False,
    )
