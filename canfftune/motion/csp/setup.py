"""Setting a drive up for cyclic synchronous position: the PDO mapping of ``[csp]`` (with
canopen's PDO classes on the :class:`canopen.RemoteNode`), the SYNC period and counter, and the
rated torque. Every exchange goes through the drive's SDO policy (:mod:`canfftune.bus.sdo`).
"""

from __future__ import annotations

import functools
import struct
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

from canopen import objectdictionary as cod
from canopen.pdo import PDO, RPDO, TPDO, PdoMap

from ...config.csp import CspConfig, PdoSpec, period_value
from ...config.objects import ObjectRef
from ...drive.drive import Drive
from ...errors import DriveError, SdoAbort
from ..path import Reporter

MODE_CSP = 8
_OD_TYPES = {
    "int8": cod.INTEGER8,
    "uint8": cod.UNSIGNED8,
    "int16": cod.INTEGER16,
    "uint16": cod.UNSIGNED16,
    "int32": cod.INTEGER32,
    "uint32": cod.UNSIGNED32,
    "real32": cod.REAL32,
}
_MISSING_OBJECT = (0x06020000, 0x06090011)


def _add_od(od: cod.ObjectDictionary, entries: Mapping[str, ObjectRef]) -> None:
    """Describe the objects the PDOs carry in the RemoteNode's (otherwise empty) dictionary,
    for canopen's PDO classes."""
    for name, ref in entries.items():
        var = cod.ODVariable(name, ref.index, ref.subindex)
        var.data_type, var.access_type = _OD_TYPES[ref.type], "rw"
        if ref.subindex == 0:
            if ref.index not in od:
                od.add_object(var)
            continue
        if ref.index not in od:
            od.add_object(cod.ODRecord(name, ref.index))
        rec = od[ref.index]
        if isinstance(rec, cod.ODRecord) and ref.subindex not in rec:
            rec.add_member(var)


def _add_pdo_params(
    od: cod.ObjectDictionary, numbers: Sequence[int], com: int, mapping: int
) -> None:
    """Describe the communication and mapping parameters of PDOs ``numbers``."""
    for n in numbers:
        for index, subs in (
            (com + n - 1, ((1, cod.UNSIGNED32), (2, cod.UNSIGNED8))),
            (mapping + n - 1, ((0, cod.UNSIGNED8), *((s, cod.UNSIGNED32) for s in range(1, 9)))),
        ):
            if index in od:
                continue
            rec = cod.ODRecord(f"PDO parameter 0x{index:04X}", index)
            for sub, dtype in subs:
                var = cod.ODVariable(f"sub{sub}", index, sub)
                var.data_type, var.access_type = dtype, "rw"
                rec.add_member(var)
            od.add_object(rec)


@dataclass(frozen=True)
class Mapped:
    """A drive set up for CSP: its RPDO and TPDO maps (in ``[csp]`` order) and the rated
    torque [N·m] (None if neither torque actual nor offsets are used)."""

    rpdos: tuple[PdoMap, ...]
    tpdos: tuple[PdoMap, ...]
    rated_torque_nm: float | None


