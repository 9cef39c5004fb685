"""PDOs of the simulated CSP drive: the extra object-dictionary entries and the PDO parameters.

The CiA 301 PDO objects are served with the rules a real slave applies (CiA 301 §7.5.2.35-38):

- 0x1400..0x1403 / 0x1800..0x1803 communication parameters: sub 1 COB-ID (bit 31 set = PDO not
  valid; the COB-ID of a valid PDO cannot be changed: abort 0x06090030; bit 29, 29-bit frames,
  is refused; bit 30 of an RPDO, reserved in CiA 301, is refused with 0x06090030 by a strict
  drive and ignored otherwise; bit 30 of a TPDO, "no RTR", is kept), sub 2 transmission type
  (0..240 synchronous, 254/255 event; TPDO also 252/253).
  TPDOs of type 1..240 are sent on every n-th SYNC; RPDOs of type 0..240 take effect at the next
  SYNC, of type 254/255 at once.
- 0x1600..0x1603 / 0x1A00..0x1A03 mapping: sub 0 = number of entries (0..8), writable only while
  the PDO is not valid (abort 0x08000022); entries 1..8 = ``index << 16 | subindex << 8 | bits``,
  writable only while sub 0 is 0 (abort 0x08000022). An entry naming an object that cannot be
  mapped in that direction, or with the wrong length, aborts 0x06040041; more than 64 bits in
  one PDO abort 0x06040042 (checked when sub 0 is written).

Everything here is the simulator's own code; it does not import canfftune.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from canopen import objectdictionary as od
from canopen.sdo import SdoAbortedError

PDO_COUNT = 4
PDO_NOT_VALID = 1 << 31
_FRAME_29BIT = 1 << 29
_COB_MASK = 0x7FF

_ABORT_INVALID_VALUE = 0x06090030
_ABORT_DEVICE_STATE = 0x08000022
_ABORT_CANNOT_MAP = 0x06040041
_ABORT_PDO_LENGTH = 0x06040042

_RESERVED_BIT30 = 1 << 30

#: objects a master may write through an RPDO
RPDO_MAPPABLE = frozenset({(0x607A, 0), (0x60B2, 0)})
#: objects the drive may send in a TPDO (0x2030, the SYNC counter echo, only where it exists)
TPDO_MAPPABLE = frozenset(
    {
        (0x6041, 0),
        (0x6062, 0),
        (0x6064, 0),
        (0x606C, 0),
        (0x6077, 0),
        (0x6078, 0),
        (0x603F, 0),
        (0x6061, 0),
        (0x607A, 0),
        (0x60F4, 0),
    }
)
ECHO = (0x2030, 0)
#: 0x2FF0:0 = 1: "this is a lockstep simulator" (only our simulated drive, only in lockstep)
LOCKSTEP_OBJECT = 0x2FF0


def _var(
    name: str,
    index: int,
    sub: int,
    data_type: int,
    access: str = "rw",
    default: int | None = None,
    lo: int | None = None,
    hi: int | None = None,
) -> od.ODVariable:
    v = od.ODVariable(name, index, sub)
    v.data_type = data_type
    v.access_type = access
    v.default = default
    v.min, v.max = lo, hi
    return v


def _record(name: str, index: int, members: list[od.ODVariable]) -> od.ODRecord:
    rec = od.ODRecord(name, index)
    for m in members:
        rec.add_member(m)
    return rec


def add_csp_objects(
    dictionary: od.ObjectDictionary, node_id: int, *, echo: bool = False, lockstep: bool = False
) -> None:
    """Add the CSP objects (SYNC, SYNC window, PDOs, 0x607A, 0x60B2, 0x60C2; the SYNC counter
    echo 0x2030 if ``echo``, the lockstep declaration 0x2FF0 if ``lockstep``)."""
    u8, u32 = od.UNSIGNED8, od.UNSIGNED32
    objs: list[od.ODVariable | od.ODRecord] = [
        _var("COB-ID SYNC message", 0x1005, 0, u32, default=0x80),
        _var("Communication cycle period", 0x1006, 0, u32, default=0),
        _var("Synchronous window length", 0x1007, 0, u32, default=0),
        _var("Synchronous counter overflow value", 0x1019, 0, u8, default=0),
        _var("Target position", 0x607A, 0, od.INTEGER32, default=0),
        _var("Torque offset", 0x60B2, 0, od.INTEGER16, default=0),
        _record(
            "Interpolation time period",
            0x60C2,
            [
                _var("Highest sub-index supported", 0x60C2, 0, u8, "ro", default=2),
                _var("Interpolation time period value", 0x60C2, 1, u8, default=2),
                _var("Interpolation time index", 0x60C2, 2, od.INTEGER8, default=-3, lo=-6, hi=0),
            ],
        ),
    ]
    for n in range(PDO_COUNT):
        objs += _pdo_objects(n, node_id)
    if echo:
        objs.append(_var("SYNC counter echo", 0x2030, 0, u8, "ro", default=0))
    if lockstep:
        objs.append(_var("Lockstep simulator", LOCKSTEP_OBJECT, 0, u8, "ro", default=1))
    for obj in objs:
        dictionary.add_object(obj)
    for index, sub in RPDO_MAPPABLE | TPDO_MAPPABLE | ({ECHO} if echo else set()):
        var = dictionary[index]
        (var if isinstance(var, od.ODVariable) else var[sub]).pdo_mappable = True


def _pdo_objects(n: int, node_id: int) -> list[od.ODVariable | od.ODRecord]:
    """Communication and mapping parameters of RPDO and TPDO ``n + 1``."""
    u8, u16, u32 = od.UNSIGNED8, od.UNSIGNED16, od.UNSIGNED32
    objs: list[od.ODVariable | od.ODRecord] = []
    for com, mapping, base, kind, top in (
        (0x1400, 0x1600, 0x200, "RPDO", 2),
        (0x1800, 0x1A00, 0x180, "TPDO", 6),
    ):
        cob = PDO_NOT_VALID | (base + 0x100 * n + node_id)
        members = [
            _var("Highest sub-index supported", com + n, 0, u8, "ro", default=top),
            _var("COB-ID", com + n, 1, u32, default=cob),
            _var("Transmission type", com + n, 2, u8, default=255),
        ]
        if kind == "TPDO":
            members += [
                _var("Inhibit time", com + n, 3, u16, default=0),
                _var("Event timer", com + n, 5, u16, default=0),
                _var("SYNC start value", com + n, 6, u8, default=0),
            ]
        entries = [_var(f"Mapped object {s}", mapping + n, s, u32, default=0) for s in range(1, 9)]
        count = _var("Number of mapped objects", mapping + n, 0, u8, default=0, lo=0, hi=8)
        objs.append(_record(f"{kind}{n + 1} communication parameter", com + n, members))
        objs.append(_record(f"{kind}{n + 1} mapping parameter", mapping + n, [count, *entries]))
    return objs


@dataclass
class Pdo:
    """One PDO's parameters (and, for an RPDO, the last data received)."""

    number: int
    transmit: bool
    cob_id: int
    trans_type: int = 255
    count: int = 0
    entries: list[int] = field(default_factory=lambda: [0] * 8)
    inhibit: int = 0
    event_timer: int = 0
    sync_start: int = 0
    data: bytes | None = None

    @property
    def valid(self) -> bool:
        return not self.cob_id & PDO_NOT_VALID

    @property
    def can_id(self) -> int:
        return self.cob_id & _COB_MASK

    @property
    def synchronous(self) -> bool:
        """A TPDO sent on every n-th SYNC (1..240), or an RPDO acting at the next SYNC."""
        return 1 <= self.trans_type <= 240 if self.transmit else self.trans_type <= 240

    def mapped(self) -> list[tuple[int, int, int]]:
        """``(index, subindex, bits)`` of each mapped entry."""
        return [(e >> 16, (e >> 8) & 0xFF, e & 0xFF) for e in self.entries[: self.count]]


