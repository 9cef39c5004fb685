"""The tool's own live limits on the CSP stream (:class:`~canfftune.motion.path.Guard`): the
measured current and the following error checked in every TPDO frame as it arrives.

A crossing sets the capture's failure in the network's receive thread; the stream raises it
(SafetyLimitError) before its next setpoint (within one SYNC period) and the path quick-stops
the axis (the drive brakes it on its quick-stop ramp, at most 0.5 s until it stands) and
disables the drive while the SYNC still flows. The drive's own guards (max current, following
error window: set for the run by the workflow) act first where the drive has them; these
checks stop a drive without them. The current check sits :data:`CURRENT_SHARE` above the
limit: a drive that clamps its current at the limit never crosses it (its clipped samples are
marked invalid instead), one that does not is stopped at the first sample beyond it.
"""

from __future__ import annotations

import numpy as np

from ...config.csp import CspConfig
from ...config.profile import Profile
from ...drive.units import DriveUnits
from ...errors import CanfftuneError, DriveError, SafetyLimitError
from ..path import Guard
from .frames import NUMPY_TYPES, offset_of
from .setup import Mapped
from .stream import Check, FieldCheck

#: the live current check fires this far above the current limit
CURRENT_SHARE = 1.05


def field_check(
    cfg: CspConfig,
    profile: Profile,
    mapped: Mapped,
    name: str,
    check: Check,
    error: type[CanfftuneError] = DriveError,
) -> FieldCheck | None:
    """``check`` on the field ``name`` of the first TPDO that carries it, decoded as the
    recording decodes it (:data:`~.frames.NUMPY_TYPES`), failing with ``error``; None if no
    TPDO does."""
    for i, layout in enumerate(mapped.tpdos):
        if name in layout.objects:
            fmt = "<" + np.dtype(NUMPY_TYPES[cfg.ref(profile, name).type]).char
            at = offset_of(cfg, profile, layout.objects, name)
            return FieldCheck(i, at, fmt, check, error)
    return None


def live_checks(
    cfg: CspConfig, profile: Profile, mapped: Mapped, guard: Guard, label: str
) -> list[FieldCheck]:
    """The checks of ``guard`` on the TPDO fields that carry the current and the following
    error (module docstring); none for a limit the TPDOs do not carry."""
    units = DriveUnits.from_profile(profile)
    out: list[FieldCheck] = []
    if guard.current_a is not None:
        top = CURRENT_SHARE * guard.current_a
        if cfg.current_source == "torque_actual" and mapped.rated_torque_nm:
            per_mille_a = mapped.rated_torque_nm / 1000.0 / units.kt_nm_per_a
        else:
            per_mille_a = (mapped.rated_current_a or 0.0) / 1000.0
        if per_mille_a > 0:

            def current(v: float) -> str | None:
                a = abs(v) * per_mille_a
                if a <= top:
                    return None
                return (
                    f"the measured current reached {a:.3g} A during the {label}, above the "
                    f"run's current limit {guard.current_a:g} A ([limits] current_a): stopped"
                )

            field = field_check(cfg, profile, mapped, cfg.current_source, current, SafetyLimitError)
            out += [field] if field is not None else []
    if guard.following_error_rad is not None:

        def error(v: float) -> str | None:
            return guard.following_error_crossed(v / units.counts_per_rad, label)

        field = field_check(cfg, profile, mapped, "following_error_actual", error, SafetyLimitError)
        out += [field] if field is not None else []
    return out
