"""Progress and step lines on stderr (stdout stays clean for --json), with rich."""

from __future__ import annotations

from collections.abc import Callable

from rich.markup import escape
from rich.progress import (
    BarColumn,
    DownloadColumn,
    MofNCompleteColumn,
    Progress,
    TaskProgressColumn,
    TextColumn,
    TimeElapsedColumn,
    TransferSpeedColumn,
)

from .console import err_console, rich_console


class RichReporter:
    """The tune workflow's Reporter: one line per step, a progress bar per transfer/run."""

    def __init__(self, quiet: bool = False) -> None:
        self.quiet = quiet
        self._progress: Progress | None = None

    def step(self, text: str) -> None:
        """One line on stderr."""
        if not self.quiet:
            err_console.print(f"[bold cyan]•[/] {escape(text)}", highlight=False)

    def progress(self, label: str, total: float, unit: str) -> Callable[[float, float], None]:
        """A rich progress bar (bytes for ``unit`` "B"); the callback updates it."""
        self.end_progress()
        if self.quiet:
            return lambda done, total: None
        cols = [TextColumn(f"  {escape(label)}"), BarColumn(), TaskProgressColumn()]
        cols += (
            [DownloadColumn(), TransferSpeedColumn()]
            if unit == "B"
            else [MofNCompleteColumn(), TimeElapsedColumn()]
        )
        prog = Progress(*cols, console=rich_console(stderr=True), transient=False)
        prog.start()
        task = prog.add_task(label, total=total)
        self._progress = prog

        def update(done: float, total: float) -> None:
            prog.update(task, completed=done, total=total)

        return update

    def end_progress(self) -> None:
        """Stop the bar (it stays on screen)."""
        if self._progress is not None:
            self._progress.stop()
            self._progress = None
