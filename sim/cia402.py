"""The CiA 402 power drive state machine of the simulated drive (controlword -> state).

Pure: :func:`next_state` maps (state, controlword, previous controlword) to the next state; the
node (``sim/node.py``) applies the effects (enable the axis, stop a program, EMCY).
"""

from __future__ import annotations

import enum

# Statusword bits (CiA 402)
SW_READY = 1 << 0
SW_SWITCHED_ON = 1 << 1
SW_OPERATION_ENABLED = 1 << 2
SW_FAULT = 1 << 3
SW_VOLTAGE_ENABLED = 1 << 4
SW_QUICK_STOP = 1 << 5
SW_SWITCH_ON_DISABLED = 1 << 6
SW_WARNING = 1 << 7
SW_REMOTE = 1 << 9
SW_TARGET_REACHED = 1 << 10
SW_INTERNAL_LIMIT = 1 << 11
#: CSP: the drive follows the target position (bit 12 of the mode-specific bits)
SW_FOLLOWS_TARGET = 1 << 12
SW_FOLLOWING_ERROR = 1 << 13


class State(enum.Enum):
    """CiA 402 power drive states; the value is the statusword's low bits."""

    SWITCH_ON_DISABLED = SW_SWITCH_ON_DISABLED
    READY_TO_SWITCH_ON = SW_QUICK_STOP | SW_READY | SW_VOLTAGE_ENABLED
    SWITCHED_ON = SW_QUICK_STOP | SW_SWITCHED_ON | SW_READY | SW_VOLTAGE_ENABLED
    OPERATION_ENABLED = (
        SW_QUICK_STOP | SW_OPERATION_ENABLED | SW_SWITCHED_ON | SW_READY | SW_VOLTAGE_ENABLED
    )
    QUICK_STOP_ACTIVE = SW_OPERATION_ENABLED | SW_SWITCHED_ON | SW_READY | SW_VOLTAGE_ENABLED
    FAULT = SW_FAULT


_VOLTAGE_ON = (
    State.READY_TO_SWITCH_ON,
    State.SWITCHED_ON,
    State.OPERATION_ENABLED,
    State.QUICK_STOP_ACTIVE,
)


def next_state(state: State, controlword: int, previous: int) -> State:
    """The CiA 402 state after writing ``controlword`` (``previous`` = the last one written).

    Commands (CiA 402 table 43, bits 7, 3, 2, 1, 0): shutdown x110, switch on 0111, enable
    operation 1111, disable voltage xx0x, quick stop x01x, fault reset 0->1 on bit 7.
    Transitions the standard does not allow from ``state`` are ignored, as on a real drive.
    """
    if state is State.FAULT:
        if controlword & 0x80 and not previous & 0x80:
            return State.SWITCH_ON_DISABLED  # 15: fault reset
        return state
    if controlword & 0x80:
        return state  # fault reset outside Fault: no command
    enable_voltage = controlword & 0x02
    quick_stop = not controlword & 0x04  # active low
    switch_on = controlword & 0x01
    enable_operation = controlword & 0x08
    if not enable_voltage:  # disable voltage: 7, 9, 10, 12
        return State.SWITCH_ON_DISABLED if state in _VOLTAGE_ON else state
    if quick_stop:  # 7, 10, 11
        if state in (State.READY_TO_SWITCH_ON, State.SWITCHED_ON):
            return State.SWITCH_ON_DISABLED
        if state is State.OPERATION_ENABLED:
            return State.QUICK_STOP_ACTIVE
        return state
    if not switch_on:  # shutdown: 2, 6, 8
        if state in (State.SWITCH_ON_DISABLED, State.SWITCHED_ON, State.OPERATION_ENABLED):
            return State.READY_TO_SWITCH_ON
        return state
    if not enable_operation:  # switch on / disable operation: 3, 5
        if state in (State.READY_TO_SWITCH_ON, State.OPERATION_ENABLED):
            return State.SWITCHED_ON
        return state
    # enable operation: 4, 3+4, 16
    if state in (State.SWITCHED_ON, State.READY_TO_SWITCH_ON, State.QUICK_STOP_ACTIVE):
        return State.OPERATION_ENABLED
    return state