class CspSetup:
    """Maps the PDOs and writes the SYNC settings of ``cfg`` into ``drive`` (once)."""

    def __init__(self, drive: Drive, cfg: CspConfig) -> None:
        self.d, self.cfg = drive, cfg

    def run(self, ui: Reporter, on_tpdo: Callable[[int, PdoMap], None]) -> Mapped:
        """Check the drive supports CSP, map the PDOs (``on_tpdo(i, map)`` receives TPDO
        ``i``'s frames), write the SYNC settings, read the rated torque, NMT start."""
        d, cfg = self.d, self.cfg
        ui.step(
            f"configuring {len(cfg.rpdos)} RPDO(s) and {len(cfg.tpdos)} TPDO(s) for cyclic "
            f"synchronous position at {cfg.cycle_hz:g} Hz"
        )
        self._check_mode()
        self._describe()
        d.sdo.call("NMT pre-operational", lambda: self._nmt("PRE-OPERATIONAL"))
        self._disable_others()
        node = d.node
        rmaps = tuple(self._save(node.rpdo[s.number], s, "rpdo") for s in cfg.rpdos)
        tmaps = tuple(self._save(node.tpdo[s.number], s, "tpdo") for s in cfg.tpdos)
        for i, m in enumerate(tmaps):
            m.add_callback(functools.partial(on_tpdo, i))
        self._write_sync_settings()
        rated = self._rated_torque_nm()
        d.sdo.call("NMT start", lambda: self._nmt("OPERATIONAL"))
        return Mapped(rmaps, tmaps, rated)

    def _check_mode(self) -> None:
        try:
            modes: int | None = self.d.read_u32(
                0x6502, 0, "reading the supported drive modes (0x6502)"
            )
        except SdoAbort:
            modes = None  # not every drive has 0x6502: the mapping will tell
        if modes is not None and not modes & 0x80:
            raise DriveError(
                f"node {self.d.node_id} does not support cyclic synchronous position "
                f'(0x6502 = 0x{modes:08X}, bit 7 clear); use motion = "table" or '
                "another drive"
            )

    def _describe(self) -> None:
        """The RemoteNode's dictionary gets the PDO objects; canopen's PDO classes on it."""
        cfg, prof, node = self.cfg, self.d.profile, self.d.node
        od = node.object_dictionary
        _add_od(
            od, {name: cfg.ref(prof, name) for s in (*cfg.rpdos, *cfg.tpdos) for name in s.objects}
        )
        _add_pdo_params(od, sorted({1, 2, 3, 4} | {s.number for s in cfg.rpdos}), 0x1400, 0x1600)
        _add_pdo_params(od, sorted({1, 2, 3, 4} | {s.number for s in cfg.tpdos}), 0x1800, 0x1A00)
        node.rpdo, node.tpdo = RPDO(node), TPDO(node)
        node.pdo = PDO(node, node.rpdo, node.tpdo)
        for p in (node.rpdo, node.tpdo, node.pdo):
            p.network = node.network

    def _nmt(self, state: str) -> None:
        self.d.node.nmt.state = state

    def _disable_others(self) -> None:
        """Other PDOs off: their frames would look like ours."""
        cfg, node_id = self.cfg, self.d.node_id
        used = {("r", s.number) for s in cfg.rpdos} | {("t", s.number) for s in cfg.tpdos}
        for kind, com, base in (("r", 0x1400, 0x200), ("t", 0x1800, 0x180)):
            for n in range(1, 5):
                if (kind, n) not in used:
                    cob = 0x80000000 | (base + 0x100 * (n - 1) + node_id)
                    self._write_ignoring_missing(com + n - 1, 1, struct.pack("<I", cob))

    def _write_ignoring_missing(self, index: int, sub: int, data: bytes) -> None:
        try:
            self.d.sdo.download(index, sub, data, f"writing 0x{index:04X}:{sub}")
        except SdoAbort as err:
            if err.code not in _MISSING_OBJECT:
                raise

    def _save(self, m: PdoMap, spec: PdoSpec, direction: str) -> PdoMap:
        """Map ``spec`` into ``m`` and save it (the same writes again: safe to repeat)."""
        m.clear()
        for name in spec.objects:
            ref = self.cfg.ref(self.d.profile, name)
            m.add_variable(ref.index, ref.subindex)
        cob_id = spec.can_id("rpdo" if direction == "rpdo" else "tpdo", self.d.node_id)
        m.cob_id, m.trans_type, m.enabled, m.rtr_allowed = cob_id, 1, True, False
        what = (
            f"saving the {direction.upper()}{spec.number} mapping ({', '.join(spec.objects)}) "
            f"at COB-ID 0x{cob_id:03X}"
        )
        self.d.sdo.call(what, m.save)
        return m

    def _write_sync_settings(self) -> None:
        d, cfg = self.d, self.cfg
        sdo = d.sdo
        period_s = 1.0 / cfg.cycle_hz
        if cfg.period_object == "communication_cycle_period":
            sdo.download(0x1006, 0, struct.pack("<I", 0), "writing 0x1006 = 0 (before 0x1019)")
        if cfg.sync_counter_overflow:
            ov = cfg.sync_counter_overflow
            sdo.download(0x1019, 0, bytes([ov]), f"writing the SYNC counter overflow 0x1019 = {ov}")
        else:
            self._write_ignoring_missing(0x1019, 0, b"\0")
        if cfg.sync_cob_id != 0x80:
            what = f"writing the SYNC COB-ID 0x1005 = 0x{cfg.sync_cob_id:03X}"
            sdo.download(0x1005, 0, struct.pack("<I", cfg.sync_cob_id), what)
        if cfg.period_object == "communication_cycle_period":
            us = int(round(period_s * 1e6))
            sdo.download(0x1006, 0, struct.pack("<I", us), f"writing 0x1006 = {us} µs")
        elif cfg.period_object == "interpolation_time_period":
            pv = period_value(period_s)
            if pv is None:  # csp_config refused such a rate
                raise DriveError(f"0x60C2 cannot express the SYNC period {period_s:g} s")
            value, index = pv
            what = f"writing the interpolation time period 0x60C2 = {value}e{index} s"
            sdo.download(0x60C2, 1, bytes([value]), what)
            sdo.download(0x60C2, 2, struct.pack("<b", index), what)

    def _rated_torque_nm(self) -> float | None:
        cfg = self.cfg
        if cfg.current_source != "torque_actual" and cfg.feedforward != "torque_offset":
            return None
        mnm = float(self.d.read("rated_torque"))
        if not mnm > 0:
            raise DriveError(
                f"the drive reports a rated torque (0x6076) of {mnm:g} mN·m; "
                "torque actual/offset need it > 0"
            )
        return mnm / 1000.0
