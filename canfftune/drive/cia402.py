"""The CiA 402 state machine: the states a statusword reports (an Enum), the controlword
commands, and the walks to Operation Enabled and back to no torque.

:class:`StateMachine` talks to the drive only through two callables (read the statusword,
write the controlword) and waits with a :class:`~canfftune.bus.clock.Clock`.
"""

from __future__ import annotations

import enum
from collections.abc import Callable

from ..bus.clock import MONOTONIC, Clock
from ..errors import DriveError


class Cia402State(enum.Enum):
    """A CiA 402 state; the value is how messages write it."""

    NOT_READY_TO_SWITCH_ON = "NOT READY TO SWITCH ON"
    SWITCH_ON_DISABLED = "SWITCH ON DISABLED"
    READY_TO_SWITCH_ON = "READY TO SWITCH ON"
    SWITCHED_ON = "SWITCHED ON"
    OPERATION_ENABLED = "OPERATION ENABLED"
    QUICK_STOP_ACTIVE = "QUICK STOP ACTIVE"
    FAULT_REACTION_ACTIVE = "FAULT REACTION ACTIVE"
    FAULT = "FAULT"
    UNKNOWN = "UNKNOWN"

    @classmethod
    def from_statusword(cls, statusword: int) -> Cia402State:
        """The state a statusword (0x6041) reports."""
        sw = statusword
        for mask, value, state in _PATTERNS:
            if sw & mask == value:
                return state
        return cls.UNKNOWN

    @property
    def faulted(self) -> bool:
        """Fault or Fault Reaction Active."""
        return self in (Cia402State.FAULT, Cia402State.FAULT_REACTION_ACTIVE)

    @property
    def torque_off(self) -> bool:
        """A state without torque that a disable may end in."""
        return self in OFF_STATES


_PATTERNS = (
    (0x4F, 0x00, Cia402State.NOT_READY_TO_SWITCH_ON),
    (0x4F, 0x40, Cia402State.SWITCH_ON_DISABLED),
    (0x6F, 0x21, Cia402State.READY_TO_SWITCH_ON),
    (0x6F, 0x23, Cia402State.SWITCHED_ON),
    (0x6F, 0x27, Cia402State.OPERATION_ENABLED),
    (0x6F, 0x07, Cia402State.QUICK_STOP_ACTIVE),
    (0x4F, 0x0F, Cia402State.FAULT_REACTION_ACTIVE),
    (0x4F, 0x08, Cia402State.FAULT),
)
#: where a disable may end
OFF_STATES = (Cia402State.READY_TO_SWITCH_ON, Cia402State.SWITCH_ON_DISABLED, Cia402State.FAULT)


def describe(statusword: int) -> str:
    """The state of a statusword for a message (an unknown one with its bits)."""
    state = Cia402State.from_statusword(statusword)
    if state is Cia402State.UNKNOWN:
        return f"UNKNOWN (statusword 0x{statusword:04X})"
    return state.value


class Controlword(enum.IntEnum):
    """The CiA 402 controlword (0x6040) commands the tool sends."""

    SHUTDOWN = 0x06
    SWITCH_ON = 0x07
    ENABLE = 0x0F
    DISABLE_VOLTAGE = 0x00
    QUICK_STOP = 0x02
    FAULT_RESET = 0x80


class StateMachine:
    """Walks a drive through CiA 402: each transition is one controlword, then the statusword
    is polled every ``poll_s`` [s] until it reports a wanted state or ``timeout_s`` [s] passed."""

    def __init__(
        self,
        read_statusword: Callable[[], int],
        write_controlword: Callable[[int], None],
        timeout_s: float = 1.0,
        clock: Clock = MONOTONIC,
        poll_s: float = 0.002,
    ) -> None:
        self.read_statusword = read_statusword
        self.write_controlword = write_controlword
        self.timeout_s = timeout_s
        self.clock = clock
        self.poll_s = poll_s

    def state(self) -> Cia402State:
        """The state the drive reports now."""
        return Cia402State.from_statusword(self.read_statusword())

    def goto(
        self, command: Controlword, want: tuple[Cia402State, ...], timeout_s: float | None = None
    ) -> Cia402State:
        """Send ``command``, wait for one of ``want``; DriveError if the drive refuses."""
        self.write_controlword(int(command))
        deadline = self.clock.now() + (self.timeout_s if timeout_s is None else timeout_s)
        while True:
            sw = self.read_statusword()
            st = Cia402State.from_statusword(sw)
            if st in want:
                return st
            if self.clock.now() > deadline:
                names = " or ".join(s.value for s in want)
                raise DriveError(
                    f"drive stayed in {describe(sw)} after controlword 0x{int(command):04X} "
                    f"(expected {names}): it refused the transition"
                )
            self.clock.sleep_until(self.clock.now() + self.poll_s)

    def enable_from(self, st: Cia402State, timeout_s: float | None = None) -> None:
        """From ``st`` (not a fault) to Operation Enabled: shutdown, switch on, enable."""
        if st is Cia402State.OPERATION_ENABLED:
            return
        if st not in (Cia402State.READY_TO_SWITCH_ON, Cia402State.SWITCHED_ON):
            self.goto(Controlword.SHUTDOWN, (Cia402State.READY_TO_SWITCH_ON,), timeout_s)
        self.goto(
            Controlword.SWITCH_ON,
            (Cia402State.SWITCHED_ON, Cia402State.OPERATION_ENABLED),
            timeout_s,
        )
        self.goto(Controlword.ENABLE, (Cia402State.OPERATION_ENABLED,), timeout_s)

    def disable(
        self, timeout_s: float | None = None, give_up: Callable[[], bool] = lambda: False
    ) -> Cia402State:
        """Remove torque: shutdown to Ready To Switch On; if the drive refuses, disable voltage
        (Switch On Disabled); if it refuses that too, quick stop, then disable voltage from
        Quick Stop Active. Returns the state reached (Quick Stop Active if it refused both
        shutdown and disable voltage). A refusal is re-raised at once when ``give_up()``."""
        refused: list[str] = []

        def attempt(command: Controlword, want: tuple[Cia402State, ...]) -> Cia402State | None:
            try:
                return self.goto(command, want, timeout_s)
            except DriveError as err:
                if give_up():
                    raise
                refused.append(str(err))
                return None

        if self.state() is not Cia402State.QUICK_STOP_ACTIVE:  # CiA 402: no shutdown from there
            st = attempt(Controlword.SHUTDOWN, OFF_STATES) or attempt(
                Controlword.DISABLE_VOLTAGE, OFF_STATES
            )
            if st is not None:
                return st
            quick = attempt(Controlword.QUICK_STOP, (Cia402State.QUICK_STOP_ACTIVE, *OFF_STATES))
            if quick in OFF_STATES:
                return self.state()
        st = attempt(Controlword.DISABLE_VOLTAGE, OFF_STATES)
        if st is not None:
            return st
        if self.state() is Cia402State.QUICK_STOP_ACTIVE:
            return Cia402State.QUICK_STOP_ACTIVE
        raise DriveError(f"the drive refused to disable ({'; '.join(refused)})")


def disabled_text(state: Cia402State) -> str:
    """How a disable's end state reads in the one line (Quick Stop Active: it refused)."""
    if state is Cia402State.QUICK_STOP_ACTIVE:
        return "QUICK STOP ACTIVE (it refused shutdown and disable voltage)"
    return state.value
