"""The one exception tree of canfftune.

Every error the tool raises on purpose is a :class:`CanfftuneError`; the command line prints it
as one line and exits with its ``exit_code`` (``--debug`` shows the traceback)::

    CanfftuneError                       exit 1 unless said
     ├─ ProfileError(ValueError)         names the file, the key and the bad value
     ├─ TraceError(ValueError)           a trace file that cannot be read as a trace
     ├─ BackupError(ValueError)          a backup file that cannot be used or does not match
     ├─ BusError                         wraps can.CanError / canopen errors
     │   ├─ BusSetupError                no usable interface or channel given (exit 2)
     │   ├─ DriveTimeout(TimeoutError)   no answer from the node
     │   └─ SdoAbort                     .code and its CiA 301 text (canopen's table)
     ├─ DriveError                       identity mismatch, fault (0x603F), refused state
     │                                   change, node reset, recorder or stream failure
     ├─ IdentificationError              too little excitation, ill-conditioned, implausible
     │   └─ ValidationError              the new gains did not reduce the tracking error
     ├─ SafetyLimitError                 a program or gain outside the profile's limits
     ├─ SimulationError                  the simulated drive cannot be set up or served
     ├─ Interrupted                      Ctrl-C, SIGTERM, SIGHUP (exit 128 + the signal)
     ├─ Declined                         the user said no to the motion: nothing moved
     ├─ TuneFailed                       a run that stopped part-way: the step, the cause, the
     │                                   drive's state and whether the old gains are back
     └─ MachineFailed                    one or more axes of a machine failed

    KeyboardInterrupt
     └─ InterruptSignal                  what the signal handler raises (workflow.interrupts):
                                         not an Exception, so no library swallows it
"""

from __future__ import annotations

import signal
from typing import Any


class CanfftuneError(Exception):
    """Base of every error canfftune raises on purpose."""

    #: process exit code the CLI uses (1 for every error; 128 + the signal for an interrupt)
    exit_code = 1


class ProfileError(CanfftuneError, ValueError):
    """A profile or machine file that cannot be used: bad TOML, missing/unknown key, bad
    value."""

    def __init__(self, path: str, key: str, message: str) -> None:
        self.path = path
        self.key = key
        # "KEY = VALUE: expected ..." when the message starts with the value
        sep = " " if message.startswith("= ") else ": "
        super().__init__(f"{path}: {key}{sep}{message}" if key else f"{path}: {message}")


class TraceError(CanfftuneError, ValueError):
    """A trace file that is missing, unreadable or not in the trace format."""


class BackupError(CanfftuneError, ValueError):
    """A backup file that cannot be read, is not a backup, or does not match the drive."""


class BusError(CanfftuneError):
    """The CAN bus or the CANopen stack failed (wraps can.CanError and canopen errors)."""


class BusSetupError(BusError):
    """No CAN interface given (flag, ``CAN_INTERFACE``, python-can's configuration), or one
    without the channel it needs: a usage error, exit 2."""

    exit_code = 2


class DriveTimeout(BusError, TimeoutError):
    """The node did not answer in time."""


def abort_text(code: int) -> str:
    """The CiA 301 text of an SDO abort code, from canopen's own table."""
    from canopen.sdo.exceptions import SdoAbortedError  # canopen is loaded when a drive aborts

    text = SdoAbortedError.CODES.get(code)
    if not text:
        return "unknown abort code"
    # mid-sentence: "access failed ...", but "CRC error", "SDO toggle bit error" keep their case
    return text[0].lower() + text[1:] if text[1:2].islower() else text


class SdoAbort(BusError):
    """The drive aborted an SDO transfer; ``code`` is the CiA 301 abort code."""

    def __init__(self, code: int, what: str) -> None:
        self.code = code
        self.what = what
        super().__init__(f"SDO abort 0x{code:08X} ({abort_text(code)}) on {what}")


class DriveError(CanfftuneError):
    """The drive is not the one expected, faulted, reset, or refused a state change."""


class IdentificationError(CanfftuneError):
    """The data cannot identify the axis; the message says what to change."""


class ValidationError(IdentificationError):
    """The identified gains did not reduce the tracking error of the validation move."""


class SafetyLimitError(CanfftuneError):
    """A motion or a gain outside the profile's limits; nothing was moved or written."""


class SimulationError(CanfftuneError):
    """The simulated drive is not installed, its ``[sim]`` table is bad, or it cannot serve."""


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
    """Ctrl-C, SIGTERM or SIGHUP arrived (raised by :mod:`canfftune.workflow.interrupts`); a
    KeyboardInterrupt so that no library's ``except Exception`` swallows it."""

    def __init__(self, signum: int = signal.SIGINT) -> None:
        super().__init__(signal_name(signum))
        self.signum = signum


def signum_of(err: BaseException) -> int:
    """The signal behind an interrupt (SIGINT for a plain KeyboardInterrupt)."""
    signum: int = getattr(err, "signum", signal.SIGINT)
    return signum


class Interrupted(CanfftuneError):
    """The user stopped the run (Ctrl-C, SIGTERM, SIGHUP); exit code 128 + the signal."""

    def __init__(self, message: str = "interrupted", signum: int = signal.SIGINT) -> None:
        super().__init__(message)
        self.signum = signum
        self.exit_code = 128 + signum


class Declined(CanfftuneError):
    """The user declined the confirmation before the first motion; nothing moved."""


class TuneFailed(CanfftuneError):
    """A run that stopped part-way: ``step`` it stopped at, ``cause`` (the error, or the
    interrupt), ``left`` (what the drive was left in, as the line says it), ``drive_state``
    (the CiA 402 state read back, "untouched" or "unknown") and ``gains_restored`` (None: no
    gain was changed). The exit code is the cause's (128 + the signal for an interrupt)."""

    def __init__(
        self,
        step: str,
        cause: BaseException,
        left: str,
        drive_state: str | None = None,
        gains_restored: bool | None = None,
    ) -> None:
        self.step, self.cause, self.left = step, cause, left
        self.drive_state = drive_state if drive_state is not None else left
        self.gains_restored = gains_restored
        if isinstance(cause, CanfftuneError):
            self.exit_code = cause.exit_code
        elif isinstance(cause, KeyboardInterrupt):
            self.exit_code = 128 + signum_of(cause)
        if isinstance(cause, KeyboardInterrupt):
            self.what = interrupt_text(signum_of(cause))
        else:
            self.what = str(cause)
        # declining is no failure of the step it was asked in
        failed = "" if isinstance(cause, Declined) else f"{step} failed: "
        super().__init__(f"{failed}{self.what}; drive left {left}")

    def as_json(self) -> dict[str, Any]:
        """The ``error`` object of ``--json``: step, cause, drive state, gains restored."""
        return {
            "step": self.step,
            "cause": self.what,
            "drive_state": self.drive_state,
            "gains_restored": self.gains_restored,
            "exit_code": self.exit_code,
        }


class MachineFailed(CanfftuneError):
    """One or more axes of a machine failed; the message says which, and what became of the
    others. ``exit_code`` is 1, or 128 + the signal after an interrupt."""

    def __init__(self, message: str, exit_code: int) -> None:
        super().__init__(message)
        self.exit_code = exit_code
