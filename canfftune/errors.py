"""The one exception tree of canfftune.

Every error the tool raises on purpose is a :class:`CanfftuneError`; the CLI prints it as one
line and exits non-zero (``--debug`` shows the traceback)::

    CanfftuneError
     ├─ ProfileError(ValueError)       names the file, the key and the bad value
     ├─ TraceError(ValueError)         a trace file that cannot be read as a trace
     ├─ BusError                       wraps can.CanError / canopen errors
     │   ├─ DriveTimeout(TimeoutError) no answer from the node
     │   └─ SdoAbort                   .code and its CiA 301 text
     ├─ DriveError                     identity mismatch, fault (0x603F), refused state change
     ├─ IdentificationError            too little excitation, ill-conditioned, implausible
     ├─ SafetyLimitError               a program or gain outside the profile's limits
     ├─ BackupError(ValueError)        a backup file that cannot be used or does not match
     └─ Interrupted                    Ctrl-C / SIGTERM / SIGHUP (exit 128 + the signal)

    InterruptSignal(KeyboardInterrupt) what the signal handler raises (canfftune.interrupts)
"""

from __future__ import annotations

import signal


class CanfftuneError(Exception):
    """Base of every error canfftune raises on purpose."""

    #: process exit code the CLI uses (1 for every error; 130 for Ctrl-C)
    exit_code = 1


class ProfileError(CanfftuneError, ValueError):
    """A drive profile that cannot be used: bad TOML, missing/unknown key, bad value."""

    def __init__(self, path: str, key: str, message: str) -> None:
        self.path = path
        self.key = key
        super().__init__(f"{path}: {key}: {message}" if key else f"{path}: {message}")


class TraceError(CanfftuneError, ValueError):
    """A trace file that is missing, unreadable or not in the trace format."""


class BusError(CanfftuneError):
    """The CAN bus or the CANopen stack failed (wraps can.CanError and canopen errors)."""


class DriveTimeout(BusError, TimeoutError):
    """The node did not answer in time."""


# CiA 301 table 22, the abort codes a drive may send.
SDO_ABORT_TEXT: dict[int, str] = {
    0x05030000: "toggle bit not alternated",
    0x05040000: "SDO protocol timed out",
    0x05040001: "client/server command specifier not valid or unknown",
    0x05040002: "invalid block size",
    0x05040003: "invalid sequence number",
    0x05040004: "CRC error",
    0x05040005: "out of memory",
    0x06010000: "unsupported access to an object",
    0x06010001: "attempt to read a write-only object",
    0x06010002: "attempt to write a read-only object",
    0x06020000: "object does not exist in the object dictionary",
    0x06040041: "object cannot be mapped to the PDO",
    0x06040042: "PDO length exceeded",
    0x06040043: "general parameter incompatibility",
    0x06040047: "general internal incompatibility in the device",
    0x06060000: "access failed due to a hardware error",
    0x06070010: "data type does not match, length of service parameter does not match",
    0x06070012: "data type does not match, length of service parameter too high",
    0x06070013: "data type does not match, length of service parameter too low",
    0x06090011: "sub-index does not exist",
    0x06090030: "invalid value for parameter",
    0x06090031: "value of parameter written too high",
    0x06090032: "value of parameter written too low",
    0x06090036: "maximum value is less than minimum value",
    0x060A0023: "resource not available",
    0x08000000: "general error",
    0x08000020: "data cannot be transferred or stored to the application",
    0x08000021: "data cannot be transferred or stored because of local control",
    0x08000022: "data cannot be transferred or stored because of the present device state",
    0x08000023: "object dictionary not present or dynamic generation fails",
    0x08000024: "no data available",
}


class SdoAbort(BusError):
    """The drive aborted an SDO transfer; ``code`` is the CiA 301 abort code."""

    def __init__(self, code: int, what: str) -> None:
        self.code = code
        self.what = what
        text = SDO_ABORT_TEXT.get(code, "unknown abort code")
        super().__init__(f"SDO abort 0x{code:08X} ({text}) on {what}")


class DriveError(CanfftuneError):
    """The drive is not the one expected, faulted, or refused a state change."""


class IdentificationError(CanfftuneError):
    """The data cannot identify the axis; the message says what to change."""


class SafetyLimitError(CanfftuneError):
    """A motion or a gain outside the profile's limits; nothing was moved or written."""


def signal_name(signum: int) -> str:
    """``"SIGINT"`` for 2, and so on."""
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


def interrupt_text(signum: int) -> str:
    """How a stop by ``signum`` reads in the one error line: "interrupted" for Ctrl-C,
    "interrupted (SIGTERM)" for the others."""
    return "interrupted" if signum == signal.SIGINT else f"interrupted ({signal_name(signum)})"


class InterruptSignal(KeyboardInterrupt):
    """Ctrl-C, SIGTERM or SIGHUP arrived (raised by :mod:`canfftune.interrupts`); a
    KeyboardInterrupt so that no library's ``except Exception`` swallows it."""

    def __init__(self, signum: int = signal.SIGINT) -> None:
        super().__init__(signal_name(signum))
        self.signum = signum


def signum_of(err: BaseException) -> int:
    """The signal behind an interrupt (SIGINT for a plain KeyboardInterrupt)."""
    return getattr(err, "signum", signal.SIGINT)


class BackupError(CanfftuneError, ValueError):
    """A backup file that cannot be read, is not a backup, or does not match the drive."""


class Interrupted(CanfftuneError):
    """The user stopped the run (Ctrl-C, SIGTERM, SIGHUP); exit code 128 + the signal."""

    def __init__(self, message: str = "interrupted", signum: int = signal.SIGINT) -> None:
        super().__init__(message)
        self.signum = signum
        self.exit_code = 128 + signum
