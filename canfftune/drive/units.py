"""DriveUnits: every factor between SI and a drive's own units, read from the profile once.

Drive units (position counts, counts/s or counts/sample, current counts, program-table LSBs, the
units the drive's feedforward gains multiply) exist only here and in the profile; the drive,
the motion paths, the gains and the command line convert through one :class:`DriveUnits`.

The gains the drive adds to its current command, ``Kaff*DesAcc + KB*DesVel +
Kfff*sign(DesVel) + Kc`` (docs/method.md), are the SI gains of
:class:`~canfftune.identify.gains.FeedforwardGains` times the drive's unit factors::

    Kaff = Kaff_SI [A per rad/s²] * c_acc * out      c_acc: [rad/s²] per unit of DesAcc
    KB   = KB_SI   [A per rad/s]  * c_vel * out      c_vel: [rad/s] per unit of DesVel
    Kfff = Kfff_SI [A] * out,  Kc = Kc_SI [A] * out  out: current counts per A (Kdt), or 1 for A

e.g. DesAcc in counts/sample²: c_acc = 2π·Fs²/Kdp, so Kaff = 2π·J·Kdt·Fs²/(Kt·Kdp).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..config.profile import FfLeadUnit, GainOutput, KaffInput, KbInput, Profile, VelocityUnit
from ..identify.gains import FeedforwardGains

TWO_PI = 2.0 * math.pi
FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Gain:
    """One gain in the drive's units: its object name, value and unit (for people)."""

    name: str
    value: float
    unit: str


@dataclass(frozen=True)
class Gains:
    """The four feedforward gains in the drive's units, and the lead if the drive has one."""

    kaff: Gain
    kb: Gain
    kfff: Gain
    kc: Gain
    ff_lead: Gain | None = None

    def _all(self) -> tuple[Gain, ...]:
        g = (self.kaff, self.kb, self.kfff, self.kc)
        return g if self.ff_lead is None else (*g, self.ff_lead)

    def as_dict(self) -> dict[str, Gain]:
        """The gains by object name."""
        return {g.name: g for g in self._all()}

    def values(self) -> dict[str, float]:
        """The values by object name."""
        return {g.name: g.value for g in self._all()}


