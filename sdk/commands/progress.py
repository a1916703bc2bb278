"""The commands' one progress display: a rich bar on stderr when stderr is a terminal, nothing otherwise.

Library code never draws: it takes a plain callback (``progress(message)``, ``progress(what, done, total)``,
...) and a command adapts :meth:`Bar.update` to it. stdout stays free for the command's JSON.
"""

from __future__ import annotations

import sys
from contextlib import contextmanager
from typing import Any, Iterator


class Bar:
    """One task of a progress display; every method is a no-op when nothing is drawn."""

    def __init__(self, progress: Any = None, task: Any = None) -> None:
        self._progress, self._task = progress, task

    def update(self, description: str | None = None, done: int | None = None, total: int | None = None) -> None:
        """Set the task's text, completed count and/or total (None leaves a field as it is)."""
        if self._progress is None:
            return
        fields = {"description": description, "completed": done, "total": total}
        self._progress.update(self._task, **{k: v for k, v in fields.items() if v is not None})


@contextmanager
def progress_bar(label: str, total: int | None = None) -> Iterator[Bar]:
    """A transient bar labelled ``label`` (``total`` None: unknown yet) on stderr while the block runs."""
    if not sys.stderr.isatty():
        yield Bar()
        return
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

    with Progress(SpinnerColumn(), TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), console=Console(stderr=True), transient=True) as progress:
        yield Bar(progress, progress.add_task(label, total=total))
