"""Typed object values: the bytes of a numeric CiA 301 object (little-endian), and a value as
the drive stores it. No I/O."""

from __future__ import annotations

import math
import struct

from ..config.objects import ObjectRef
from ..errors import DriveError

_STRUCT = {
    "int8": "<b",
    "int16": "<h",
    "int32": "<i",
    "uint8": "<B",
    "uint16": "<H",
    "uint32": "<I",
    "real32": "<f",
}


def _format(ref: ObjectRef) -> str:
    fmt = _STRUCT.get(ref.type)
    if fmt is None:
        raise DriveError(f"object {ref} is a {ref.type}, not a number")
    return fmt


def encode(ref: ObjectRef, value: float | int) -> bytes:
    """Drive bytes of one numeric object (little-endian, CiA 301)."""
    fmt = _format(ref)
    v: float | int = float(value) if ref.type == "real32" else int(value)
    try:
        return struct.pack(fmt, v)
    except (struct.error, OverflowError) as err:
        raise DriveError(f"value {value!r} does not fit object {ref} ({ref.type})") from err


def decode(ref: ObjectRef, data: bytes) -> float | int:
    """The value of one numeric object from the bytes the drive answered."""
    fmt = _format(ref)
    if len(data) < struct.calcsize(fmt):
        raise DriveError(
            f"object {ref} answered {len(data)} bytes, a {ref.type} needs {struct.calcsize(fmt)}"
        )
    value: float | int = struct.unpack_from(fmt, data)[0]
    return value


def as_stored(ref: ObjectRef, value: float) -> float | int:
    """``value`` as the drive will store it (REAL32 rounding, integer truncation)."""
    return decode(ref, encode(ref, value))


def same_value(a: float | int, b: float | int) -> bool:
    """Equal as stored values (two NaNs are the same stored value)."""
    return a == b or (
        isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b)
    )