@dataclass(frozen=True)
class DriveUnits:
    """The unit factors of one drive (module docstring): loop rate [Hz], Kt [N·m/A], position
    [counts/rev], current [counts/A], program table [LSB/count], the velocity the recorder
    reports late [s], the units of the recorded velocity and of the gains, and a linear axis'
    travel per motor revolution [mm/rev] (None: rotary)."""

    fs_hz: float
    kt_nm_per_a: float
    position_counts_per_rev: float
    current_counts_per_a: float
    program_lsb_per_count: float
    velocity_delay_s: float
    recorder_velocity_unit: VelocityUnit
    kaff_input: KaffInput
    kb_input: KbInput
    gain_output: GainOutput
    ff_lead_unit: FfLeadUnit
    lead_mm_per_rev: float | None = None

    @classmethod
    def from_profile(cls, profile: Profile) -> DriveUnits:
        """The factors of ``profile``'s ``[scaling]`` and ``[recorder]``."""
        sc = profile.scaling
        return cls(
            fs_hz=sc.fs_hz,
            kt_nm_per_a=sc.kt_nm_per_a,
            position_counts_per_rev=sc.position_counts_per_rev,
            current_counts_per_a=sc.current_counts_per_a,
            program_lsb_per_count=sc.program_lsb_per_count,
            velocity_delay_s=sc.velocity_delay_s,
            recorder_velocity_unit=profile.recorder.velocity_unit,
            kaff_input=sc.kaff_input,
            kb_input=sc.kb_input,
            gain_output=sc.gain_output,
            ff_lead_unit=sc.ff_lead_unit,
            lead_mm_per_rev=sc.lead_mm_per_rev,
        )

    # --- position, velocity, current --------------------------------------------------------
    @property
    def counts_per_rad(self) -> float:
        """Position counts per rad."""
        return self.position_counts_per_rev / TWO_PI

    @property
    def mm_per_rad(self) -> float | None:
        """Travel of a linear axis per rad of the motor [mm/rad] (None: a rotary axis)."""
        return None if self.lead_mm_per_rev is None else self.lead_mm_per_rev / TWO_PI

    @property
    def rad_per_count(self) -> float:
        """rad per position count."""
        return TWO_PI / self.position_counts_per_rev

    def position_counts(self, rad: FloatArray) -> FloatArray:
        """rad -> position counts (not rounded)."""
        return np.asarray(rad * self.counts_per_rad, dtype=np.float64)

    def position_rad(self, counts: FloatArray) -> FloatArray:
        """Position counts -> rad."""
        return np.asarray(counts * self.rad_per_count, dtype=np.float64)

    def recorded_velocity_rad_s(self, raw: FloatArray, rate_hz: float) -> FloatArray:
        """A recorded velocity (counts/s, or counts per sample at ``rate_hz`` [Hz]) -> rad/s."""
        v = raw * self.rad_per_count
        if self.recorder_velocity_unit == "counts/sample":
            v = v * rate_hz
        return np.asarray(v, dtype=np.float64)

    def velocity_rad_s(self, counts_s: float) -> float:
        """A velocity in counts/s -> rad/s."""
        return counts_s * TWO_PI / self.position_counts_per_rev

    @property
    def standstill_rad_s(self) -> float:
        """The speed below which the axis stands still: two counts per cycle [rad/s]."""
        return 2.0 * TWO_PI / self.position_counts_per_rev * self.fs_hz

    def current_a(self, counts: FloatArray) -> FloatArray:
        """Current counts -> A."""
        return np.asarray(counts / self.current_counts_per_a, dtype=np.float64)

    def current_counts(self, a: FloatArray) -> FloatArray:
        """A -> current counts."""
        return np.asarray(a * self.current_counts_per_a, dtype=np.float64)

    def program_lsb(self, rel_rad: FloatArray) -> FloatArray:
        """A position relative to the program's start [rad] -> program-table LSBs (not
        rounded)."""
        return np.asarray(
            rel_rad * self.counts_per_rad * self.program_lsb_per_count, dtype=np.float64
        )

    # --- gains --------------------------------------------------------------------------------
    @property
    def acceleration_unit_rad_s2(self) -> float:
        """[rad/s²] per one unit of DesAcc as the drive's Kaff expects it."""
        return {
            "counts/sample^2": self.rad_per_count * self.fs_hz**2,
            "counts/s^2": self.rad_per_count,
            "rad/s^2": 1.0,
            "rev/s^2": TWO_PI,
        }[self.kaff_input]

    @property
    def velocity_unit_rad_s(self) -> float:
        """[rad/s] per one unit of DesVel as the drive's KB expects it."""
        return {
            "counts/sample": self.rad_per_count * self.fs_hz,
            "counts/s": self.rad_per_count,
            "rad/s": 1.0,
            "rev/s": TWO_PI,
        }[self.kb_input]

    @property
    def output_per_amp(self) -> float:
        """Drive output units of the feedforward sum per A of current command."""
        return self.current_counts_per_a if self.gain_output == "current_counts" else 1.0

    def drive_gains(self, ff: FeedforwardGains) -> Gains:
        """The SI gains in the drive's units (module docstring), with the lead in cycles or s
        if ``ff`` has one."""
        out = self.output_per_amp
        unit = "current counts" if self.gain_output == "current_counts" else "A"
        lead = None
        if ff.lead_s is not None:
            cycles = self.ff_lead_unit == "cycles"
            value = ff.lead_s * self.fs_hz if cycles else ff.lead_s
            lead = Gain("ff_lead", value, self.ff_lead_unit)
        return Gains(
            kaff=Gain(
                "kaff",
                ff.kaff_a_per_rad_s2 * self.acceleration_unit_rad_s2 * out,
                f"{unit} per {self.kaff_input}",
            ),
            kb=Gain(
                "kb",
                ff.kb_a_per_rad_s * self.velocity_unit_rad_s * out,
                f"{unit} per {self.kb_input}",
            ),
            kfff=Gain("kfff", ff.kfff_a * out, unit),
            kc=Gain("kc", ff.kc_a * out, unit),
            ff_lead=lead,
        )

    def feedforward_coefficients_a(self, gains: Mapping[str, float]) -> FloatArray:
        """The current [A] that gains in the drive's units ask for per unit of each basis
        signal: acceleration [rad/s²], velocity [rad/s], sign of velocity, 1."""
        coef = np.array(
            [
                gains["kaff"] / self.acceleration_unit_rad_s2,
                gains["kb"] / self.velocity_unit_rad_s,
                gains["kfff"],
                gains["kc"],
            ]
        )
        return np.asarray(coef / self.output_per_amp, dtype=np.float64)
