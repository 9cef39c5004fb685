"""How the recorder stores one recording: the channels (in bit order), each channel's format,
and reading the data back (``[recorder]`` of the profile).

A recorder with ``packing = "fixed"`` stores every channel in ``sample_type`` (4 bytes each:
the layout of every drive that says nothing else). A recorder with ``packing = "packed"``
stores each channel in the format the tool chose for it, one channel after the other in bit
order, sample after sample, little-endian, with no padding. The tool chooses each format by the
channel's range and the resolution it needs:

- velocity and currents: an integer format with a binary point (LSB ``2**-f`` of the channel's
  unit) that resolves the channel's range (:data:`RANGE_MARGIN` times the profile's velocity or
  current limit) to 1 part in 2^22 or finer (REAL32 resolves the top of a range to 1 part in
  2^23..2^24); the narrowest such format the recorder offers, else REAL32. Measured on the
  paper axis (bench/tune_e2e.py): currents at 2^-8 current counts (int24 over ±32 768) and
  velocity at 2^-4 counts/s change none of the reported digits, 2^-4 current counts or
  1 count/s do;
- the position error of a move whose peak the tool knows beforehand (``error_counts``, a
  prediction or a bound: the probe's excursion, the validations' predicted peaks,
  :mod:`canfftune.workflow.limits` and :meth:`~canfftune.workflow.validation.Prover.reach_rad`):
  as the currents, over :data:`RANGE_MARGIN` times that peak, so that each move gets the
  resolution its own error needs (the errors without and with feedforward differ by four
  decades): int24 on the shipped profiles. int16 would resolve the range to 1 part in 2^15
  only: the peak with feedforward is printed to 4 digits of a value its range exceeds several
  times. A move whose error is used only for its peak in whole counts, its RMS and its
  settling band (the validation without feedforward, thousands of counts) states the
  resolution it needs in counts instead (``error_lsb_counts``, 1/4 count): int16 with 2
  fraction bits on the shipped profiles. The test program's error stays REAL32: the fit
  differentiates the position rebuilt from it, and at int24 (2^-10 count) the fit's rms
  changed in its 4th digit on the noiseless shipped profiles (bench/tune_e2e.py
  --exact-error);
- positions, and the error without such a peak: REAL32 (its resolution is relative to its
  size).

A sample at either end of an integer format's range may have been clipped: reading it back
raises DriveError (the axis went beyond the profile's limits); :meth:`Layout.clipped` tells
which channels were before decoding (a motion path records a move again whose error left the
range its prediction gave).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from ..config.objects import ChannelKind, RecorderChannel
from ..config.profile import Profile
from ..errors import DriveError
from .units import DriveUnits, FloatArray

#: bytes of each format
SIZES: Mapping[ChannelKind, int] = {"real32": 4, "int32": 4, "int24": 3, "int16": 2}
#: an integer channel's range: this many times the profile's limit
RANGE_MARGIN = 1.25
#: an integer channel resolves its range to 1 part in 2**RESOLUTION_BITS or finer
RESOLUTION_BITS = 22


@dataclass(frozen=True)
class ChannelFormat:
    """One channel's format: the kind and, for an integer kind, its binary point (the LSB is
    ``2**-fraction_bits`` of the channel's unit)."""

    kind: ChannelKind
    fraction_bits: int = 0

    @property
    def size(self) -> int:
        """Bytes per sample."""
        return SIZES[self.kind]

    def code(self, codes: Mapping[ChannelKind, int]) -> int:
        """The value of the channel's format object: the recorder's code of the kind, with the
        binary point in the high byte."""
        return codes[self.kind] | (self.fraction_bits << 8)

    def _codes(self, raw: np.ndarray) -> np.ndarray:
        """The integer codes of an integer format's bytes (shape (samples, size))."""
        if self.kind == "int24":
            b = raw.astype(np.int32)
            codes = b[:, 0] | (b[:, 1] << 8) | (b[:, 2] << 16)
            return np.where(codes >= 1 << 23, codes - (1 << 24), codes)
        dtype = "<i4" if self.kind == "int32" else "<i2"
        return np.ascontiguousarray(raw).view(dtype).ravel().astype(np.int64)

    def _clipped(self, codes: np.ndarray) -> np.ndarray:
        """Indices of the samples at either end of the format's range."""
        top = (1 << (8 * self.size - 1)) - 1
        return np.flatnonzero((codes >= top) | (codes <= -top - 1))

    def clipped(self, raw: np.ndarray) -> bool:
        """Whether a sample of the channel's bytes (shape (samples, size)) sits at either end
        of an integer format (clipped)."""
        return self.kind != "real32" and bool(self._clipped(self._codes(raw)).size)

    def decode(self, raw: np.ndarray, channel: str) -> FloatArray:
        """The channel's values from its bytes (shape (samples, size)); DriveError if a sample
        sits at either end of an integer format (clipped)."""
        if self.kind == "real32":
            return np.ascontiguousarray(raw).view("<f4").ravel().astype(np.float64)
        codes = self._codes(raw)
        clipped = self._clipped(codes)
        if clipped.size:
            lsb = 2.0**-self.fraction_bits
            top = (1 << (8 * self.size - 1)) - 1
            raise DriveError(
                f"the recorder's {channel} reached the end of its {self.kind} range "
                f"(±{top * lsb:.6g}) at sample {int(clipped[0])}: the axis went beyond the "
                "profile's [limits]"
            )
        return codes.astype(np.float64) * 2.0**-self.fraction_bits


