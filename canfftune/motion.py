"""Ways to move the axis and capture what the drive did, behind one interface.

The workflow (:mod:`canfftune.tune`) only calls :meth:`MotionPath.play`: run this trajectory,
return the recording in drive units. :class:`TablePath` is the vendor way (download a program
table, arm the drive's recorder, start, poll, upload). Another way (e.g. CiA 402 cyclic
synchronous position with PDOs) is added as another class here and chosen in :func:`make_path`
from the profile, without touching the workflow.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Protocol

from .drive import PROGRAM_ABORTED, PROGRAM_DONE, PROGRAM_RUNNING, Drive, Recording
from .errors import DriveError
from .identify.scurve import Trajectory


class Reporter(Protocol):
    """How the workflow tells the user what it is doing."""

    def step(self, text: str) -> None: ...

    def progress(self, label: str, total: float, unit: str) -> Callable[[float, float], None]:
        """Start a progress bar; the returned callback takes (done, total)."""

    def end_progress(self) -> None: ...


class QuietReporter:
    """A Reporter that says nothing (benches, tests, scripted runs)."""

    def step(self, text: str) -> None:
        pass

    def progress(self, label: str, total: float, unit: str) -> Callable[[float, float], None]:
        return lambda done, total: None

    def end_progress(self) -> None:
        pass


class MotionPath(Protocol):
    """Moves the axis along a trajectory and records the named channels."""

    def play(
        self,
        traj: Trajectory,
        channels: Sequence[str],
        label: str,
        ui: Reporter,
        fresh: bool = False,
    ) -> Recording:
        """Run ``traj`` (relative to where the axis stands) and return the recording.

        ``fresh``: disable and re-enable first, so the run starts from a just-enabled position
        loop (no integrator state or stick-slip left over from the previous run).
        """


class TablePath:
    """Program table + recorder: the drive plays the setpoints itself, one per cycle."""

    def __init__(
        self,
        drive: Drive,
        poll_s: float = 0.02,
        timeout_factor: float = 3.0,
        timeout_margin_s: float = 5.0,
    ) -> None:
        self.d = drive
        self.poll_s = poll_s
        self.timeout_factor = timeout_factor
        self.timeout_margin_s = timeout_margin_s

    def play(
        self,
        traj: Trajectory,
        channels: Sequence[str],
        label: str,
        ui: Reporter,
        fresh: bool = False,
    ) -> Recording:
        d = self.d
        n = traj.position_rad.size
        ui.step(f"{label}: downloading {n} setpoints")
        cb = ui.progress(f"download {label}", n * 4, "B")
        try:
            d.load_program(traj, cb)
        finally:
            ui.end_progress()
        d.arm_recorder(channels, n)
        d.set_table_mode()
        if fresh:
            d.disable()
        d.enable()
        d.start_program()
        self._wait(traj, label, ui)
        cb = ui.progress(f"upload {label}", n * 4 * len(channels), "B")
        try:
            return d.read_recording(channels, cb)
        finally:
            ui.end_progress()

    def _wait(self, traj: Trajectory, label: str, ui: Reporter) -> None:
        """Poll until the program is done; a fault, a state change or a timeout stops it."""
        d = self.d
        n = traj.position_rad.size
        limit_s = traj.duration_s * self.timeout_factor + self.timeout_margin_s
        deadline = time.monotonic() + limit_s
        cb = ui.progress(f"run {label}", n, "cycles")
        try:
            while True:
                status = d.program_status()
                st = d.state()
                if status == PROGRAM_DONE:
                    break
                if status == PROGRAM_ABORTED or st in ("FAULT", "FAULT REACTION ACTIVE"):
                    raise DriveError(
                        f"drive faulted during the {label} (state {st}, error code "
                        f"0x{d.error_code():04X}); check the following-error window "
                        "and the program"
                    )
                if status != PROGRAM_RUNNING:
                    raise DriveError(
                        f"program status {status} during the {label}: the drive did not start it"
                    )
                if st != "OPERATION ENABLED":
                    raise DriveError(f"drive left Operation Enabled ({st}) during the {label}")
                if d.has("program_position"):
                    cb(float(d.read("program_position")), n)
                if time.monotonic() > deadline:
                    raise DriveError(
                        f"the {label} did not finish within {limit_s:.1f} s "
                        f"(program {traj.duration_s:.2f} s)"
                    )
                time.sleep(self.poll_s)
            cb(n, n)
        finally:
            ui.end_progress()


def make_path(
    drive: Drive, poll_s: float = 0.02, timeout_factor: float = 3.0, timeout_margin_s: float = 5.0
) -> MotionPath:
    """The motion path the profile asks for (the program table unless it says otherwise)."""
    if drive.profile.drive.motion == "csp":
        from .csp import CspPath  # the CSP path builds on this module's protocols

        return CspPath(drive, poll_s, timeout_factor, timeout_margin_s)
    return TablePath(drive, poll_s, timeout_factor, timeout_margin_s)
