"""The drive over CANopen: typed objects, CiA 402 state machine, program table and recorder,
and scaling between drive units and SI. The only module that knows object indices and drive
units, all of them from the profile's ``[objects]``, ``[scaling]`` and ``[recorder]``.

Every SDO goes through :meth:`Drive.read` / :meth:`Drive.write` (or the block-transfer helpers):
no bus I/O hides in properties. canopen errors become :mod:`canfftune.errors` exceptions.

What is retried, and what is not (a lost frame must never make the tool do something twice that
is not safe twice):

- an expedited read or write (every numeric object) is its own request/response exchange; the
  answer must name the object asked for (a late or duplicated answer to an earlier request is
  skipped, which canopen's client does not do for writes), and a lost request or answer is sent
  again: reading twice and writing the same value twice are harmless;
- a block transfer (program table, recorder data) that loses frames, fails its CRC or is aborted
  for a transport reason (toggle, sequence, block size, CRC, protocol timeout) is restarted whole;
- starting a program is not retried blindly: after a lost answer the recorder says whether the
  drive started (armed -> recording), and the start is sent again only if it did not;
- an abort for any other reason (the drive refuses) is not retried.

A boot-up message from the node after the :class:`Drive` was created (the node reset, losing its
state, program and unsaved parameters) makes every later SDO fail with a DriveError until
:meth:`Drive.accept_reset` (the rollback calls it).
"""

from __future__ import annotations

import io
import math
import queue
import struct
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import can
import canopen
import numpy as np
from canopen.sdo.constants import (
    EXPEDITED,
    REQUEST_ABORTED,
    REQUEST_DOWNLOAD,
    REQUEST_UPLOAD,
    RESPONSE_ABORTED,
    RESPONSE_DOWNLOAD,
    RESPONSE_UPLOAD,
    SDO_STRUCT,
    SIZE_SPECIFIED,
)
from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError

from .errors import BusError, DriveError, DriveTimeout, SdoAbort
from .identify.scurve import Trajectory
from .profile import GAIN_NAMES, ObjectRef, Profile, Scaling
from .trace import Trace, make_trace

TWO_PI = 2.0 * math.pi
_STRUCT = {
    "int8": "<b",
    "int16": "<h",
    "int32": "<i",
    "uint8": "<B",
    "uint16": "<H",
    "uint32": "<I",
    "real32": "<f",
}
#: CiA 301 0x1018 identity and 0x1010 "save" signature
IDENTITY_INDEX = 0x1018
SAVE_SIGNATURE = 0x65766173

# CiA 402 controlword commands
CW_SHUTDOWN, CW_SWITCH_ON, CW_ENABLE, CW_DISABLE_VOLTAGE, CW_QUICK_STOP, CW_FAULT_RESET = (
    0x06,
    0x07,
    0x0F,
    0x00,
    0x02,
    0x80,
)
PROGRAM_IDLE, PROGRAM_RUNNING, PROGRAM_DONE, PROGRAM_ABORTED = 0, 1, 2, 3
RECORDER_IDLE, RECORDER_ARMED, RECORDER_RECORDING, RECORDER_DONE = 0, 1, 2, 3
_RECORDER_STATUS = {0: "idle", 1: "armed", 2: "recording", 3: "done"}
FAULT_STATES = ("FAULT", "FAULT REACTION ACTIVE")
#: SDO abort codes that report a transport problem (a lost or mangled frame), not a refusal
TRANSPORT_ABORTS = frozenset(
    {0x05030000, 0x05040000, 0x05040001, 0x05040002, 0x05040003, 0x05040004}
)


def cia402_state(statusword: int) -> str:
    """Name of the CiA 402 state a statusword reports."""
    sw = statusword
    if sw & 0x4F == 0x00:
        return "NOT READY TO SWITCH ON"
    if sw & 0x4F == 0x40:
        return "SWITCH ON DISABLED"
    if sw & 0x6F == 0x21:
        return "READY TO SWITCH ON"
    if sw & 0x6F == 0x23:
        return "SWITCHED ON"
    if sw & 0x6F == 0x27:
        return "OPERATION ENABLED"
    if sw & 0x6F == 0x07:
        return "QUICK STOP ACTIVE"
    if sw & 0x4F == 0x0F:
        return "FAULT REACTION ACTIVE"
    if sw & 0x4F == 0x08:
        return "FAULT"
    return f"UNKNOWN (statusword 0x{sw:04X})"