class PdoTable:
    """The drive's 4 RPDOs and 4 TPDOs, read and written through the SDO callbacks.

    :param strict: Refuse an RPDO COB-ID with the reserved bit 30 (abort 0x06090030).
    :param echo: 0x2030 (the SYNC counter echo) may be mapped.
    """

    def __init__(
        self,
        dictionary: od.ObjectDictionary,
        node_id: int,
        *,
        strict: bool = False,
        echo: bool = False,
    ) -> None:
        self.od = dictionary
        self.strict = strict
        self.tpdo_mappable = TPDO_MAPPABLE | ({ECHO} if echo else set())
        self.rpdo = [
            Pdo(n + 1, False, PDO_NOT_VALID | (0x200 + 0x100 * n + node_id))
            for n in range(PDO_COUNT)
        ]
        self.tpdo = [
            Pdo(n + 1, True, PDO_NOT_VALID | (0x180 + 0x100 * n + node_id))
            for n in range(PDO_COUNT)
        ]

    def _find(self, index: int) -> tuple[Pdo, bool]:
        """The PDO of a parameter index, and whether it is the mapping (not communication)."""
        for base, pdos, mapping in (
            (0x1400, self.rpdo, False),
            (0x1600, self.rpdo, True),
            (0x1800, self.tpdo, False),
            (0x1A00, self.tpdo, True),
        ):
            if base <= index < base + PDO_COUNT:
                return pdos[index - base], mapping
        raise KeyError(index)

    @staticmethod
    def handles(index: int) -> bool:
        return any(base <= index < base + PDO_COUNT for base in (0x1400, 0x1600, 0x1800, 0x1A00))

    def read(self, index: int, sub: int) -> int | None:
        pdo, mapping = self._find(index)
        if mapping:
            return pdo.count if sub == 0 else pdo.entries[sub - 1]
        return {
            1: pdo.cob_id,
            2: pdo.trans_type,
            3: pdo.inhibit,
            5: pdo.event_timer,
            6: pdo.sync_start,
        }.get(sub)

    def write(self, index: int, sub: int, value: int) -> None:
        """Apply an SDO write; raises SdoAbortedError as a slave would."""
        pdo, mapping = self._find(index)
        if mapping:
            if pdo.valid:
                raise SdoAbortedError(_ABORT_DEVICE_STATE)
            if sub == 0:
                self._check_mapping(pdo, value)
                pdo.count = value
            else:
                if pdo.count:
                    raise SdoAbortedError(_ABORT_DEVICE_STATE)
                if value:
                    self._check_entry(pdo, value)
                pdo.entries[sub - 1] = value
            return
        if sub == 1:
            if value & _FRAME_29BIT or (
                self.strict and not pdo.transmit and value & _RESERVED_BIT30
            ):
                raise SdoAbortedError(_ABORT_INVALID_VALUE)
            if pdo.valid and not value & PDO_NOT_VALID and (value & _COB_MASK) != pdo.can_id:
                raise SdoAbortedError(_ABORT_INVALID_VALUE)
            pdo.cob_id = value if pdo.transmit else value & ~_RESERVED_BIT30
        elif sub == 2:
            allowed = (*range(241), 252, 253, 254, 255) if pdo.transmit else (*range(241), 254, 255)
            if value not in allowed:
                raise SdoAbortedError(_ABORT_INVALID_VALUE)
            pdo.trans_type = value
        elif sub == 3:
            pdo.inhibit = value
        elif sub == 5:
            pdo.event_timer = value
        elif sub == 6:
            pdo.sync_start = value

    def _check_entry(self, pdo: Pdo, entry: int) -> None:
        index, sub, bits = entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF
        allowed = self.tpdo_mappable if pdo.transmit else RPDO_MAPPABLE
        if (index, sub) not in allowed:
            raise SdoAbortedError(_ABORT_CANNOT_MAP)
        obj = self.od[index]
        var = obj if isinstance(obj, od.ODVariable) else obj[sub]
        if bits != len(var):
            raise SdoAbortedError(_ABORT_CANNOT_MAP)

    def _check_mapping(self, pdo: Pdo, count: int) -> None:
        total = 0
        for entry in pdo.entries[:count]:
            self._check_entry(pdo, entry)
            total += entry & 0xFF
        if total > 64:
            raise SdoAbortedError(_ABORT_PDO_LENGTH)

    def reset_counts(self) -> None:
        """Forget received RPDO data (on leaving Operation Enabled and at power-on)."""
        for pdo in self.rpdo:
            pdo.data = None
