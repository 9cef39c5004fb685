"""The object-dictionary entries a profile maps (``[objects]``): their names, types and which
ones each way of moving the axis needs. Only names and addresses here; encoding and the bus
are :mod:`canfftune.drive`."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, get_args

#: a numeric CiA 301 type the tool reads and writes, or a DOMAIN (program table, recording)
ObjectType = Literal["int8", "int16", "int32", "uint8", "uint16", "uint32", "real32", "domain"]
OBJECT_TYPES: tuple[ObjectType, ...] = get_args(ObjectType)
#: the four feedforward gains (the lead, ``ff_lead``, is separate: not every drive has one)
GAIN_NAMES = ("kaff", "kb", "kfff", "kc")
#: the objects a backup holds and a rollback restores
TUNED_NAMES = (*GAIN_NAMES, "ff_lead")

#: how the axis is moved and recorded (``[drive] motion``)
MotionKind = Literal["table", "csp"]
MOTION_KINDS: tuple[MotionKind, ...] = get_args(MotionKind)
#: objects every drive needs
BASE_OBJECTS = ("controlword", "statusword", "modes_of_operation", "error_code")
#: objects each way of moving the axis needs
REQUIRED_OBJECTS: dict[MotionKind, tuple[str, ...]] = {
    "table": BASE_OBJECTS
    + (
        *GAIN_NAMES,
        "program_table",
        "program_control",
        "program_status",
        "recorder_channels",
        "recorder_length",
        "recorder_trigger",
        "recorder_control",
        "recorder_status",
        "recorder_count",
        "recorder_data",
    ),
    "csp": BASE_OBJECTS + ("target_position", "position_actual", "velocity_actual"),
}
#: every other object name the tool knows; any of them may be mapped
OPTIONAL_OBJECTS = (
    "modes_display",
    "position_actual",
    "velocity_actual",
    "store_parameters",
    "ff_lead",
    "program_position",
    # the table path: the program length (a table already in the drive is not sent again),
    # the table offset (a table written in pieces on a lossy bus), the position demand
    # (0x6062: checks that the drive plays the table as sent), the recorder's channel formats
    # ([recorder] packing = "packed")
    "program_length",
    "program_offset",
    "position_demand",
    "recorder_format",
    *GAIN_NAMES,
    # CiA 402 cyclic synchronous position
    "target_position",
    "velocity_offset",
    "torque_offset",
    "torque_actual",
    "rated_torque",
    "current_actual",
    "motor_rated_current",
    "following_error_window",
)

#: recorder channels the tool knows (drive units: position counts, counts/s or counts/sample,
#: current counts; the position error is demand - actual in counts)
RecorderChannel = Literal[
    "position_demand",
    "position_actual",
    "velocity_actual",
    "current_command",
    "current_actual",
    "position_error",
]
RECORDER_CHANNELS: tuple[RecorderChannel, ...] = get_args(RecorderChannel)
#: the channels every table-path recorder has (a recorder may add the position error)
BASIC_CHANNELS: tuple[RecorderChannel, ...] = RECORDER_CHANNELS[:5]
#: the formats a recorder may store a channel in (packed recordings, ``[recorder] formats``)
ChannelKind = Literal["real32", "int32", "int24", "int16"]
CHANNEL_KINDS: tuple[ChannelKind, ...] = get_args(ChannelKind)


@dataclass(frozen=True)
class ObjectRef:
    """One object-dictionary entry the tool touches: index, subindex and CiA 301 type."""

    index: int
    subindex: int
    type: ObjectType

    def __str__(self) -> str:
        return f"0x{self.index:04X}:{self.subindex}"