def encode(ref: ObjectRef, value: float | int) -> bytes:
    """Drive bytes of one numeric object (little-endian, CiA 301)."""
    fmt = _STRUCT[ref.type]
    v: float | int = float(value) if ref.type == "real32" else int(value)
    try:
        return struct.pack(fmt, v)
    except (struct.error, OverflowError) as err:
        raise DriveError(
            f"value {value!r} does not fit object 0x{ref.index:04X}:{ref.subindex} ({ref.type})"
        ) from err


def decode(ref: ObjectRef, data: bytes) -> float | int:
    fmt = _STRUCT[ref.type]
    if len(data) < struct.calcsize(fmt):
        raise DriveError(
            f"object 0x{ref.index:04X}:{ref.subindex} answered {len(data)} bytes, "
            f"a {ref.type} needs {struct.calcsize(fmt)}"
        )
    return struct.unpack_from(fmt, data)[0]


def as_stored(ref: ObjectRef, value: float) -> float | int:
    """``value`` as the drive will store it (REAL32 rounding, integer truncation)."""
    return decode(ref, encode(ref, value))


def same_value(a: float | int, b: float | int) -> bool:
    """Equal as stored values (two NaNs are the same stored value)."""
    return a == b or (
        isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b)
    )


@dataclass(frozen=True)
class Recording:
    """The recorder's data in drive units: one column per recorded channel name."""

    fs_hz: float
    channels: Mapping[str, np.ndarray]


Progress = Callable[[int, int], None]


class _NoAnswer(SdoCommunicationError):
    """An expedited request got no answer naming its object in time."""


def _once(fn: Callable[[], Any], cleanup: Callable[[], None] | None) -> Any:
    """``fn()``; ``cleanup()`` if it raises anything (also KeyboardInterrupt)."""
    try:
        return fn()
    except BaseException:
        if cleanup is not None:
            cleanup()
        raise


