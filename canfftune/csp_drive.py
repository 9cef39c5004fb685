"""The Drive of a CSP profile (``[drive] motion = "csp"``, docs/csp.md).

:class:`CspDrive` is a :class:`~canfftune.drive.Drive` that, for
``csp.feedforward = "torque_offset"``, holds the gains of the upstream controller (the tool
streams them as torque offsets) instead of writing them to drive objects: they are read, written,
verified and stored-as like any gain, but never touch the bus, and are not part of a backup (the
drive has nothing to restore).

:func:`make_drive` builds the Drive a profile needs.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import canopen

from .csp_config import csp_config
from .drive import Drive
from .profile import GAIN_NAMES, Profile


class CspDrive(Drive):
    """A Drive for CSP profiles (module docstring)."""

    def __init__(self, net: canopen.Network, profile: Profile, **kwargs: Any) -> None:
        super().__init__(net, profile, **kwargs)
        self.csp = csp_config(profile)
        #: gains the tool keeps for the upstream controller (not objects of the drive)
        self.upstream_names: tuple[str, ...] = (
            tuple(n for n in GAIN_NAMES if n not in profile.objects)
            if self.csp.feedforward == "torque_offset"
            else ()
        )
        self._upstream: dict[str, float] = {}

    def upstream_gains(self) -> dict[str, float] | None:
        """The upstream controller's gains (profile units), None while it has none."""
        if not self.upstream_names or not any(self._upstream.values()):
            return None
        return {n: self._upstream.get(n, 0.0) for n in self.upstream_names}

    def read_gains(self) -> dict[str, float | int]:
        out = super().read_gains()
        out.update(self._upstream)
        return out

    def write_gains(self, values: Mapping[str, float | int]) -> None:
        super().write_gains({n: v for n, v in values.items() if n not in self.upstream_names})
        self._upstream.update({n: float(v) for n, v in values.items() if n in self.upstream_names})

    def verify_gains(self, values: Mapping[str, float | int]) -> dict[str, float | int]:
        back = super().verify_gains(
            {n: v for n, v in values.items() if n not in self.upstream_names}
        )
        back.update({n: self._upstream[n] for n in values if n in self.upstream_names})
        return back

    def stored_value(self, name: str, value: float) -> float | int:
        return float(value) if name in self.upstream_names else super().stored_value(name, value)


def make_drive(net: canopen.Network, profile: Profile, **kwargs: Any) -> Drive:
    """The Drive a profile needs: a :class:`CspDrive` for ``motion = "csp"`` (keyword arguments
    as :class:`~canfftune.drive.Drive`)."""
    if profile.drive.motion == "csp":
        return CspDrive(net, profile, **kwargs)
    return Drive(net, profile, **kwargs)
