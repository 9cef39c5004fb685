"""The drive over CANopen: typed objects, CiA 402 state machine, program table and recorder,
and scaling between drive units and SI. The only module that knows object indices and drive
units, all of them from the profile's ``[objects]``, ``[scaling]`` and ``[recorder]``.

Every SDO goes through :meth:`Drive.read` / :meth:`Drive.write` (or the block-transfer helpers):
no bus I/O hides in properties. canopen errors become :mod:`canfftune.errors` exceptions.
"""

from __future__ import annotations

import math
import struct
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import can
import canopen
import numpy as np
from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError

from .errors import BusError, DriveError, DriveTimeout, SdoAbort
from .identify.scurve import Trajectory
from .profile import GAIN_NAMES, ObjectRef, Profile
from .trace import Trace, make_trace

TWO_PI = 2.0 * math.pi
_STRUCT = {"int8": "<b", "int16": "<h", "int32": "<i", "uint8": "<B", "uint16": "<H",
           "uint32": "<I", "real32": "<f"}
#: CiA 301 0x1018 identity and 0x1010 "save" signature
IDENTITY_INDEX = 0x1018
SAVE_SIGNATURE = 0x65766173

# CiA 402 controlword commands
CW_SHUTDOWN, CW_SWITCH_ON, CW_ENABLE, CW_DISABLE_VOLTAGE, CW_QUICK_STOP, CW_FAULT_RESET = (
    0x06, 0x07, 0x0F, 0x00, 0x02, 0x80)
PROGRAM_IDLE, PROGRAM_RUNNING, PROGRAM_DONE, PROGRAM_ABORTED = 0, 1, 2, 3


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
    except struct.error as err:
        raise DriveError(f"value {value!r} does not fit object 0x{ref.index:04X}:{ref.subindex} "
                         f"({ref.type})") from err


def decode(ref: ObjectRef, data: bytes) -> float | int:
    fmt = _STRUCT[ref.type]
    if len(data) < struct.calcsize(fmt):
        raise DriveError(f"object 0x{ref.index:04X}:{ref.subindex} answered {len(data)} bytes, "
                         f"a {ref.type} needs {struct.calcsize(fmt)}")
    return struct.unpack_from(fmt, data)[0]


def as_stored(ref: ObjectRef, value: float) -> float | int:
    """``value`` as the drive will store it (REAL32 rounding, integer truncation)."""
    return decode(ref, encode(ref, value))


@dataclass(frozen=True)
class Recording:
    """The recorder's data in drive units: one column per recorded channel name."""

    fs_hz: float
    channels: Mapping[str, np.ndarray]


Progress = Callable[[int, int], None]


