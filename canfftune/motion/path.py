"""The one interface of every way to move the axis and capture what the drive did.

The workflow calls only :class:`MotionPath`: run this trajectory and return the recording in
drive units, keep the feedforward gains where this path's drive uses them, stop. One module per
path: :mod:`canfftune.motion.table` (the drive's program table and recorder) and
:mod:`canfftune.motion.csp` (CiA 402 cyclic synchronous position over PDOs);
:func:`canfftune.motion.select.make_path` picks the one the profile asks for.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from ..config.objects import ObjectRef, RecorderChannel
from ..drive.gains import GainStore
from ..drive.recording import Recording
from ..drive.settings import Setting
from ..identify.current_loop import CurrentLoop, applied_current
from ..identify.refine import FeedforwardBasis
from ..identify.signals import FloatArray
from ..planning.trajectory import Trajectory


class Reporter(Protocol):
    """How the workflow tells the user what it is doing."""

    def step(self, text: str) -> None:
        """One line: what happens now."""
        ...

    def progress(self, label: str, total: float, unit: str) -> Callable[[float, float], None]:
        """Start a progress bar (``unit`` "B" for bytes, else a count); the returned callback
        takes (done, total)."""
        ...

    def end_progress(self) -> None:
        """End the progress bar, if one is shown."""
        ...


class QuietReporter:
    """A Reporter that says nothing (benches, tests, scripted runs)."""

    def step(self, text: str) -> None:
        """Say nothing."""

    def progress(self, label: str, total: float, unit: str) -> Callable[[float, float], None]:
        """A callback that does nothing."""
        return lambda done, total: None

    def end_progress(self) -> None:
        """Nothing to end."""


@dataclass(frozen=True)
class Guard:
    """The tool's own live limits of a move, on top of the drive's: the |current| [A] and the
    |following error| [rad] at which a path that sees them as they arrive stops the move (None:
    not watched)."""

    current_a: float | None = None
    following_error_rad: float | None = None

    def following_error_crossed(self, rad: float, label: str) -> str | None:
        """The line that stops the ``label`` move where ``|rad|`` [rad] is beyond the guard's
        following error (None: within it, or not watched)."""
        window = self.following_error_rad
        if window is None or abs(rad) <= window:
            return None
        return (
            f"the following error reached {abs(rad):.3g} rad during the {label}, above the "
            f"run's limit {window:.3g} rad (below the window: [limits] following_error_rad, "
            "0x6065): stopped"
        )


@dataclass(frozen=True)
class Move:
    """One run of a motion path, built without I/O: the trajectory (relative to where the axis
    stands), the channels to record, the label messages name it by, and whether to start from a
    just-enabled position loop (``fresh``: no integrator state or stick-slip left over from the
    previous run). ``needed``: the channels the workflow uses, of ``channels`` (empty: all); a
    path may leave out the others where recording them costs bus time. ``hold_lead_in``: the
    workflow uses the recording only from the last standstill sample before the trajectory
    first moves (the standstill before it settles the loop); a path may hold that standstill
    instead of playing and recording it (the recording then starts at that sample).
    ``guard``: the live limits (:class:`Guard`). ``error_rad``: the peak |following error|
    [rad] the move is expected to reach (a prediction or a bound; None: not known); a path may
    record the error in a format sized by it, and records the move again in full where the
    error left that format. ``error_lsb_rad``: the resolution [rad] the workflow needs the
    error at where it uses only its peak, RMS and settling (None: relative to its range, as a
    fit needs); a path may record it that coarsely. ``max_invalid_share``: a path that marks
    samples invalid (a host's late setpoints) plays the move again, up to its attempts, while
    more than this share of them are (None: never for that reason)."""

    traj: Trajectory
    channels: tuple[RecorderChannel, ...]
    label: str
    fresh: bool = False
    needed: tuple[RecorderChannel, ...] = ()
    hold_lead_in: bool = False
    guard: Guard = Guard()
    error_rad: float | None = None
    error_lsb_rad: float | None = None
    max_invalid_share: float | None = None


class MotionPath(Protocol):
    """Moves the axis along a trajectory and records the named channels."""

    @property
    def gains(self) -> GainStore:
        """Where this path's feedforward gains live (read for the backup, written, verified)."""
        ...

    def play(self, move: Move, ui: Reporter) -> Recording:
        """Run ``move`` and return the recording (drive units)."""
        ...

    def stop(self) -> None:
        """Stop what the path set in motion (the rollback calls it first; it must work from
        any state and may raise, the rollback goes on)."""
        ...

    def stats(self) -> Sequence[Mapping[str, Any]]:
        """What the path saw on the bus in each run so far (for reports; may be empty)."""
        ...

    def settings(self) -> Sequence[tuple[str, ObjectRef]]:
        """Every drive setting a run of this path writes (PDO mapping, SYNC, the mode...): the
        run backs them up first and gives them back to :meth:`restore` at its end."""
        ...

    def preflight(self, bitrate_bit_s: int | None, ui: Reporter) -> None:
        """Checks before any motion that read only (bus budget, what the drive supports);
        raises CanfftuneError to refuse the run. ``bitrate_bit_s``: the bus' (None: unknown)."""
        ...

    def restore(self, settings: Sequence[Setting]) -> list[str]:
        """Write the settings taken before the run back (the run's end, and the rollback);
        what could not be written, as text."""
        ...


@runtime_checkable
class AppliesFeedforward(Protocol):
    """A motion path that knows how its drive applies the feedforward along a move (the hook
    the prediction and the refinement of the gains use; a path without it gets
    :func:`trajectory_basis`)."""

    def feedforward_basis(
        self, traj: Trajectory, lead_s: float, loop: CurrentLoop
    ) -> FeedforwardBasis:
        """The four basis signals of ``traj`` (acceleration [rad/s²], velocity [rad/s], sign of
        velocity, 1) sampled like this path's recording of it: ``nominal`` of the demand the
        drive's position loop follows (as the drive interpolates and quantises it), ``applied``
        as the drive's feedforward puts each on the axis, per unit of J, B, Mf, Ma: evaluated
        ``lead_s`` [s] ahead (the drive's lead parameter as written, 0 without one), with the
        path's own timing (a value held over a cycle, a latency), through the current loop
        ``loop`` from rest at enabling (:func:`~canfftune.identify.current_loop.applied_current`).
        Pure: no I/O."""
        ...


def _ahead(x: FloatArray, cycles: float) -> FloatArray:
    """``x`` evaluated ``cycles`` samples ahead (linear interpolation; 0 past the end, where the
    drive holds the last demand)."""
    if cycles <= 0.0:
        return x
    k = np.arange(x.size + 1, dtype=np.float64)
    return np.asarray(np.interp(k[:-1] + cycles, k, np.append(x, 0.0), right=0.0))


def demand_rows(acc_rad_s2: FloatArray, vel_rad_s: FloatArray) -> FloatArray:
    """The n x 4 rows (acceleration [rad/s²], velocity [rad/s], sign of velocity, 1) of a
    demand: the ``nominal`` of a :class:`~canfftune.identify.refine.FeedforwardBasis`."""
    acc = np.asarray(acc_rad_s2, dtype=np.float64)
    vel = np.asarray(vel_rad_s, dtype=np.float64)
    return np.column_stack([acc, vel, np.sign(vel), np.ones_like(vel)])


def demand_basis(
    acc_rad_s2: FloatArray,
    vel_rad_s: FloatArray,
    fs_hz: float,
    lead_s: float,
    loop: CurrentLoop,
) -> FeedforwardBasis:
    """The basis of a drive that adds its feedforward of the demand's own acceleration [rad/s²]
    and velocity [rad/s] (one value per cycle at ``fs_hz`` [Hz]) evaluated ``lead_s`` [s] ahead,
    held over the cycle, through the current loop ``loop``."""
    acc = np.asarray(acc_rad_s2, dtype=np.float64)
    vel = np.asarray(vel_rad_s, dtype=np.float64)
    cycles = lead_s * fs_hz
    command = demand_rows(_ahead(acc, cycles), _ahead(vel, cycles))
    return FeedforwardBasis(demand_rows(acc, vel), applied_current(command, loop), fs_hz)


def trajectory_basis(traj: Trajectory, lead_s: float, loop: CurrentLoop) -> FeedforwardBasis:
    """The basis of a path that does not know better: the planned acceleration and velocity
    applied as :func:`demand_basis` says."""
    return demand_basis(traj.acceleration_rad_s2, traj.velocity_rad_s, traj.fs_hz, lead_s, loop)


def feedforward_basis(
    path: MotionPath, traj: Trajectory, lead_s: float, loop: CurrentLoop
) -> FeedforwardBasis:
    """The path's own :meth:`AppliesFeedforward.feedforward_basis`, else
    :func:`trajectory_basis`."""
    if isinstance(path, AppliesFeedforward):
        return path.feedforward_basis(traj, lead_s, loop)
    return trajectory_basis(traj, lead_s, loop)
