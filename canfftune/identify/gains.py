"""Feedforward gains from identified mechanics, unit-correct (METHOD.md), in the drive's units.

The drive adds ``Kaff*DesAcc + KB*DesVel + Kfff*sign(DesVel) + Kc`` to its current command.
Each gain is the torque the term must supply, divided by Kt and expressed in the drive's output
unit, per unit of the drive's input for that term:

    Kaff = J  * c_acc * out / Kt      c_acc: [rad/s²] per unit of DesAcc the drive uses
    KB   = B  * c_vel * out / Kt      c_vel: [rad/s] per unit of DesVel the drive uses
    Kfff = Mf * out / Kt              out: current counts per A (Kdt), or 1 for amperes
    Kc   = Ma * out / Kt

e.g. DesAcc in counts/sample²: c_acc = 2π·Fs²/Kdp, so Kaff = 2π·J·Kdt·Fs²/(Kt·Kdp).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..profile import Scaling

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class Gain:
    name: str
    value: float
    unit: str


@dataclass(frozen=True)
class Gains:
    """The four feedforward gains in the drive's units."""

    kaff: Gain
    kb: Gain
    kfff: Gain
    kc: Gain
    #: how far ahead the drive evaluates DesVel/DesAcc (cancels the current loop's lag), if
    #: the drive has such a parameter
    ff_lead: Gain | None = None

    def _all(self) -> tuple[Gain, ...]:
        g = (self.kaff, self.kb, self.kfff, self.kc)
        return g if self.ff_lead is None else (*g, self.ff_lead)

    def as_dict(self) -> dict[str, Gain]:
        return {g.name: g for g in self._all()}

    def values(self) -> dict[str, float]:
        return {g.name: g.value for g in self._all()}


def acceleration_unit_rad_s2(unit: str, scaling: Scaling) -> float:
    """[rad/s²] per one unit of DesAcc as the drive expresses it."""
    counts_to_rad = TWO_PI / scaling.position_counts_per_rev
    return {
        "counts/sample^2": counts_to_rad * scaling.fs_hz**2,
        "counts/s^2": counts_to_rad,
        "rad/s^2": 1.0,
        "rev/s^2": TWO_PI,
    }[unit]


def velocity_unit_rad_s(unit: str, scaling: Scaling) -> float:
    """[rad/s] per one unit of DesVel as the drive expresses it."""
    counts_to_rad = TWO_PI / scaling.position_counts_per_rev
    return {
        "counts/sample": counts_to_rad * scaling.fs_hz,
        "counts/s": counts_to_rad,
        "rad/s": 1.0,
        "rev/s": TWO_PI,
    }[unit]


def output_per_amp(scaling: Scaling) -> float:
    """Drive output units per ampere of current command."""
    return scaling.current_counts_per_a if scaling.gain_output == "current_counts" else 1.0


def compute_gains(
    j_kgm2: float,
    b_nms_per_rad: float,
    mf_nm: float,
    ma_nm: float,
    scaling: Scaling,
    lead_s: float | None = None,
) -> Gains:
    """Unit-correct feedforward gains for the drive described by ``scaling``; with ``lead_s``
    [s] also the feedforward lead in the drive's ``ff_lead_unit`` (cycles or s)."""
    out_unit = "current counts" if scaling.gain_output == "current_counts" else "A"
    per_nm = output_per_amp(scaling) / scaling.kt_nm_per_a
    c_acc = acceleration_unit_rad_s2(scaling.kaff_input, scaling)
    c_vel = velocity_unit_rad_s(scaling.kb_input, scaling)
    return Gains(
        kaff=Gain("kaff", j_kgm2 * c_acc * per_nm, f"{out_unit} per {scaling.kaff_input}"),
        kb=Gain("kb", b_nms_per_rad * c_vel * per_nm, f"{out_unit} per {scaling.kb_input}"),
        kfff=Gain("kfff", mf_nm * per_nm, out_unit),
        kc=Gain("kc", ma_nm * per_nm, out_unit),
        ff_lead=None
        if lead_s is None
        else Gain(
            "ff_lead",
            lead_s * scaling.fs_hz if scaling.ff_lead_unit == "cycles" else lead_s,
            scaling.ff_lead_unit,
        ),
    )


def paper_gains(
    j_kgm2: float,
    b_nms_per_rad: float,
    mf_nm: float,
    ma_nm: float,
    kt_nm_per_a: float,
    current_counts_per_a: float,
    position_counts_per_rev: float,
    fs_hz: float,
) -> dict[str, float]:
    """The paper's eq. 7, for comparison with its table 3 only: it measures Kaff's angle in
    revolutions and KB's velocity in rad/s, so these are not gains for a drive."""
    k = current_counts_per_a / kt_nm_per_a
    return {
        "kaff": j_kgm2 * k * fs_hz**2 / position_counts_per_rev,
        "kb": b_nms_per_rad * k,
        "kfff": mf_nm * k,
        "kc": ma_nm * k,
    }