class DriveNode:
    """One CANopen node on a canopen.Network, without a profile: the SDO exchange policy (module
    docstring), typed objects by :class:`~canfftune.profile.ObjectRef`, the identity and the
    node-reset check. :class:`Drive` adds what a profile describes; ``canfftune restore`` of a
    self-contained backup needs only this.

    ``sdo_timeout_s`` [s] is how long one SDO request waits for its answer, ``retries`` how
    often a lost exchange is repeated.
    """

    def __init__(
        self, net: canopen.Network, node_id: int, sdo_timeout_s: float = 0.5, retries: int = 2
    ) -> None:
        self.node_id = node_id
        self.node = canopen.RemoteNode(node_id, canopen.ObjectDictionary())
        net.add_node(self.node)
        self.node.sdo.RESPONSE_TIMEOUT = sdo_timeout_s
        self.node.sdo.MAX_RETRIES = 1  # one try inside canopen: _sdo repeats
        self.sdo_timeout_s = sdo_timeout_s
        self.retries = retries
        self._boot_ups = 0
        self._boot_ups_accepted = 0
        self.node.nmt.add_heartbeat_callback(self._on_nmt_state)

    # --- node reset -----------------------------------------------------------------------
    def _on_nmt_state(self, state: int) -> None:
        if state == 0:  # boot-up: the node (re)started
            self._boot_ups += 1

    @property
    def boot_ups(self) -> int:
        """Boot-up messages from the node since the Drive was created."""
        return self._boot_ups

    @property
    def was_reset(self) -> bool:
        """A boot-up message arrived since the Drive was created (or the last accept_reset)."""
        return self._boot_ups > self._boot_ups_accepted

    def accept_reset(self) -> None:
        """Go on talking to a node that reset (the rollback does, to make it safe)."""
        self._boot_ups_accepted = self._boot_ups

    def _check_reset(self) -> None:
        if self.was_reset:
            raise DriveError(
                f"node {self.node_id} reset itself (boot-up message) "
                "during the run: its state, program and unsaved parameters are "
                "gone"
            )

    def read_ref(self, ref: ObjectRef, name: str) -> float | int:
        """Read one numeric object (``name`` for messages)."""
        what = f"reading {name} (0x{ref.index:04X}:{ref.subindex})"
        return decode(ref, self.upload(ref.index, ref.subindex, what))

    def write_ref(
        self, ref: ObjectRef, name: str, value: float | int, idempotent: bool = True
    ) -> None:
        """Write one numeric object (``name`` for messages)."""
        what = f"writing {name} = {value!r} (0x{ref.index:04X}:{ref.subindex})"
        self.download(ref.index, ref.subindex, encode(ref, value), what, idempotent)

    def identity(self) -> tuple[int, int, int]:
        """0x1018 vendor id, product code, revision. First aborts any SDO transfer an earlier
        session left open (a server stuck in a block transfer reads every request as data)."""
        self._abort_transfer(0, 0)
        vals = []
        for sub, name in ((1, "vendor id"), (2, "product code"), (3, "revision")):
            data = self.upload(IDENTITY_INDEX, sub, f"reading identity {name} (0x1018:{sub})")
            vals.append(struct.unpack_from("<I", data.ljust(4, b"\0"))[0])
        return vals[0], vals[1], vals[2]

    # --- raw SDO access -------------------------------------------------------------------
    def _sdo(
        self,
        what: str,
        fn: Callable[[], Any],
        idempotent: bool = True,
        cleanup: Callable[[], None] | None = None,
    ) -> Any:
        """Run one SDO exchange ``fn``, repeated (if ``idempotent``) after a lost frame or a
        transport abort, ``cleanup`` after every failed try; errors become canfftune exceptions
        naming ``what``."""
        self._check_reset()
        attempts = self.retries + 1 if idempotent else 1
        for attempt in range(attempts):
            last = attempt + 1 == attempts
            try:
                out = _once(fn, cleanup)
            except SdoAbortedError as err:
                if int(err.code) in TRANSPORT_ABORTS:
                    if not last:
                        continue
                    if attempts > 1:
                        what += f" ({attempts} attempts: frames lost or mangled on the bus)"
                raise SdoAbort(int(err.code), what) from err
            except SdoCommunicationError as err:
                if not last:
                    continue
                tries = f" ({attempts} attempts)" if attempts > 1 else ""
                if isinstance(err, _NoAnswer) or str(err) == "No SDO response received":
                    raise DriveTimeout(
                        f"no SDO answer from node {self.node_id} on "
                        f"{what}{tries}; check power, wiring, node id and "
                        "bitrate"
                    ) from err
                raise DriveTimeout(
                    f"SDO transfer failed on {what}{tries}: {err}; frames were "
                    "lost or mangled on the bus"
                ) from err
            except can.CanError as err:  # the adapter did not send (or the bus is gone)
                if not last:
                    time.sleep(0.01)
                    continue
                tries = f" ({attempts} attempts)" if attempts > 1 else ""
                raise BusError(f"CAN error on {what}{tries}: {err}") from err
            self._check_reset()
            return out
        raise AssertionError("unreachable")

    def _abort_transfer(self, index: int, subindex: int) -> None:
        """Tell the drive to drop a block transfer that failed here (canopen's own abort may
        have been lost, and a server left in a sub-block reads every request as a segment)."""
        frame = SDO_STRUCT.pack(REQUEST_ABORTED, index, subindex) + struct.pack("<L", 0x05040000)
        try:
            self.node.sdo.send_request(frame)
        except can.CanError:
            pass

    def _exchange(self, request: bytes, index: int, subindex: int, answer_cs: int) -> bytes:
        """Send one expedited request and wait for the answer naming ``index:subindex`` with
        command specifier ``answer_cs`` (or an abort for it); other answers are skipped."""
        sdo = self.node.sdo
        try:  # answers that came too late for an earlier request
            while True:
                sdo.responses.get_nowait()
        except queue.Empty:
            pass
        sdo.send_request(request)
        deadline = time.monotonic() + self.sdo_timeout_s
        while True:
            left = deadline - time.monotonic()
            try:
                if left <= 0:
                    raise queue.Empty
                answer = bytes(sdo.responses.get(timeout=left))
            except queue.Empty:
                raise _NoAnswer("no SDO response received") from None
            if len(answer) < 8:
                continue
            command, got_index, got_sub = SDO_STRUCT.unpack_from(answer)
            if (got_index, got_sub) != (index, subindex):
                continue
            if command == RESPONSE_ABORTED:
                raise SdoAbortedError(struct.unpack_from("<L", answer, 4)[0])
            if command & 0xE0 == answer_cs:
                return answer

    def _upload(self, index: int, subindex: int) -> bytes:
        request = SDO_STRUCT.pack(REQUEST_UPLOAD, index, subindex) + bytes(4)
        answer = self._exchange(request, index, subindex, RESPONSE_UPLOAD)
        command = answer[0]
        if not command & EXPEDITED:  # longer than 4 bytes: a segmented upload
            return bytes(self.node.sdo.upload(index, subindex))
        size = 4 - ((command >> 2) & 0x3) if command & SIZE_SPECIFIED else 4
        return answer[4 : 4 + size]

    def _download(self, index: int, subindex: int, data: bytes) -> None:
        if not 0 < len(data) <= 4:
            self.node.sdo.download(index, subindex, data)
            return
        command = REQUEST_DOWNLOAD | EXPEDITED | SIZE_SPECIFIED | ((4 - len(data)) << 2)
        request = SDO_STRUCT.pack(command, index, subindex) + data.ljust(4, b"\0")
        self._exchange(request, index, subindex, RESPONSE_DOWNLOAD)

    def upload(self, index: int, subindex: int, what: str) -> bytes:
        return bytes(self._sdo(what, lambda: self._upload(index, subindex)))

    def download(
        self, index: int, subindex: int, data: bytes, what: str, idempotent: bool = True
    ) -> None:
        self._sdo(what, lambda: self._download(index, subindex, data), idempotent)

    def block_download(
        self,
        ref: ObjectRef,
        name: str,
        data: bytes,
        progress: Progress | None = None,
        chunk: int = 7 * 127,
    ) -> None:
        """Write a DOMAIN by SDO block transfer (CRC checked by the drive); restarted whole on
        a lost frame or a transport abort."""
        what = f"downloading {name} ({len(data)} bytes, 0x{ref.index:04X}:{ref.subindex})"

        def go() -> None:
            raw = self.node.sdo.open(
                ref.index, ref.subindex, "wb", buffering=0, size=len(data), block_transfer=True
            )
            view = memoryview(data)
            done = False
            try:
                for pos in range(0, len(data), 7):
                    try:
                        raw.write(view[pos : pos + 7])
                    except RuntimeError as err:  # canopen cannot resend a lost final segment
                        raise SdoCommunicationError(f"lost frames not recovered ({err})") from err
                    if progress and (pos + 7) % chunk == 0:
                        progress(pos + 7, len(data))
                done = True
            finally:
                if done:
                    raw.close()  # the end request, with the CRC; the drive checks it
                else:  # given up (lost frames, Ctrl-C): no end request, cleanup aborts
                    io.RawIOBase.close(raw)
            if progress:
                progress(len(data), len(data))

        self._sdo(what, go, cleanup=lambda: self._abort_transfer(ref.index, ref.subindex))

    def block_upload(
        self,
        ref: ObjectRef,
        name: str,
        size_hint: int,
        progress: Progress | None = None,
        chunk: int = 7 * 127,
    ) -> bytes:
        """Read a DOMAIN by SDO block transfer (CRC checked here); restarted whole on a lost
        frame, a CRC mismatch or a transport abort."""
        what = f"uploading {name} (0x{ref.index:04X}:{ref.subindex})"

        def go() -> bytes:
            out = bytearray()
            try:
                with self.node.sdo.open(ref.index, ref.subindex, "rb", block_transfer=True) as f:
                    while True:
                        b = f.read(chunk)
                        if not b:
                            break
                        out += b
                        if progress:
                            progress(len(out), max(size_hint, len(out)))
            except AttributeError as err:  # canopen 2.4: a lost end frame calls a missing abort()
                raise SdoCommunicationError(f"lost frames not recovered ({err})") from err
            return bytes(out)

        return bytes(
            self._sdo(what, go, cleanup=lambda: self._abort_transfer(ref.index, ref.subindex))
        )


