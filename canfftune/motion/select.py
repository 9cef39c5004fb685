"""The motion path a profile asks for (``[drive] motion``), with only the settings it uses."""

from __future__ import annotations

from ..bus.clock import MONOTONIC, Clock
from ..drive.drive import Drive
from .csp.path import CspPath
from .path import MotionPath
from .table import TablePath


def make_path(
    drive: Drive,
    *,
    poll_s: float = 0.02,
    timeout_factor: float = 3.0,
    timeout_margin_s: float = 5.0,
    clock: Clock = MONOTONIC,
) -> MotionPath:
    """The program-table path (polled every ``poll_s`` [s], a run may take ``timeout_factor``
    times its program plus ``timeout_margin_s`` [s]) unless the profile says ``motion =
    "csp"``: the CSP path (paced by the SYNC stream; ``[csp]`` bounds each cycle). Both wait
    with ``clock``."""
    if drive.profile.drive.motion == "csp":
        return CspPath(drive, clock=clock)
    return TablePath(drive, poll_s, timeout_factor, timeout_margin_s, clock)
