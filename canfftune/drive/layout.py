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
- positions and the position error: REAL32. The error needs a resolution relative to its own
  size, which differs by four decades between the runs without and with feedforward.

A sample at either end of an integer format's range may have been clipped: reading it back
raises DriveError (the axis went beyond the profile's limits).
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

    def decode(self, raw: np.ndarray, channel: str) -> FloatArray:
        """The channel's values from its bytes (shape (samples, size)); DriveError if a sample
        sits at either end of an integer format (clipped)."""
        if self.kind == "real32":
            return np.ascontiguousarray(raw).view("<f4").ravel().astype(np.float64)
        if self.kind == "int24":
            b = raw.astype(np.int32)
            codes = b[:, 0] | (b[:, 1] << 8) | (b[:, 2] << 16)
            codes = np.where(codes >= 1 << 23, codes - (1 << 24), codes)
        else:
            dtype = "<i4" if self.kind == "int32" else "<i2"
            codes = np.ascontiguousarray(raw).view(dtype).ravel().astype(np.int64)
        top = (1 << (8 * self.size - 1)) - 1
        clipped = np.flatnonzero((codes >= top) | (codes <= -top - 1))
        if clipped.size:
            lsb = 2.0**-self.fraction_bits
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

    def decode(self, data: bytes, count: int) -> dict[str, FloatArray]:
        """The columns (drive units) of ``count`` samples; DriveError for a clipped sample."""
        raw = np.frombuffer(data, dtype=np.uint8).reshape(count, self.sample_bytes)
        out: dict[str, FloatArray] = {}
        pos = 0
        for c, f in zip(self.channels, self.formats, strict=True):
            out[c] = f.decode(raw[:, pos : pos + f.size], c)
            pos += f.size
        return out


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
    profile: Profile, channel: RecorderChannel, current_a: float | None = None
) -> float | None:
    """The range (±, drive units) an integer format of ``channel`` must hold: the profile's
    velocity limit, or the current the drive may produce (``current_a`` [A], else the
    profile's limit), times :data:`RANGE_MARGIN`; None for positions and the error."""
    units, lim = DriveUnits.from_profile(profile), profile.limits
    if channel == "velocity_actual":
        counts_s = lim.velocity_rad_s * units.counts_per_rad
        per = 1.0 / units.fs_hz if units.recorder_velocity_unit == "counts/sample" else 1.0
        return RANGE_MARGIN * counts_s * per
    if channel in ("current_command", "current_actual"):
        return RANGE_MARGIN * (current_a or lim.current_a) * units.current_counts_per_a
    return None


def integer_format(
    range_: float, kinds: Sequence[ChannelKind], max_fraction_bits: int
) -> ChannelFormat | None:
    """The narrowest integer format of ``kinds`` that holds ±``range_`` with a resolution of
    2^-22 of it or finer (module docstring); None if none does."""
    need = range_ * 2.0**-RESOLUTION_BITS
    for kind in sorted((k for k in kinds if k != "real32"), key=lambda k: SIZES[k]):
        f = min(max_fraction_bits, 8 * SIZES[kind] - 1 - math.ceil(math.log2(range_)))
        if f >= 0 and 2.0**-f <= need:
            return ChannelFormat(kind, f)
    return None


def plan_layout(
    profile: Profile, channels: Sequence[RecorderChannel], current_a: float | None = None
) -> Layout:
    """The layout of a recording of ``channels`` (module docstring), in bit order; currents up
    to ``current_a`` [A] (None: the profile's limit)."""
    rec = profile.recorder
    order = tuple(sorted(channels, key=lambda c: rec.bits[c]))
    if rec.packing == "fixed":
        fixed = REAL32 if rec.sample_type == "real32" else INT32
        return Layout(order, tuple(fixed for _ in order))
    formats = []
    for c in order:
        r = channel_range(profile, c, current_a)
        f = None if r is None else integer_format(r, tuple(rec.formats), rec.max_fraction_bits)
        formats.append(REAL32 if f is None else f)
    return Layout(order, tuple(formats))
