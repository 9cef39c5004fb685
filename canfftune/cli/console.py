"""The rich consoles the commands print to (stdout for results, stderr for progress/errors)."""

from __future__ import annotations

from rich.console import Console

console = Console()
err_console = Console(stderr=True)
