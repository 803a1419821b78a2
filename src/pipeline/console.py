"""The console every command and the report speak on, and its progress bars.

Progress and status go to stderr, so stdout stays clean for JSON (``grind bench``, ``grind plan
--json``).
"""

from __future__ import annotations

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

console = Console(stderr=True, highlight=False)
"""Progress and status go to stderr, so stdout stays clean for JSON (``grind bench``)."""


def progress() -> Progress:
    """A rich progress bar with counts and times, drawn on stderr."""
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=console,
        transient=False,
    )
