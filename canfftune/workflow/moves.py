"""The moves of a run as the workflow asks a motion path for them: what each records, and how
finely (:class:`~canfftune.motion.path.Move`).

- The test program records the identification's channels; the path may leave out all but what
  the fit and the loop's response use (:data:`FIT_CHANNELS`): not the drive's velocity (the
  fit takes the position's central difference), and not the current command where the probe
  move identified the current loop precisely (:func:`~canfftune.identify.current_loop.precise`;
  the trace then states that loop in its metadata, :func:`ident_metadata`). On a packed recorder
  the command is a third of the test program's upload (bench/tune_e2e.py --breakdown).
- A validation records the demand and the position; the one without feedforward needs its
  error only to :data:`NO_FF_ERROR_LSB_COUNTS` (its peak in whole counts, its RMS, its settling
  band), the one with feedforward relative to its range (its peak is printed to 4 digits of
  less than a count). With ``full`` it records what the loop's response is fitted from: the
  identification's channels.
"""

from __future__ import annotations

from ..config.objects import RecorderChannel
from ..identify.current_loop import CurrentLoop, loop_metadata, precise
from ..identify.trust import MAX_INVALID_SHARE
from ..motion.path import Guard, Move
from ..planning.trajectory import Trajectory

IDENT_CHANNELS: tuple[RecorderChannel, ...] = (
    "position_demand",
    "position_actual",
    "velocity_actual",
    "current_command",
    "current_actual",
)
VALIDATION_CHANNELS: tuple[RecorderChannel, ...] = ("position_demand", "position_actual")
#: the resolution [counts] the validation without feedforward needs its error at
NO_FF_ERROR_LSB_COUNTS = 0.25
#: of the identification's channels, what the fit and the loop response use (a motion path may
#: leave out the others, e.g. the demand it knows)
FIT_CHANNELS: tuple[RecorderChannel, ...] = ("position_actual", "current_command", "current_actual")


def probe_loop(loop: CurrentLoop | None) -> CurrentLoop | None:
    """The probe's current loop if the test program can do without the command (precise
    enough for the feedforward lead), else None."""
    return loop if loop is not None and precise(loop) else None


def identification_move(program: Trajectory, loop: CurrentLoop | None, guard: Guard) -> Move:
    """The test program's move; ``loop``: the probe's current loop (:func:`probe_loop`)."""
    fit = (
        FIT_CHANNELS
        if probe_loop(loop) is None
        else tuple(c for c in FIT_CHANNELS if c != "current_command")
    )
    return Move(
        program,
        IDENT_CHANNELS,
        "test program",
        needed=fit,
        guard=guard,
        max_invalid_share=MAX_INVALID_SHARE,  # more would not be trusted (identify.trust)
    )


def ident_metadata(loop: CurrentLoop | None) -> dict[str, str]:
    """The test program's trace metadata: the probe's current loop where the test program
    left the command out (:func:`identification_move`), else none."""
    used = probe_loop(loop)
    return {} if used is None else loop_metadata(used)


def validation_move(
    prog: Trajectory,
    label: str,
    guard: Guard,
    error_rad: float | None,
    counts_per_rad: float,
    *,
    with_ff: bool,
    full: bool,
) -> Move:
    """A validation move of ``prog`` (module docstring): expected to reach ``error_rad``
    [rad] (None: not known), the recorder at ``counts_per_rad``; from a just-enabled loop."""
    channels = IDENT_CHANNELS if full else VALIDATION_CHANNELS
    lsb = None if with_ff or full else NO_FF_ERROR_LSB_COUNTS / counts_per_rad
    return Move(
        prog,
        channels,
        label,
        True,
        guard=guard,
        error_rad=error_rad,
        error_lsb_rad=lsb,
        hold_lead_in=not full,
    )