class Drive:
    """One drive on a canopen.Network, described by a profile."""

    def __init__(self, net: canopen.Network, profile: Profile, sdo_timeout_s: float = 0.5,
                 retries: int = 2) -> None:
        self.profile = profile
        self.scaling = profile.scaling
        self.node = canopen.RemoteNode(profile.drive.node_id, canopen.ObjectDictionary())
        net.add_node(self.node)
        self.node.sdo.RESPONSE_TIMEOUT = sdo_timeout_s
        self.node.sdo.MAX_RETRIES = retries
        self.retries = retries

    # --- raw SDO access -------------------------------------------------------------------
    def _ref(self, name: str) -> ObjectRef:
        try:
            return self.profile.objects[name]
        except KeyError:
            raise DriveError(f"the profile maps no object {name!r}; add it to [objects]") from None

    def has(self, name: str) -> bool:
        return name in self.profile.objects

    def _sdo(self, what: str, fn: Callable[[], Any], idempotent: bool = True) -> Any:
        attempts = self.retries + 1 if idempotent else 1
        for attempt in range(attempts):
            try:
                return fn()
            except SdoAbortedError as err:
                raise SdoAbort(int(err.code), what) from err
            except SdoCommunicationError as err:
                if attempt + 1 < attempts:
                    continue
                raise DriveTimeout(f"no SDO answer from node {self.profile.drive.node_id} on "
                                   f"{what} ({err}); check power, wiring, node id and bitrate"
                                   ) from err
            except can.CanError as err:
                raise BusError(f"CAN error on {what}: {err}") from err
        raise AssertionError("unreachable")

    def upload(self, index: int, subindex: int, what: str) -> bytes:
        return bytes(self._sdo(what, lambda: self.node.sdo.upload(index, subindex)))

    def download(self, index: int, subindex: int, data: bytes, what: str) -> None:
        self._sdo(what, lambda: self.node.sdo.download(index, subindex, data))

    def read(self, name: str) -> float | int:
        ref = self._ref(name)
        return decode(ref, self.upload(ref.index, ref.subindex, f"reading {name} "
                                       f"(0x{ref.index:04X}:{ref.subindex})"))

    def write(self, name: str, value: float | int) -> None:
        ref = self._ref(name)
        self.download(ref.index, ref.subindex, encode(ref, value),
                      f"writing {name} = {value!r} (0x{ref.index:04X}:{ref.subindex})")

    def block_download(self, name: str, data: bytes, progress: Progress | None = None,
                       chunk: int = 7 * 127) -> None:
        """Write a DOMAIN by SDO block transfer; restarted whole on a lost frame."""
        ref = self._ref(name)
        what = f"downloading {name} ({len(data)} bytes, 0x{ref.index:04X}:{ref.subindex})"

        def go() -> None:
            with self.node.sdo.open(ref.index, ref.subindex, "wb", size=len(data),
                                    block_transfer=True) as f:
                for pos in range(0, len(data), chunk):
                    f.write(data[pos:pos + chunk])
                    if progress:
                        progress(min(pos + chunk, len(data)), len(data))
        self._sdo(what, go)

    def block_upload(self, name: str, size_hint: int, progress: Progress | None = None,
                     chunk: int = 7 * 127) -> bytes:
        """Read a DOMAIN by SDO block transfer; restarted whole on a lost frame."""
        ref = self._ref(name)
        what = f"uploading {name} (0x{ref.index:04X}:{ref.subindex})"

        def go() -> bytes:
            out = bytearray()
            with self.node.sdo.open(ref.index, ref.subindex, "rb", block_transfer=True) as f:
                while True:
                    b = f.read(chunk)
                    if not b:
                        break
                    out += b
                    if progress:
                        progress(len(out), max(size_hint, len(out)))
            return bytes(out)
        return bytes(self._sdo(what, go))

    # --- identity, gains, store -----------------------------------------------------------
    def identity(self) -> tuple[int, int, int]:
        vals = []
        for sub, name in ((1, "vendor id"), (2, "product code"), (3, "revision")):
            data = self.upload(IDENTITY_INDEX, sub, f"reading identity {name} (0x1018:{sub})")
            vals.append(struct.unpack_from("<I", data.ljust(4, b"\0"))[0])
        return vals[0], vals[1], vals[2]

    def check_identity(self) -> tuple[int, int, int]:
        got = self.identity()
        want = self.profile.drive.identity
        for label, g, w in zip(("vendor_id", "product_code", "revision"), got,
                               (want.vendor_id, want.product_code, want.revision), strict=True):
            if w is not None and g != w:
                raise DriveError(f"node {self.profile.drive.node_id} reports {label} 0x{g:08X}, "
                                 f"the profile {self.profile.path} expects 0x{w:08X}: wrong node "
                                 "or wrong profile; nothing was changed")
        return got

    def gain_names(self) -> tuple[str, ...]:
        return tuple(n for n in (*GAIN_NAMES, "ff_lead") if self.has(n))

    def read_gains(self) -> dict[str, float | int]:
        return {n: self.read(n) for n in self.gain_names()}

    def write_gains(self, values: Mapping[str, float | int]) -> None:
        for n, v in values.items():
            self.write(n, v)

    def stored_value(self, name: str, value: float) -> float | int:
        return as_stored(self._ref(name), value)

    def store(self) -> None:
        self.write("store_parameters", SAVE_SIGNATURE)

    # --- CiA 402 ----------------------------------------------------------------------------
    def state(self) -> str:
        return cia402_state(int(self.read("statusword")))

    def _goto(self, command: int, want: Sequence[str], timeout_s: float) -> str:
        self.write("controlword", command)
        deadline = time.monotonic() + timeout_s
        while True:
            st = self.state()
            if st in want:
                return st
            if time.monotonic() > deadline:
                raise DriveError(f"drive stayed in {st} after controlword 0x{command:04X} "
                                 f"(expected {' or '.join(want)})")
            time.sleep(0.002)

    def enable(self, timeout_s: float = 1.0) -> None:
        """Walk the CiA 402 state machine to Operation Enabled (a fault refuses)."""
        st = self.state()
        if st in ("FAULT", "FAULT REACTION ACTIVE"):
            raise DriveError(f"drive is in {st} (error code 0x{self.error_code():04X}); clear the "
                             "cause, then reset the fault")
        if st == "OPERATION ENABLED":
            return
        if st not in ("READY TO SWITCH ON", "SWITCHED ON"):
            self._goto(CW_SHUTDOWN, ("READY TO SWITCH ON",), timeout_s)
        self._goto(CW_SWITCH_ON, ("SWITCHED ON", "OPERATION ENABLED"), timeout_s)
        self._goto(CW_ENABLE, ("OPERATION ENABLED",), timeout_s)

    def disable(self, timeout_s: float = 1.0) -> str:
        """Remove torque: shutdown to Ready To Switch On (or Switch On Disabled)."""
        return self._goto(CW_SHUTDOWN, ("READY TO SWITCH ON", "SWITCH ON DISABLED", "FAULT"),
                          timeout_s)

    def quick_stop(self) -> None:
        self.write("controlword", CW_QUICK_STOP)

    def error_code(self) -> int:
        return int(self.read("error_code"))

    # --- program table and recorder ---------------------------------------------------------
    def counts_per_rad(self) -> float:
        return self.scaling.position_counts_per_rev / TWO_PI

    def table_bytes(self, traj: Trajectory) -> bytes:
        """The trajectory as int32 program-table setpoints (LSBs, relative to the start)."""
        lsb = np.rint((traj.position_rad - traj.position_rad[0]) * self.counts_per_rad()
                      * self.scaling.program_lsb_per_count)
        if np.max(np.abs(lsb)) >= 2**31:
            raise DriveError("the program does not fit int32 setpoints; lower "
                             "program_lsb_per_count or the travel")
        return lsb.astype("<i4").tobytes()

    def load_program(self, traj: Trajectory, progress: Progress | None = None) -> None:
        self.block_download("program_table", self.table_bytes(traj), progress)

    def channel_mask(self, channels: Sequence[str]) -> int:
        return sum(1 << self.profile.recorder.bits[c] for c in channels)

    def arm_recorder(self, channels: Sequence[str], samples: int) -> None:
        if samples > self.profile.recorder.max_samples:
            raise DriveError(f"the recording needs {samples} samples, the recorder holds "
                             f"{self.profile.recorder.max_samples}; shorten the program")
        self.write("recorder_control", 0)
        self.write("recorder_channels", self.channel_mask(channels))
        self.write("recorder_length", samples)
        self.write("recorder_trigger", 1)
        self.write("recorder_control", 1)

    def set_table_mode(self) -> None:
        self.write("modes_of_operation", self.profile.drive.table_mode)

    def start_program(self) -> None:
        self.write("program_control", 1)

    def stop_program(self) -> None:
        self.write("program_control", 0)

    def program_status(self) -> int:
        return int(self.read("program_status"))

    def read_recording(self, channels: Sequence[str], progress: Progress | None = None
                       ) -> Recording:
        """Upload the recorder's data; columns in drive units, ordered by the profile's bits."""
        order = sorted(channels, key=lambda c: self.profile.recorder.bits[c])
        count = int(self.read("recorder_count"))
        data = self.block_upload("recorder_data", count * 4 * len(order), progress)
        dtype = "<f4" if self.profile.recorder.sample_type == "real32" else "<i4"
        if len(data) % (4 * len(order)):
            raise DriveError(f"recorder data is {len(data)} bytes, not a whole number of "
                             f"{len(order)}-channel samples")
        arr = np.frombuffer(data, dtype=dtype).astype(np.float64).reshape(-1, len(order))
        return Recording(self.scaling.fs_hz, {c: arr[:, k] for k, c in enumerate(order)})

    # --- scaling to SI ----------------------------------------------------------------------
    def to_trace(self, rec: Recording, metadata: Mapping[str, str]) -> Trace:
        """SI trace from a recording: positions [rad], velocity [rad/s] re-timed by the
        profile's ``velocity_delay_s`` so that every column describes the same instant,
        currents [A]."""
        sc = self.scaling
        rad_per_count = TWO_PI / sc.position_counts_per_rev
        n = next(iter(rec.channels.values())).size
        t = np.arange(n, dtype=np.float64) / sc.fs_hz
        cols: dict[str, np.ndarray] = {"t_s": t}
        ch = rec.channels
        if "velocity_actual" in ch:
            v = ch["velocity_actual"] * rad_per_count
            if self.profile.recorder.velocity_unit == "counts/sample":
                v = v * sc.fs_hz
            if sc.velocity_delay_s > 0 and n > 1:
                v = np.interp(t + sc.velocity_delay_s, t, v)
            cols["velocity_rad_s"] = v
        for src, dst in (("current_actual", "current_a"), ("current_command", "current_cmd_a")):
            if src in ch:
                cols[dst] = ch[src] / sc.current_counts_per_a
        for src, dst in (("position_actual", "position_rad"),
                         ("position_demand", "position_demand_rad")):
            if src in ch:
                cols[dst] = ch[src] * rad_per_count
        if "velocity_rad_s" not in cols:
            if "position_rad" not in cols:
                raise DriveError("the recording has neither velocity nor position actual")
            cols["velocity_rad_s"] = np.gradient(cols["position_rad"], 1.0 / sc.fs_hz)
        if not any(k in cols for k in ("current_a", "current_cmd_a")):
            cols["current_cmd_a"] = np.zeros(n)
        meta = {"kt_nm_per_a": repr(sc.kt_nm_per_a), "fs_hz": repr(sc.fs_hz), **metadata}
        return make_trace(cols, meta, "recording")
