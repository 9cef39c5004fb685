"""From a trace to identified parameters and gains, and the JSON shape both `identify` and
`tune` print (one place for the keys)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from .errors import IdentificationError
from .identify.fit import PARAMETER_NAMES, FitData, FitSettings, Identification, fit_axis
from .identify.gains import Gains, compute_gains
from .profile import Profile, Scaling
from .trace import Trace


@dataclass(frozen=True)
class Outcome:
    """Identification of one trace, with gains when the drive's scaling is known."""

    ident: Identification
    fit: FitData
    gains: Gains | None


def fit_settings(profile: Profile | None, cutoff_hz: float | None = None,
                 current: str | None = None) -> FitSettings:
    """Identification settings from a profile (defaults without one), flags overriding."""
    base = FitSettings()
    if profile is not None:
        ids = profile.identify
        base = FitSettings(cutoff_hz=ids.cutoff_hz, filter_order=ids.filter_order,
                           min_speed_rad_s=ids.min_speed_rad_s, guard_s=ids.guard_s,
                           current=ids.current,
                           current_loop_tau_s=profile.scaling.current_loop_tau_s)
    return FitSettings(
        cutoff_hz=base.cutoff_hz if cutoff_hz is None else cutoff_hz,
        filter_order=base.filter_order, min_speed_rad_s=base.min_speed_rad_s,
        guard_s=base.guard_s, current=base.current if current is None else current,
        current_loop_tau_s=base.current_loop_tau_s, filter_sign=base.filter_sign)


def identify_trace(trace: Trace, kt_nm_per_a: float, settings: FitSettings,
                   scaling: Scaling | None = None) -> Outcome:
    """Fit the trace; gains in the drive's units only if ``scaling`` is given."""
    if len(trace) < 2:
        raise IdentificationError(f"the trace has {len(trace)} rows; record the whole test "
                                  "program")
    ident, data = fit_axis(trace.fs_hz, trace.velocity_rad_s, kt_nm_per_a,
                           current_a=trace.get("current_a"),
                           current_cmd_a=trace.get("current_cmd_a"), settings=settings)
    gains = None
    if scaling is not None:
        gains = compute_gains(ident.j_kgm2.value, ident.b_nms_per_rad.value, ident.mf_nm.value,
                              ident.ma_nm.value, scaling)
    return Outcome(ident, data, gains)


def outcome_json(out: Outcome) -> dict[str, Any]:
    """The JSON object of `identify --json` (and the common keys of `tune --json`)."""
    ident = out.ident
    return {
        "parameters": ident.values(),
        "stderr": ident.stderrs(),
        "ci95": {k: list(e.ci95) for k, e in zip(PARAMETER_NAMES, ident.estimates, strict=True)},
        "gains": {} if out.gains is None else {
            name: {"value": g.value, "unit": g.unit} for name, g in out.gains.as_dict().items()},
        "fit": {
            "r2": ident.r2,
            "rms_nm": ident.rms_nm,
            "cond": ident.cond,
            "samples": ident.samples_used,
            "samples_excluded": ident.samples_excluded,
            "current": ident.current,
            "cutoff_hz": ident.cutoff_hz,
            "fs_hz": ident.fs_hz,
        },
    }
