"""When a CSP run of a move is played again: the host spoilt it (late setpoints while a fresh
move moved, more invalid samples than the move can use)."""

from __future__ import annotations

from ..path import Move
from .frames import StreamStats


def spoilt(move: Move, st: StreamStats) -> tuple[int, int]:
    """How much the host spoilt a run of ``move``: late setpoints while moving (a fresh move),
    then invalid samples."""
    return (st.late_setpoints_moving if move.fresh else 0, st.invalid)


def why_again(move: Move, st: StreamStats) -> str | None:
    """Why a run of ``move`` is played again (None: it is not)."""
    if move.fresh and st.late_setpoints_moving:
        return (
            f"{st.late_setpoints_moving} setpoint(s) left the host too late for their SYNC while "
            "the axis moved, instead of judging a glitch"
        )
    share = move.max_invalid_share
    if share is not None and st.invalid > share * st.cycles:
        return (
            f"{st.invalid} of {st.cycles} samples invalid (host late), more than the "
            f"{100 * share:g} % an identification trusts"
        )
    return None