REAL32 = ChannelFormat("real32")
INT32 = ChannelFormat("int32")


@dataclass(frozen=True)
class Layout:
    """The channels of one recording in bit order, each with its format."""

    channels: tuple[RecorderChannel, ...]
    formats: tuple[ChannelFormat, ...]

    @property
    def sample_bytes(self) -> int:
        """Bytes per sample."""
        return sum(f.size for f in self.formats)

    def _columns(
        self, data: bytes, count: int
    ) -> list[tuple[RecorderChannel, ChannelFormat, np.ndarray]]:
        """Each channel, its format and its bytes (shape (count, size))."""
        raw = np.frombuffer(data, dtype=np.uint8).reshape(count, self.sample_bytes)
        out, pos = [], 0
        for c, f in zip(self.channels, self.formats, strict=True):
            out.append((c, f, raw[:, pos : pos + f.size]))
            pos += f.size
        return out

    def decode(self, data: bytes, count: int) -> dict[str, FloatArray]:
        """The columns (drive units) of ``count`` samples; DriveError for a clipped sample."""
        return {c: f.decode(raw, c) for c, f, raw in self._columns(data, count)}

    def clipped(self, data: bytes) -> tuple[RecorderChannel, ...]:
        """The channels of which a sample of ``data`` (whole samples) was clipped."""
        count = len(data) // self.sample_bytes if self.sample_bytes else 0
        return tuple(c for c, f, raw in self._columns(data, count) if f.clipped(raw))


def logged_layout(
    profile: Profile, channels: Sequence[RecorderChannel], codes: Mapping[RecorderChannel, int]
) -> Layout:
    """The layout of a recording of ``channels`` from the format codes written to the
    recorder's format objects (``codes``, e.g. read back from a bus log; a channel without a
    code has the format :func:`plan_layout` chooses). DriveError for a code the profile's
    recorder does not have."""
    planned = plan_layout(profile, channels)
    kinds = {code: kind for kind, code in profile.recorder.formats.items()}
    formats = []
    for c, f in zip(planned.channels, planned.formats, strict=True):
        code = codes.get(c)
        if code is None:
            formats.append(f)
            continue
        if code & 0xFF not in kinds:
            known = dict(profile.recorder.formats)
            raise DriveError(f"format code 0x{code:X} of {c}: not one of the recorder's {known}")
        formats.append(ChannelFormat(kinds[code & 0xFF], code >> 8))
    return Layout(planned.channels, tuple(formats))


def channel_range(
    profile: Profile,
    channel: RecorderChannel,
    current_a: float | None = None,
    error_counts: float | None = None,
) -> float | None:
    """The range (±, drive units) an integer format of ``channel`` must hold: the profile's
    velocity limit, or the current the drive may produce (``current_a`` [A], else the
    profile's limit), or the error's peak (``error_counts`` [counts]), times
    :data:`RANGE_MARGIN`; None for positions, and for the error without a peak."""
    if channel == "position_error":
        known = error_counts is not None and math.isfinite(error_counts)
        return RANGE_MARGIN * max(abs(error_counts), 1.0) if known else None  # type: ignore[arg-type]
    units, lim = DriveUnits.from_profile(profile), profile.limits
    if channel == "velocity_actual":
        counts_s = lim.velocity_rad_s * units.counts_per_rad
        per = 1.0 / units.fs_hz if units.recorder_velocity_unit == "counts/sample" else 1.0
        return RANGE_MARGIN * counts_s * per
    if channel in ("current_command", "current_actual"):
        return RANGE_MARGIN * (current_a or lim.current_a) * units.current_counts_per_a
    return None


def integer_format(
    range_: float,
    kinds: Sequence[ChannelKind],
    max_fraction_bits: int,
    lsb: float | None = None,
) -> ChannelFormat | None:
    """The narrowest integer format of ``kinds`` that holds ±``range_`` with a resolution of
    2^-22 of it or finer, or of ``lsb`` (the channel's unit) where that is coarser (module
    docstring); None if none does."""
    need = max(range_ * 2.0**-RESOLUTION_BITS, lsb or 0.0)
    for kind in sorted((k for k in kinds if k != "real32"), key=lambda k: SIZES[k]):
        f = min(max_fraction_bits, 8 * SIZES[kind] - 1 - math.ceil(math.log2(range_)))
        if f >= 0 and 2.0**-f <= need:
            return ChannelFormat(kind, f)
    return None


def plan_layout(
    profile: Profile,
    channels: Sequence[RecorderChannel],
    current_a: float | None = None,
    error_counts: float | None = None,
    error_lsb_counts: float | None = None,
) -> Layout:
    """The layout of a recording of ``channels`` (module docstring), in bit order; currents up
    to ``current_a`` [A] (None: the profile's limit), the position error up to
    ``error_counts`` [counts] (None: not known) at a resolution of ``error_lsb_counts``
    [counts] where that is coarser than 2^-22 of its range (None: relative)."""
    rec = profile.recorder
    order = tuple(sorted(channels, key=lambda c: rec.bits[c]))
    if rec.packing == "fixed":
        fixed = REAL32 if rec.sample_type == "real32" else INT32
        return Layout(order, tuple(fixed for _ in order))
    formats = []
    for c in order:
        r = channel_range(profile, c, current_a, error_counts)
        lsb = error_lsb_counts if c == "position_error" else None
        f = None if r is None else integer_format(r, tuple(rec.formats), rec.max_fraction_bits, lsb)
        formats.append(REAL32 if f is None else f)
    return Layout(order, tuple(formats))
