"""The drive a profile describes: its objects by name, the identity check, the CiA 402 state
machine, standstill and fault checks, and traces in SI (storing parameters:
:mod:`canfftune.drive.store`).

The only place that knows object indices (from the profile's ``[objects]``); every factor
between drive units and SI is the drive's :class:`~canfftune.drive.units.DriveUnits`. Every SDO
goes through :meth:`DriveNode.read_ref` / :meth:`DriveNode.write_ref` (the policy of
:mod:`canfftune.bus.sdo`): no bus I/O hides in properties.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import canopen

from ..bus.clock import MONOTONIC, Clock
from ..config.objects import ObjectRef, RecorderChannel
from ..config.profile import Profile
from ..errors import BusError, DriveError, ProfileError
from ..traces.trace import Trace
from .cia402 import Cia402State, Controlword, StateMachine
from .node import DriveNode
from .recording import Recording, to_trace
from .units import DriveUnits

#: program status (0x2011:2 on the simulated drive): playing
PROGRAM_RUNNING = 1
#: the longest wait for the axis to stop after a quick stop on a crossed limit [s]
QUICK_STOP_WAIT_S = 0.5


class Drive(DriveNode):
    """One drive on a canopen.Network, described by a profile.

    ``sdo_timeout_s`` and ``retries`` as :class:`DriveNode`; ``state_timeout_s`` [s] how long a
    CiA 402 transition may take, ``recorder_timeout_s`` [s] how long the recorder may take to
    report "done" after the program ended; ``clock`` paces every wait.
    """

    def __init__(
        self,
        net: canopen.Network,
        profile: Profile,
        sdo_timeout_s: float = 0.5,
        retries: int = 2,
        state_timeout_s: float = 1.0,
        recorder_timeout_s: float = 2.0,
        clock: Clock = MONOTONIC,
    ) -> None:
        super().__init__(net, profile.drive.node_id, sdo_timeout_s, retries, clock)
        self.profile = profile
        self.units = DriveUnits.from_profile(profile)
        #: the most current the drive may produce [A] where known (its max current before a
        #: run's guards, then the run's limit); the recorder's integer formats hold it
        self.current_clamp_a: float | None = None
        self.clock = clock
        self.state_timeout_s = state_timeout_s
        self.recorder_timeout_s = recorder_timeout_s
        self.cia402 = StateMachine(
            lambda: int(self.read("statusword")),
            lambda cw: self.write("controlword", cw),
            state_timeout_s,
            clock,
        )

    # --- objects by name --------------------------------------------------------------------
    def ref(self, name: str) -> ObjectRef:
        """The object the profile maps to ``name`` (ProfileError if it maps none)."""
        try:
            return self.profile.objects[name]
        except KeyError:
            raise ProfileError(
                self.profile.path, "objects", f"maps no object {name!r}; add it to [objects]"
            ) from None

    def has(self, name: str) -> bool:
        """Whether the profile maps ``name``."""
        return name in self.profile.objects

    def read(self, name: str) -> float | int:
        """Read a named object (drive units)."""
        return self.read_ref(self.ref(name), name)

    def write(
        self,
        name: str,
        value: float | int,
        idempotent: bool = True,
        took_effect: Callable[[], bool | None] | None = None,
    ) -> None:
        """Write a named object (drive units); see :meth:`DriveNode.write_ref`."""
        self.write_ref(self.ref(name), name, value, idempotent, took_effect)

    def channel_mask(self, channels: tuple[RecorderChannel, ...]) -> int:
        """The recorder's channel bits for ``channels``."""
        return sum(1 << self.profile.recorder.bits[c] for c in channels)

    # --- identity ------------------------------------------------------------------------------
    def check_identity(self) -> tuple[int, int, int]:
        """The identity, refused (DriveError) if it is not the one the profile expects."""
        got = self.identity()
        want = self.profile.drive.identity
        for label, g, w in zip(
            ("vendor_id", "product_code", "revision"),
            got,
            (want.vendor_id, want.product_code, want.revision),
            strict=True,
        ):
            if w is not None and g != w:
                raise DriveError(
                    f"node {self.node_id} reports {label} 0x{g:08X}, "
                    f"the profile {self.profile.path} expects 0x{w:08X}: wrong node "
                    "or wrong profile; nothing was changed"
                )
        return got

    # --- CiA 402 ------------------------------------------------------------------------------
    def state(self) -> Cia402State:
        """The CiA 402 state the drive reports now."""
        return self.cia402.state()

    def error_code(self) -> int:
        """The drive's error code (0x603F)."""
        return int(self.read("error_code"))

    def fault_text(self) -> str:
        """The drive's error code (0x603F) and the EMCYs it sent, for a message."""
        parts = []
        try:
            parts.append(f"error code 0x{self.error_code():04X}")
        except (BusError, DriveError):
            parts.append("error code unreadable")
        emcy = [f"0x{c:04X}" for c in self.emcy_codes()]
        if emcy:
            parts.append(f"EMCY {', '.join(emcy)}")
        return ", ".join(parts)

    def enable(self, timeout_s: float | None = None) -> None:
        """Walk the CiA 402 state machine to Operation Enabled (a fault refuses)."""
        st = self.state()
        if st.faulted:
            raise DriveError(
                f"drive is in {st.value} ({self.fault_text()}); clear the cause, then reset the "
                "fault"
            )
        self.cia402.enable_from(st, timeout_s)

    def disable(self, timeout_s: float | None = None) -> Cia402State:
        """Remove torque (see :meth:`StateMachine.disable`); returns the state reached."""
        return self.cia402.disable(
            timeout_s, give_up=lambda: self.was_reset or self.alarm() is not None
        )

    def quick_stop(self) -> None:
        """Send the quick-stop command (no wait)."""
        self.write("controlword", int(Controlword.QUICK_STOP))

    def stop_quickly(self, timeout_s: float = QUICK_STOP_WAIT_S) -> bool:
        """Quick stop, then wait (at most ``timeout_s`` [s]) until the axis stands still
        (velocity actual within :attr:`DriveUnits.standstill_rad_s` where mapped) or the
        drive left the powered states; True if it stands. The caller disables it after."""
        self.quick_stop()
        end = self.clock.now() + timeout_s
        while self.state() in (Cia402State.QUICK_STOP_ACTIVE, Cia402State.OPERATION_ENABLED):
            if self.has("velocity_actual"):
                v = self.units.velocity_rad_s(float(self.read("velocity_actual")))
                if abs(v) <= self.units.standstill_rad_s:
                    return True
            if self.clock.now() >= end:
                return False
            self.clock.sleep_until(self.clock.now() + 0.005)
        return True

    def check_ready(self) -> None:
        """Before the first motion: the drive is not faulted, plays no program, and the axis
        stands still (velocity actual, if the profile maps it, within two encoder counts per
        cycle)."""
        st = self.state()
        if st.faulted:
            raise DriveError(
                f"drive is in {st.value} ({self.fault_text()}); clear the cause and reset "
                "the fault before tuning"
            )
        if self.has("program_status") and int(self.read("program_status")) == PROGRAM_RUNNING:
            raise DriveError(
                "the drive is playing a program (program status 1); stop it before tuning"
            )
        if self.has("velocity_actual"):
            v_counts_s = float(self.read("velocity_actual"))
            v_rad_s = self.units.velocity_rad_s(v_counts_s)
            still_rad_s = self.units.standstill_rad_s
            if abs(v_rad_s) > still_rad_s:
                raise DriveError(
                    f"the axis is moving (velocity actual {v_counts_s:.0f} counts/s "
                    f"= {v_rad_s:.3g} rad/s, standstill is within "
                    f"{still_rad_s:.3g} rad/s); tune from standstill"
                )

    # --- traces -------------------------------------------------------------------------------
    def to_trace(self, rec: Recording, metadata: Mapping[str, str]) -> Trace:
        """The SI trace of a recording (see :func:`canfftune.drive.recording.to_trace`)."""
        return to_trace(rec, self.units, metadata)