class Drive(DriveNode):
    """One drive on a canopen.Network, described by a profile.

    ``sdo_timeout_s`` and ``retries`` as :class:`DriveNode`; ``state_timeout_s`` [s] how long a
    CiA 402 transition may take, ``recorder_timeout_s`` [s] how long the recorder may take to
    report "done" after the program ended.
    """

    def __init__(
        self,
        net: canopen.Network,
        profile: Profile,
        sdo_timeout_s: float = 0.5,
        retries: int = 2,
        state_timeout_s: float = 1.0,
        recorder_timeout_s: float = 2.0,
    ) -> None:
        super().__init__(net, profile.drive.node_id, sdo_timeout_s, retries)
        self.profile = profile
        self.scaling: Scaling = profile.scaling
        self.state_timeout_s = state_timeout_s
        self.recorder_timeout_s = recorder_timeout_s
        self._armed_samples: int | None = None

    def _ref(self, name: str) -> ObjectRef:
        try:
            return self.profile.objects[name]
        except KeyError:
            raise DriveError(f"the profile maps no object {name!r}; add it to [objects]") from None

    def has(self, name: str) -> bool:
        return name in self.profile.objects

    def read(self, name: str) -> float | int:
        return self.read_ref(self._ref(name), name)

    def write(self, name: str, value: float | int, idempotent: bool = True) -> None:
        self.write_ref(self._ref(name), name, value, idempotent)

    # --- identity, gains, store -----------------------------------------------------------
    def check_identity(self) -> tuple[int, int, int]:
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
                    f"node {self.profile.drive.node_id} reports {label} 0x{g:08X}, "
                    f"the profile {self.profile.path} expects 0x{w:08X}: wrong node "
                    "or wrong profile; nothing was changed"
                )
        return got

    def gain_names(self) -> tuple[str, ...]:
        return tuple(n for n in (*GAIN_NAMES, "ff_lead") if self.has(n))

    def read_gains(self) -> dict[str, float | int]:
        return {n: self.read(n) for n in self.gain_names()}

    def write_gains(self, values: Mapping[str, float | int]) -> None:
        for n, v in values.items():
            self.write(n, v)

    def verify_gains(self, values: Mapping[str, float | int]) -> dict[str, float | int]:
        """Read ``values``' objects back; a mismatch is read once more (a drive may apply a
        write a cycle late). Returns what the drive holds."""
        back = {n: self.read(n) for n in values}
        for n, v in values.items():
            if not same_value(back[n], v):
                back[n] = self.read(n)
        return back

    def stored_value(self, name: str, value: float) -> float | int:
        return as_stored(self._ref(name), value)

    def store(self) -> None:
        self.write("store_parameters", SAVE_SIGNATURE)

    # --- CiA 402 ----------------------------------------------------------------------------
    def state(self) -> str:
        return cia402_state(int(self.read("statusword")))

    def _goto(self, command: int, want: Sequence[str], timeout_s: float | None = None) -> str:
        self.write("controlword", command)
        deadline = time.monotonic() + (self.state_timeout_s if timeout_s is None else timeout_s)
        while True:
            st = self.state()
            if st in want:
                return st
            if time.monotonic() > deadline:
                raise DriveError(
                    f"drive stayed in {st} after controlword 0x{command:04X} "
                    f"(expected {' or '.join(want)}): it refused the transition"
                )
            time.sleep(0.002)

    def fault_text(self) -> str:
        """The drive's error code (0x603F) and the EMCYs it sent, for a message."""
        parts = []
        try:
            parts.append(f"error code 0x{self.error_code():04X}")
        except (BusError, DriveError):
            parts.append("error code unreadable")
        emcy = [f"0x{e.code:04X}" for e in self.node.emcy.active]
        if emcy:
            parts.append(f"EMCY {', '.join(dict.fromkeys(emcy))}")
        return ", ".join(parts)

    def enable(self, timeout_s: float | None = None) -> None:
        """Walk the CiA 402 state machine to Operation Enabled (a fault refuses)."""
        st = self.state()
        if st in FAULT_STATES:
            raise DriveError(
                f"drive is in {st} ({self.fault_text()}); clear the cause, then reset the fault"
            )
        if st == "OPERATION ENABLED":
            return
        if st not in ("READY TO SWITCH ON", "SWITCHED ON"):
            self._goto(CW_SHUTDOWN, ("READY TO SWITCH ON",), timeout_s)
        self._goto(CW_SWITCH_ON, ("SWITCHED ON", "OPERATION ENABLED"), timeout_s)
        self._goto(CW_ENABLE, ("OPERATION ENABLED",), timeout_s)

    def disable(self, timeout_s: float | None = None) -> str:
        """Remove torque: shutdown to Ready To Switch On; if the drive refuses, disable voltage
        (Switch On Disabled); if it refuses that too, quick stop, then disable voltage from
        Quick Stop Active. Returns the state reached."""
        off = ("READY TO SWITCH ON", "SWITCH ON DISABLED", "FAULT")
        refused: list[str] = []

        def attempt(command: int, want: tuple[str, ...]) -> str | None:
            try:
                return self._goto(command, want, timeout_s)
            except DriveError as err:
                if self.was_reset:
                    raise
                refused.append(str(err))
                return None

        if self.state() != "QUICK STOP ACTIVE":  # CiA 402: no shutdown from there
            st = attempt(CW_SHUTDOWN, off) or attempt(CW_DISABLE_VOLTAGE, off)
            if st is not None:
                return st
            if attempt(CW_QUICK_STOP, ("QUICK STOP ACTIVE", *off)) in off:
                return self.state()
        st = attempt(CW_DISABLE_VOLTAGE, off)
        if st is not None:
            return st
        if self.state() == "QUICK STOP ACTIVE":
            return "QUICK STOP ACTIVE (it refused shutdown and disable voltage)"
        raise DriveError(f"the drive refused to disable ({'; '.join(refused)})")

    def quick_stop(self) -> None:
        self.write("controlword", CW_QUICK_STOP)

    def error_code(self) -> int:
        return int(self.read("error_code"))

    def check_ready(self) -> None:
        """Before the first motion: the drive is not faulted, plays no program, and the axis
        stands still (velocity actual, if the profile maps it, within two encoder counts per
        cycle)."""
        st = self.state()
        if st in FAULT_STATES:
            raise DriveError(
                f"drive is in {st} ({self.fault_text()}); clear the cause and reset "
                "the fault before tuning"
            )
        if self.has("program_status"):
            status = self.program_status()
            if status == PROGRAM_RUNNING:
                raise DriveError(
                    "the drive is playing a program (program status 1); stop it before tuning"
                )
        if self.has("velocity_actual"):
            v_counts_s = float(self.read("velocity_actual"))
            v_rad_s = v_counts_s * TWO_PI / self.scaling.position_counts_per_rev
            still_rad_s = 2.0 * TWO_PI / self.scaling.position_counts_per_rev * self.scaling.fs_hz
            if abs(v_rad_s) > still_rad_s:
                raise DriveError(
                    f"the axis is moving (velocity actual {v_counts_s:.0f} counts/s "
                    f"= {v_rad_s:.3g} rad/s, standstill is within "
                    f"{still_rad_s:.3g} rad/s); tune from standstill"
                )

    # --- program table and recorder ---------------------------------------------------------
    def counts_per_rad(self) -> float:
        return self.scaling.position_counts_per_rev / TWO_PI

    def table_bytes(self, traj: Trajectory) -> bytes:
        """The trajectory as int32 program-table setpoints (LSBs, relative to the start)."""
        lsb = np.rint(
            (traj.position_rad - traj.position_rad[0])
            * self.counts_per_rad()
            * self.scaling.program_lsb_per_count
        )
        if not np.all(np.isfinite(lsb)) or np.max(np.abs(lsb)) >= 2**31:
            raise DriveError(
                "the program does not fit int32 setpoints; lower "
                "program_lsb_per_count or the travel"
            )
        return lsb.astype("<i4").tobytes()

    def load_program(self, traj: Trajectory, progress: Progress | None = None) -> None:
        self.block_download(
            self._ref("program_table"), "program_table", self.table_bytes(traj), progress
        )

    def channel_mask(self, channels: Sequence[str]) -> int:
        return sum(1 << self.profile.recorder.bits[c] for c in channels)

    def arm_recorder(self, channels: Sequence[str], samples: int) -> None:
        if samples > self.profile.recorder.max_samples:
            raise DriveError(
                f"the recording needs {samples} samples, the recorder holds "
                f"{self.profile.recorder.max_samples}; shorten the program"
            )
        self._armed_samples = None
        self.write("recorder_control", 0)
        self.write("recorder_channels", self.channel_mask(channels))
        self.write("recorder_length", samples)
        self.write("recorder_trigger", 1)
        self.write("recorder_control", 1)
        self._armed_samples = samples

    def set_table_mode(self) -> None:
        self.write("modes_of_operation", self.profile.drive.table_mode)

    def start_program(self) -> None:
        """Start the program table. Not repeated blindly: after a lost answer the recorder
        tells whether the drive started (armed -> recording/done); sent again only if not."""
        for attempt in range(self.retries + 1):
            try:
                self.write("program_control", 1, idempotent=False)
                return
            except DriveTimeout as lost:
                if attempt == self.retries:
                    raise
                try:
                    status = int(self.read("recorder_status"))
                except BusError:
                    raise lost from lost.__cause__
                if status in (RECORDER_RECORDING, RECORDER_DONE):
                    return  # it started; only the answer was lost
                if status != RECORDER_ARMED:
                    raise

    def stop_program(self) -> None:
        self.write("program_control", 0)

    def program_status(self) -> int:
        return int(self.read("program_status"))

    def wait_recorder(self) -> int:
        """After the program ended: wait (``recorder_timeout_s``) for the recorder to report
        "done" with the samples it was armed for; returns its sample count."""
        deadline = time.monotonic() + self.recorder_timeout_s
        while True:
            status = int(self.read("recorder_status"))
            count = int(self.read("recorder_count"))
            if status == RECORDER_DONE:
                break
            if time.monotonic() > deadline:
                want = f" of {self._armed_samples}" if self._armed_samples else ""
                raise DriveError(
                    f"the recorder did not finish: status {status} "
                    f"({_RECORDER_STATUS.get(status, 'unknown')}), {count}{want} "
                    f"samples {self.recorder_timeout_s:g} s after the program "
                    "ended"
                )
            time.sleep(0.005)
        if self._armed_samples is not None and count != self._armed_samples:
            raise DriveError(
                f"the recorder holds {count} samples, {self._armed_samples} were "
                "armed; the recording is incomplete"
            )
        return count

    def read_recording(
        self, channels: Sequence[str], progress: Progress | None = None
    ) -> Recording:
        """Upload the recorder's data once it is complete; columns in drive units, ordered by
        the profile's bits."""
        order = sorted(channels, key=lambda c: self.profile.recorder.bits[c])
        count = self.wait_recorder()
        data = self.block_upload(
            self._ref("recorder_data"), "recorder_data", count * 4 * len(order), progress
        )
        dtype = "<f4" if self.profile.recorder.sample_type == "real32" else "<i4"
        if len(data) != count * 4 * len(order):
            raise DriveError(
                f"recorder data is {len(data)} bytes, {count} samples of "
                f"{len(order)} channels are {count * 4 * len(order)}"
            )
        arr = np.frombuffer(data, dtype=dtype).astype(np.float64).reshape(-1, len(order))
        return Recording(self.scaling.fs_hz, {c: arr[:, k] for k, c in enumerate(order)})

    # --- scaling to SI ----------------------------------------------------------------------
    def to_trace(self, rec: Recording, metadata: Mapping[str, str]) -> Trace:
        """SI trace from a recording: positions [rad], velocity [rad/s] re-timed by the
        profile's ``velocity_delay_s`` so that every column describes the same instant,
        currents [A]. Timed at the recording's own rate ``rec.fs_hz`` (a cyclic capture may run
        below the drive's loop rate)."""
        sc = self.scaling
        fs = rec.fs_hz
        rad_per_count = TWO_PI / sc.position_counts_per_rev
        n = next(iter(rec.channels.values())).size
        t = np.arange(n, dtype=np.float64) / fs
        cols: dict[str, np.ndarray] = {"t_s": t}
        ch = rec.channels
        if "velocity_actual" in ch:
            v = ch["velocity_actual"] * rad_per_count
            if self.profile.recorder.velocity_unit == "counts/sample":
                v = v * fs
            if sc.velocity_delay_s > 0 and n > 1:
                v = np.interp(t + sc.velocity_delay_s, t, v)
            cols["velocity_rad_s"] = v
        for src, dst in (("current_actual", "current_a"), ("current_command", "current_cmd_a")):
            if src in ch:
                cols[dst] = ch[src] / sc.current_counts_per_a
        for src, dst in (
            ("position_actual", "position_rad"),
            ("position_demand", "position_demand_rad"),
        ):
            if src in ch:
                cols[dst] = ch[src] * rad_per_count
        if "velocity_rad_s" not in cols:
            if "position_rad" not in cols:
                raise DriveError("the recording has neither velocity nor position actual")
            cols["velocity_rad_s"] = np.gradient(cols["position_rad"], 1.0 / fs)
        if not any(k in cols for k in ("current_a", "current_cmd_a")):
            cols["current_cmd_a"] = np.zeros(n)
        meta = {"kt_nm_per_a": repr(sc.kt_nm_per_a), "fs_hz": repr(fs), **metadata}
        return make_trace(cols, meta, "recording")
