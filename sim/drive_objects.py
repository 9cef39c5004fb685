"""What each object of the simulated drive reads and writes (the SDO side of
:class:`~canfftune_sim.node.SimDrive`: :class:`ObjectServer` acts on its drive).

Readers take the subindex and return a value (``None``: the EDS default / the last value
written); writers take the subindex and the decoded value (bytes for a DOMAIN) and raise
:class:`canopen.SdoAbortedError` to refuse. Measured values (0x6064, 0x606C, 0x6077, 0x6078)
are what the next loop tick samples.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from canopen.sdo import SdoAbortedError

from .cia402 import State, next_state
from .faults import READ, WRITE

if TYPE_CHECKING:
    from .axis import SimAxis
    from .node import SimDrive

Reader = Callable[[int], Any]
Writer = Callable[[int, Any], None]

_ABORT_INVALID_VALUE = 0x06090030
#: the feedforward gains 0x2001:1..4 (what ``FaultPlan.gain_clamp`` / ``stale_reads`` act on)
_FF_GAINS = {(0x2001, 1), (0x2001, 2), (0x2001, 3), (0x2001, 4)}
#: 0x2000..0x2002 and 0x6065: (index, subindex) -> SimAxis attribute; 0x1010 "save" (application
#: and all) keeps them (``sim/storage.py``)
GAIN_ATTRS: dict[tuple[int, int], str] = {
    (0x2000, 1): "kp",
    (0x2000, 2): "ki",
    (0x2000, 3): "kd",
    (0x2001, 1): "kaff",
    (0x2001, 2): "kb",
    (0x2001, 3): "kfff",
    (0x2001, 4): "kc",
    (0x2001, 5): "ff_lead_cycles",
    (0x2002, 1): "current_limit_counts",
    (0x6065, 0): "following_error_counts",
}


def clip_int(value: float, bits: int) -> int:
    """``value`` rounded into a signed integer of ``bits`` bits (saturating)."""
    limit = 2 ** (bits - 1) - 1
    if not math.isfinite(value):
        return limit if value > 0 else -limit - 1
    return int(min(max(round(value), -limit - 1), limit))


class ObjectServer:
    """The object handlers of one :class:`SimDrive` (module docstring)."""

    def __init__(self, drive: SimDrive) -> None:
        self.drive = drive

    def handlers(self) -> tuple[dict[int, Reader], dict[int, Writer]]:
        """``(readers, writers)`` by index."""
        d = self.drive

        def axis() -> SimAxis:
            return d.axis  # rebuilt at a power cycle

        readers: dict[int, Reader] = {
            0x1001: lambda sub: 0x01 if d.state is State.FAULT else 0x00,
            0x1010: lambda sub: 1 if 1 <= sub <= 4 else None,  # 1: saves on command (CiA 301)
            0x1018: self._read_identity,
            0x2000: lambda sub: self._read_gain(0x2000, sub),
            0x2001: lambda sub: self._read_gain(0x2001, sub),
            0x2002: lambda sub: self._read_gain(0x2002, sub),
            0x2FF1: d.supervision.record,
            0x603F: lambda sub: d.error_code,
            0x6040: lambda sub: d.controlword,
            0x6041: lambda sub: d.status_bits(),
            0x6060: lambda sub: d.mode_requested,
            0x6061: lambda sub: d.mode,
            0x6062: lambda sub: clip_int(axis().demand_counts, 32),
            0x6064: lambda sub: clip_int(axis().position_counts, 32),
            0x6065: lambda sub: int(round(axis().following_error_counts)),
            0x606C: lambda sub: clip_int(axis().velocity_counts_s, 32),
            0x6077: lambda sub: clip_int(d.std.torque_per_mille(axis().current_counts), 16),
            0x6078: lambda sub: clip_int(d.std.current_per_mille(axis().current_counts), 16),
            0x60F4: lambda sub: clip_int(axis().demand_counts - axis().position_counts, 32),
            0x6502: lambda sub: d.supported_modes(),
            **d.program.readers(),
        }
        writers: dict[int, Writer] = {
            0x1010: d.storage.save,
            0x2000: lambda sub, v: self._write_gain(0x2000, sub, v),
            0x2001: lambda sub, v: self._write_gain(0x2001, sub, v),
            0x2002: lambda sub, v: self._write_gain(0x2002, sub, v),
            0x6040: self.write_controlword,
            0x6060: self.write_mode,
            0x6065: lambda sub, v: self._write_gain(0x6065, 0, v),
            **d.program.writers(),
        }
        for index in d.std.INDICES:
            readers[index] = self._standard_reader(index)
            writers[index] = self._standard_writer(index)
        return readers, writers

    def _standard_reader(self, index: int) -> Reader:
        return lambda sub: self.drive.std.read(index, sub)

    def _standard_writer(self, index: int) -> Writer:
        return lambda sub, value: self._write_standard(index, sub, value)

    # ---------------------------------------------------------------- modes
    def write_mode(self, sub: int, value: int) -> None:
        """0x6060: checked now, 0x6061 follows after ``mode_switch_delay_s``."""
        d = self.drive
        if not d.accepts_mode(value):
            raise SdoAbortedError(_ABORT_INVALID_VALUE)
        d.mode_requested = value
        delay = d.options.mode_switch_delay_s
        if delay > 0 and d.world is not None:
            d.timers.set("mode switch", d.now() + delay, self._switch_mode)
        else:
            self._switch_mode()

    def _switch_mode(self) -> None:
        d = self.drive
        if d.mode != d.mode_requested:
            if d.program.running:
                d.program.abort()
            d.mode = d.mode_requested
            d.mode_changed()

    # ---------------------------------------------------------------- the SDO server's callbacks
    def check_download(self, index: int, subindex: int, size: int | None) -> None:
        """At the initiate request of a write: injected faults, refuse what cannot fit."""
        d = self.drive
        d.requests.append((WRITE, index, subindex, None))
        self.access(index, subindex, WRITE)
        d.program.check_download(index, size)

    def on_read(self, index: int, subindex: int, od: Any) -> Any:
        d = self.drive
        d.requests.append((READ, index, subindex, None))
        self.access(index, subindex, READ)
        if index == 0x606C and d.faults.plan.velocity_counts_s is not None:
            d.faults.count("velocity")
            return int(d.faults.plan.velocity_counts_s)
        reader = d._readers.get(index)
        return None if reader is None else reader(subindex)

    def on_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        d = self.drive
        value = od.decode_raw(data) if od.data_type != 0x0F else data
        if od.data_type != 0x0F:
            d.requests.append(("value", index, subindex, value))
        writer = d._writers.get(index)
        if writer is not None:
            writer(subindex, value)

    # ---------------------------------------------------------------- readers / writers
    def access(self, index: int, subindex: int, op: str) -> None:
        """An SDO request reached the drive: injected aborts and moments."""
        d = self.drive
        code, fired = d.faults.access(index, subindex, op)
        d.moments(fired)
        if "silent" in fired:
            raise SdoAbortedError(0x08000000)  # never sent: the node is silent now
        if code is not None:
            raise SdoAbortedError(code)

    def _read_identity(self, subindex: int) -> int | None:
        d = self.drive
        c = d.config
        return {1: c.vendor_id, 2: c.product_code, 3: c.revision, 4: c.serial}.get(subindex)

    def _read_gain(self, index: int, subindex: int) -> float | None:
        d = self.drive
        attr = GAIN_ATTRS.get((index, subindex))
        stale = d._stale.get((index, subindex))
        if stale is not None and stale[1] > 0:
            d._stale[(index, subindex)] = (stale[0], stale[1] - 1)
            d.faults.count("stale")
            return stale[0]
        if attr == "current_limit_counts":
            return float(d.manufacturer_limit_counts)
        return None if attr is None else float(getattr(d.axis, attr))

    def gains(self) -> dict[str, float]:
        """The gains in force (SimAxis attribute -> value)."""
        d = self.drive
        out = {attr: float(getattr(d.axis, attr)) for attr in GAIN_ATTRS.values()}
        out["current_limit_counts"] = float(d.manufacturer_limit_counts)
        return out

    def preset_gains(self, values: dict[str, float], store: bool) -> None:
        d = self.drive
        for attr, value in values.items():
            if attr == "current_limit_counts":
                d.manufacturer_limit_counts = float(value)
            else:
                setattr(d.axis, attr, float(value))
        d._apply_limits()
        if store:
            d._nv_store = self.gains()

    def _write_gain(self, index: int, subindex: int, value: float) -> None:
        d = self.drive
        attr = GAIN_ATTRS.get((index, subindex))
        if attr is None:
            return
        plan = d.faults.plan
        if (index, subindex) in _FF_GAINS:
            if plan.stale_reads:
                d._stale[(index, subindex)] = (float(getattr(d.axis, attr)), plan.stale_reads)
            clamp = plan.gain_clamp
            if clamp is not None and abs(value) > clamp:
                d.faults.count("clamp")
                value = math.copysign(clamp, value)
        if attr == "current_limit_counts":
            d.manufacturer_limit_counts = float(value)
            d._apply_limits()
        else:
            setattr(d.axis, attr, float(value))

    def _write_standard(self, index: int, sub: int, value: int) -> None:
        d = self.drive
        d.std.write(index, sub, value)
        if index == 0x1016:
            d.supervision.subscribe()

    def write_controlword(self, subindex: int, value: int) -> None:
        d = self.drive
        previous, d.controlword = d.controlword, value
        state = next_state(d.state, value, previous)
        if (d.state.name, state.name) in d.faults.plan.refuse:
            d.faults.count("refuse")
            state = d.state
        if d.state is State.FAULT and state is not State.FAULT:
            d.axis.clear_fault()
            d.error_code = 0
            d.internal_limit = False
            if d.network is not None:
                d.node.emcy.reset()
        d.set_state(state)
