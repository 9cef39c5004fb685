"""The motion path a profile asks for (``[drive] motion``), with only the settings it uses."""

from __future__ import annotations

from ..bus.clock import MONOTONIC, Clock
from ..drive.drive import Drive
from .csp.path import CspPath
from .path import MotionPath
from .table import Polling, TablePath


def make_path(drive: Drive, polling: Polling | None = None, clock: Clock = MONOTONIC) -> MotionPath:
    """The program-table path (waiting for its program as ``polling`` says) unless the
    profile says ``motion = "csp"``: the CSP path (paced by the SYNC stream; ``[csp]`` bounds
    each cycle, so it takes no polling). Both wait with ``clock``."""
    if drive.profile.drive.motion == "csp":
        return CspPath(drive, clock=clock)
    return TablePath(drive, polling, clock)
