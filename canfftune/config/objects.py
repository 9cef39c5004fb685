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
    "max_current",
    "following_error_window",
    "following_error_timeout",
    "following_error_actual",
    "position_demand_value",
    "supported_modes",
    "polarity",
    "encoder_increments",
    "encoder_revolutions",
    "gear_motor_revolutions",
    "gear_shaft_revolutions",
    "feed",
    "feed_shaft_revolutions",
    "max_profile_velocity",
    "max_motor_speed",
    "position_limit_min",
    "position_limit_max",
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


def _ref(index: int, subindex: int, type_: ObjectType) -> ObjectRef:
    return ObjectRef(index, subindex, type_)


#: the objects CiA 301 / CiA 402 define, where they define them: a profile of a standard drive
#: (``[drive] motion = "csp"``) names only what differs from these (units in CiA 402's own:
#: torques per mille of 0x6076, currents per mille of 0x6075, positions in the drive's
#: position units)
STANDARD_OBJECTS: dict[str, ObjectRef] = {
    "store_parameters": _ref(0x1010, 3, "uint32"),  # 3: application parameters only
    "error_code": _ref(0x603F, 0, "uint16"),
    "controlword": _ref(0x6040, 0, "uint16"),
    "statusword": _ref(0x6041, 0, "uint16"),
    "modes_of_operation": _ref(0x6060, 0, "int8"),
    "modes_display": _ref(0x6061, 0, "int8"),
    "position_demand_value": _ref(0x6062, 0, "int32"),
    "position_actual": _ref(0x6064, 0, "int32"),
    "following_error_window": _ref(0x6065, 0, "uint32"),
    "following_error_timeout": _ref(0x6066, 0, "uint16"),
    "velocity_actual": _ref(0x606C, 0, "int32"),
    "max_current": _ref(0x6073, 0, "uint16"),
    "motor_rated_current": _ref(0x6075, 0, "uint32"),
    "rated_torque": _ref(0x6076, 0, "uint32"),
    "torque_actual": _ref(0x6077, 0, "int16"),
    "current_actual": _ref(0x6078, 0, "int16"),
    "target_position": _ref(0x607A, 0, "int32"),
    "position_limit_min": _ref(0x607D, 1, "int32"),
    "position_limit_max": _ref(0x607D, 2, "int32"),
    "polarity": _ref(0x607E, 0, "uint8"),
    "max_profile_velocity": _ref(0x607F, 0, "uint32"),
    "max_motor_speed": _ref(0x6080, 0, "uint32"),
    "encoder_increments": _ref(0x608F, 1, "uint32"),
    "encoder_revolutions": _ref(0x608F, 2, "uint32"),
    "gear_motor_revolutions": _ref(0x6091, 1, "uint32"),
    "gear_shaft_revolutions": _ref(0x6091, 2, "uint32"),
    "feed": _ref(0x6092, 1, "uint32"),
    "feed_shaft_revolutions": _ref(0x6092, 2, "uint32"),
    "following_error_actual": _ref(0x60F4, 0, "int32"),
    "velocity_offset": _ref(0x60B1, 0, "int32"),
    "torque_offset": _ref(0x60B2, 0, "int16"),
    "supported_modes": _ref(0x6502, 0, "uint32"),
}
