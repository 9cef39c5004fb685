"""The EMCY policy of a run: which emergency messages stop it and which are warnings.

An EMCY frame carries an error code (CiA 301 / CiA 402) and the drive's error register (0x1001).
CiA 301 has the drive set bit 0 (generic error) of the register for every error, so the register
decides:

- **stop**: any bit outside the warning mask (``[canopen] emcy_warning_mask``, default 0x08,
  the temperature bit) is set, e.g. a following error 0x8611 with register 0x01, a lost
  heartbeat 0x8130 with 0x11, an over-current 0x2310 with 0x03. The run stops at its next
  exchange with the drive (one line naming code, text and register) and is rolled back;
- **warning**: only bits inside the mask are set, or none (a temperature warning 0x4210 with
  register 0x08, a manufacturer notice with 0x00): the run goes on and the summary lists it;
- **error reset** (code 0x00xx): the drive's errors are cleared; noted, nothing else.

A drive that faults stops the run anyway (its statusword says Fault); the EMCY says why.
"""

from __future__ import annotations

import enum
import threading

from canopen.emcy import EmcyError

from .node import DriveNode

#: error-register bits (CiA 301 0x1001)
REGISTER_BITS = (
    (0x01, "generic"),
    (0x02, "current"),
    (0x04, "voltage"),
    (0x08, "temperature"),
    (0x10, "communication"),
    (0x20, "device profile"),
    (0x80, "manufacturer"),
)


#: texts of the codes a drive commonly sends (CiA 301, CiA 402); others get canopen's class text
CODE_TEXTS = {
    0x2310: "continuous over-current",
    0x3210: "DC link over-voltage",
    0x4210: "excess temperature device",
    0x4310: "excess temperature drive",
    0x8110: "CAN overrun",
    0x8130: "life guard or heartbeat error",
    0x8210: "PDO not processed: length error",
    0x8400: "velocity speed controller",
    0x8611: "following error",
    0x8612: "reference limit",
    0x8700: "sync controller",
}


#: what a fault code says about the run's limits (the drive's guards it set, :mod:`.guards`)
LIMIT_HINTS = {
    0x2310: "the current went beyond the drive's limit",
    0x8400: "the speed went beyond the drive's max motor speed (0x6080) or max profile velocity "
    "(0x607F)",
    0x8611: "the following error went beyond the drive's window (0x6065)",
    0x8612: "the position went beyond the drive's software position limits (0x607D)",
}


def fault_text(code: int) -> str:
    """``0x8611 following error: the following error went beyond ...`` (what to check)."""
    hint = LIMIT_HINTS.get(code, "check the drive's error code and the program")
    return f"0x{code:04X} {CODE_TEXTS.get(code, 'fault')}: {hint}"


class EmcyClass(enum.StrEnum):
    """What an EMCY means for the run."""

    STOP = "stop"
    WARNING = "warning"
    RESET = "error reset"


def classify(code: int, register: int, warning_mask: int) -> EmcyClass:
    """The class of an EMCY with ``code`` and error ``register`` (module docstring)."""
    if code & 0xFF00 == 0:
        return EmcyClass.RESET
    if register & ~warning_mask & 0xFF:
        return EmcyClass.STOP
    return EmcyClass.WARNING


def describe(code: int, register: int) -> str:
    """``EMCY 0x8611 (...), error register 0x01 (generic)``."""
    text = CODE_TEXTS.get(code) or EmcyError(code, register, b"", 0.0).get_desc() or "unknown"
    bits = ", ".join(name for bit, name in REGISTER_BITS if register & bit) or "none"
    return f"EMCY 0x{code:04X} ({text}), error register 0x{register:02X} ({bits})"


class EmcyWatch:
    """The EMCYs of one drive during a run, classified (module docstring); an alarm on the
    first that stops it while armed, the warnings for the summary."""

    def __init__(self, node: DriveNode, warning_mask: int) -> None:
        self.node = node
        self.mask = warning_mask
        self._lock = threading.Lock()
        self._armed = False
        self._stop: str | None = None
        self._warnings: list[str] = []
        node.node.emcy.add_callback(self._on_emcy)

    def _on_emcy(self, entry: EmcyError) -> None:
        kind = classify(entry.code, entry.register, self.mask)
        with self._lock:
            if not self._armed:
                return
            text = describe(entry.code, entry.register)
            if kind is EmcyClass.STOP and self._stop is None:
                self._stop = text
            elif kind is EmcyClass.WARNING and text not in self._warnings:
                self._warnings.append(text)

    def arm(self) -> None:
        """From now on EMCYs count; an EMCY that stops raises at the next exchange."""
        with self._lock:
            self._armed, self._stop = True, None
        self.node.add_watch(self)

    def disarm(self) -> None:
        """No more alarms; warnings already seen are kept."""
        with self._lock:
            self._armed = False
        self.node.remove_watch(self)

    def alarm(self) -> str | None:
        """The line that stops the run after an EMCY of class stop."""
        with self._lock:
            if not self._armed or self._stop is None:
                return None
            return f"{self._stop} from node {self.node.node_id}: the EMCY policy stops the run"

    @property
    def warnings(self) -> tuple[str, ...]:
        """The warning EMCYs seen while armed, once each, oldest first."""
        with self._lock:
            return tuple(self._warnings)
