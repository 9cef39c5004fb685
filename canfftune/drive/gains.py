"""Where an axis' feedforward gains live, behind one protocol: read (for the backup), write,
read back, and the value as it will be stored. :class:`DriveGains` keeps them in the drive's
gain objects; a motion path may keep some elsewhere (the CSP path's upstream controller)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Protocol

from ..config.objects import TUNED_NAMES
from .drive import Drive
from .objects import as_stored, same_value


class GainStore(Protocol):
    """The feedforward gains of one axis, in the drive's units."""

    def read(self) -> dict[str, float | int]:
        """The gains there are now (what a backup saves), by name."""
        ...

    def write(self, values: Mapping[str, float | int]) -> None:
        """Set gains by name."""
        ...

    def verify(self, values: Mapping[str, float | int]) -> dict[str, float | int]:
        """Read ``values``' gains back; returns what is held."""
        ...

    def stored_value(self, name: str, value: float) -> float | int:
        """``value`` as the gain ``name`` will hold it (e.g. REAL32 rounding)."""
        ...


class DriveGains:
    """The gains in the drive's own objects (the gains and the lead the profile maps)."""

    def __init__(self, drive: Drive) -> None:
        self.drive = drive
        self.names = tuple(n for n in TUNED_NAMES if drive.has(n))

    def read(self) -> dict[str, float | int]:
        """Every mapped gain, read from the drive."""
        return {n: self.drive.read(n) for n in self.names}

    def write(self, values: Mapping[str, float | int]) -> None:
        """Write each gain."""
        for n, v in values.items():
            self.drive.write(n, v)

    def verify(self, values: Mapping[str, float | int]) -> dict[str, float | int]:
        """Read ``values``' objects back; a mismatch is read once more (a drive may apply a
        write a cycle late). Returns what the drive holds."""
        back = {n: self.drive.read(n) for n in values}
        for n, v in values.items():
            if not same_value(back[n], v):
                back[n] = self.drive.read(n)
        return back

    def stored_value(self, name: str, value: float) -> float | int:
        """``value`` as the object's type stores it."""
        return as_stored(self.drive.ref(name), value)
