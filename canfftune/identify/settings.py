"""How a fit conditions the data (:class:`FitSettings`) and which current it may fit: plain
values, no numpy, so that a profile or the command line can name them without loading the
numerics."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

#: which current to fit: measured if the trace has it ("auto"), only measured, or the command
CurrentChoice = Literal["auto", "measured", "command"]
CURRENT_CHOICES: tuple[CurrentChoice, ...] = ("auto", "measured", "command")


@dataclass(frozen=True)
class FitSettings:
    """How to condition the data: filter (order, cutoff [Hz]), exclusion (speed [rad/s], guard
    [s]), the current ("auto": measured if present, else the command through the current-loop
    model, time constant ``current_loop_tau_s`` [s]); ``rough``: no excitation check (probe);
    ``jerk_term``: a fifth regressor, the jerk, for a capture slower than the drive's loop (the
    part of the loop's ripple between samples that such a capture aliases to the jerk)."""

    cutoff_hz: float = 88.0
    filter_order: int = 2
    min_speed_rad_s: float = 3.0
    guard_s: float = 0.01
    current: CurrentChoice = "auto"
    current_loop_tau_s: float = 0.0
    filter_sign: bool = True
    rough: bool = False
    jerk_term: bool = False
