"""Progress bars of ``goalswarm eval`` and ``goalswarm demo`` (rich, on stderr).

The bars go to stderr, so stdout keeps only the commands' results (tables, paths); they are shown
when stderr is a terminal and the caller does not switch them off, and are no-ops otherwise.
"""

from __future__ import annotations

import sys
from typing import Any

__all__ = ["demo_progress", "eval_progress", "progress_wanted"]


def progress_wanted(disabled_by_flag: bool) -> bool:
    """Whether to draw a bar: stderr is a terminal and ``--no-progress`` was not given."""
    return not disabled_by_flag and sys.stderr.isatty()


def _console() -> Any:
    from rich.console import Console

    return Console(stderr=True)


def eval_progress(enabled: bool) -> Any:
    """Units done / total, elapsed time and ETA of an evaluation (a rich Progress)."""
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    return Progress(
        TextColumn("[bold]eval[/bold] {task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("units"),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
        console=_console(),
        disable=not enabled,
        transient=False,
    )


def demo_progress(enabled: bool) -> Any:
    """Ticks of the demo's budget, team coverage and each drone's state (a rich Progress).

    The task's fields ``coverage`` (text) and ``state`` (text) are updated by the caller.
    """
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    return Progress(
        TextColumn("[bold]demo[/bold]"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("ticks  coverage {task.fields[coverage]}  {task.fields[state]}"),
        TimeElapsedColumn(),
        console=_console(),
        disable=not enabled,
        transient=False,
    )
