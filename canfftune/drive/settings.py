"""Drive settings a run changes for its duration (PDO communication and mapping, the SYNC
objects, the mode of operation, limits, supervision): read before the run writes them, written
back after it, whatever happens.

A setting the drive does not have (abort 0x06020000 "object does not exist" or 0x06090011
"sub-index does not exist") is left out: the run does not write it either. Restoring follows
CiA 301's rules for the objects that have them: a PDO's mapping is changed only while the PDO is
invalid (COB-ID bit 31) and its entry count 0, then the count, the transmission type and last
the COB-ID go back; the SYNC counter overflow (0x1019) only while the communication cycle period
(0x1006) is 0.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from ..config.objects import ObjectRef
from ..errors import CanfftuneError, SdoAbort
from .node import DriveNode

#: the object or the sub-index does not exist
ABSENT = frozenset({0x06020000, 0x06090011})
#: PDO communication and mapping parameter ranges (RPDO, TPDO)
_COMM = ((0x1400, 0x15FF), (0x1800, 0x19FF))
_MAPPING = ((0x1600, 0x17FF), (0x1A00, 0x1BFF))
PDO_INVALID = 0x80000000
#: an RPDO's COB-ID bit 30 is reserved (a strict drive refuses it)
RPDO_RESERVED = 0x40000000
SYNC_PERIOD, SYNC_OVERFLOW = 0x1006, 0x1019
#: the interpolation time period: value (sub 1) and power of ten (sub 2), a pair whose
#: intermediate combination a drive may refuse (value or range aborts)
IPOL_PERIOD = 0x60C2
_RANGE_ABORTS = frozenset({0x06090030, 0x06090031, 0x06090032})


@dataclass(frozen=True)
class Setting:
    """One setting as it was before the run: its name, where it lives, its value."""

    name: str
    ref: ObjectRef
    value: float | int


def _in(index: int, ranges: tuple[tuple[int, int], ...]) -> bool:
    return any(lo <= index <= hi for lo, hi in ranges)


def is_pdo_object(index: int) -> bool:
    """A PDO communication or mapping parameter (0x1400-0x1BFF)."""
    return _in(index, _COMM) or _in(index, _MAPPING)


def comm_index(index: int) -> int:
    """The communication parameter of the PDO a mapping or communication index belongs to."""
    return index - 0x200 if _in(index, _MAPPING) else index


def read_settings(node: DriveNode, refs: Sequence[tuple[str, ObjectRef]]) -> tuple[Setting, ...]:
    """The present value of each ``(name, ref)``; absent objects are left out (module
    docstring). Any other failure raises (nothing has been written yet)."""
    out: list[Setting] = []
    for name, ref in refs:
        try:
            out.append(Setting(name, ref, node.read_ref(ref, name)))
        except SdoAbort as err:
            if err.code not in ABSENT:
                raise
    return tuple(out)


class Restorer:
    """Writes settings back in CiA 301's order (module docstring); collects what failed."""

    def __init__(self, node: DriveNode) -> None:
        self.node = node
        self.failed: list[str] = []

    def _write(self, name: str, ref: ObjectRef, value: float | int) -> bool:
        try:
            self.node.write_ref(ref, name, value)
            return True
        except SdoAbort as err:
            if (
                err.code == 0x06090030
                and _in(ref.index, ((0x1400, 0x15FF),))
                and ref.subindex == 1
                and int(value) & RPDO_RESERVED
            ):  # a drive that reported bit 30 but refuses it written: the value without it
                return self._write(name, ref, int(value) & ~RPDO_RESERVED)
            self.failed.append(f"{name} ({ref}): {err}")
        except CanfftuneError as err:
            self.failed.append(f"{name} ({ref}): {err}")
        return False

    def _pre_operational(self) -> None:
        self.node.node.nmt.state = "PRE-OPERATIONAL"  # addressed to this node only

    def _pdo(self, group: Sequence[Setting]) -> None:
        """One PDO: invalidate, clear the mapping, entries, count, type, COB-ID."""
        cob = next((s for s in group if _in(s.ref.index, _COMM) and s.ref.subindex == 1), None)
        count = next((s for s in group if _in(s.ref.index, _MAPPING) and s.ref.subindex == 0), None)
        if cob is not None:
            self._write(cob.name, cob.ref, int(cob.value) | PDO_INVALID)
        if count is not None:
            self._write(count.name, count.ref, 0)
        for s in group:
            if _in(s.ref.index, _MAPPING) and s.ref.subindex > 0:
                self._write(s.name, s.ref, s.value)
        if count is not None:
            self._write(count.name, count.ref, count.value)
        for s in group:
            if _in(s.ref.index, _COMM) and s.ref.subindex > 1:
                self._write(s.name, s.ref, s.value)
        if cob is not None:
            self._write(cob.name, cob.ref, cob.value)

    def _pair(self, pair: Sequence[Setting]) -> None:
        """Both halves of a value pair: in the order given, or (if the first half's
        intermediate combination is refused) the other way round."""
        first, second = pair
        try:
            self.node.write_ref(first.ref, first.name, first.value)
        except SdoAbort as err:
            if err.code not in _RANGE_ABORTS:
                self.failed.append(f"{first.name} ({first.ref}): {err}")
                return
            if self._write(second.name, second.ref, second.value):
                self._write(first.name, first.ref, first.value)
            return
        except CanfftuneError as err:
            self.failed.append(f"{first.name} ({first.ref}): {err}")
            return
        self._write(second.name, second.ref, second.value)

    def _changed(self, settings: Sequence[Setting]) -> list[Setting]:
        """The settings whose value differs from the backup now (or cannot be read); a PDO
        whose objects are all as they were is left alone."""
        differs: list[Setting] = []
        for s in settings:
            try:
                if self.node.read_ref(s.ref, s.name) == s.value:
                    continue
            except CanfftuneError:
                pass
            differs.append(s)
        touched = {comm_index(s.ref.index) for s in differs if is_pdo_object(s.ref.index)}
        return [
            s
            for s in settings
            if s in differs or (is_pdo_object(s.ref.index) and comm_index(s.ref.index) in touched)
        ]

    def run(self, settings: Sequence[Setting]) -> list[str]:
        """Write back the ``settings`` the run changed (each even if another fails); the
        failures, as text."""
        settings = self._changed(settings)
        pdos: dict[int, list[Setting]] = {}
        for s in settings:
            if is_pdo_object(s.ref.index):
                pdos.setdefault(comm_index(s.ref.index), []).append(s)
        if pdos:  # CiA 301: the PDO mapping changes in NMT Pre-Operational
            try:
                self.node.sdo.call("NMT pre-operational", self._pre_operational)
            except CanfftuneError as err:
                self.failed.append(f"NMT pre-operational: {err}")
        for group in pdos.values():
            self._pdo(group)
        self._others([s for s in settings if not is_pdo_object(s.ref.index)])
        return self.failed

    def _others(self, others: list[Setting]) -> None:
        """The settings that are no PDO's: 0x1006 zero while 0x1019 is written, the 0x60C2
        pair last."""
        period = next((s for s in others if s.ref.index == SYNC_PERIOD), None)
        if period is not None and any(s.ref.index == SYNC_OVERFLOW for s in others):
            self._write(period.name, period.ref, 0)  # 0x1019 is written only while 0x1006 = 0
            others = [s for s in others if s is not period] + [period]
        ipol = sorted(
            (s for s in others if s.ref.index == IPOL_PERIOD), key=lambda s: s.ref.subindex
        )
        for s in others:
            if s.ref.index != IPOL_PERIOD:
                self._write(s.name, s.ref, s.value)
        if len(ipol) == 2:
            self._pair(ipol)
        else:
            for s in ipol:
                self._write(s.name, s.ref, s.value)


def restore_settings(node: DriveNode, settings: Sequence[Setting]) -> list[str]:
    """Write ``settings`` back (module docstring); what could not be written, as text."""
    return Restorer(node).run(settings)
