"""The rich consoles the commands print to (stdout for results, stderr for progress/errors).

Each is made on its first use (rich loads only when something is printed, not for ``--help``).
Output that goes to a file or a pipe is not wrapped at 80 columns: lines and table cells stay
whole (:data:`UNWRAPPED_WIDTH`), so a script or a log gets every value.
"""

from __future__ import annotations

import sys
from typing import TYPE_CHECKING, Any, cast

if TYPE_CHECKING:
    from rich.console import Console

#: the width [characters] rich lays out output for that is not a terminal
UNWRAPPED_WIDTH = 1000


_MADE: dict[bool, Console] = {}


def rich_console(stderr: bool) -> Console:
    """The rich Console on stdout (or ``stderr``), made on the first call; what rich's own
    classes (Progress) are given."""
    if stderr not in _MADE:
        from rich.console import Console

        stream = sys.stderr if stderr else sys.stdout
        terminal = stream is not None and stream.isatty()
        _MADE[stderr] = Console(stderr=stderr, width=None if terminal else UNWRAPPED_WIDTH)
    return _MADE[stderr]


class _OnFirstUse:
    """Stands for :func:`rich_console` until it is first used (its methods, e.g. ``print``)."""

    def __init__(self, stderr: bool) -> None:
        self._stderr = stderr

    def __getattr__(self, name: str) -> Any:
        return getattr(rich_console(self._stderr), name)


console = cast("Console", _OnFirstUse(stderr=False))
err_console = cast("Console", _OnFirstUse(stderr=True))
