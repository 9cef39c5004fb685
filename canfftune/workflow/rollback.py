"""Making the drive safe after an error or Ctrl-C: stop, quick stop, disable, restore the
backed-up gains and verify them, and say in one line what the drive was left in.

Each action is tried even if an earlier one failed (a second Ctrl-C is only counted, see
:mod:`.interrupts`); after :data:`~canfftune.workflow.interrupts.ABANDON_AFTER` presses the
rollback stops where it is and says what to run.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from ..drive.cia402 import Cia402State, disabled_text
from ..drive.drive import Drive
from ..drive.gains import GainStore
from ..drive.objects import same_value
from ..errors import DriveTimeout
from . import interrupts


@dataclass(frozen=True)
class Left:
    """What the rollback left: the one-line text, the drive's state as read back after it
    ("untouched" if nothing was written or moved, "unknown" if it could not be read), and
    whether the backed-up gains are back in the drive (None: none were changed)."""

    text: str
    drive_state: str
    gains_restored: bool | None


UNTOUCHED = Left("untouched (nothing was written or moved)", "untouched", None)
_STEPS = ("stop", "disable", "restore the gains")


def short(err: BaseException) -> str:
    """An error of the rollback, short (the cause of the run's failure is said already)."""
    if isinstance(err, DriveTimeout):
        return "no answer from the drive"
    if isinstance(err, KeyboardInterrupt):
        return "interrupted"
    return str(err)


def uninterrupted(rollback: Callable[[], Left]) -> Left:
    """``rollback`` with every signal deferred (a second Ctrl-C must not cut it short); a
    first press that lands before the deferral took hold starts it again (it is safe twice,
    and later presses never raise)."""
    for _ in range(3):
        try:
            with interrupts.deferred(then_raise=False):
                return rollback()
        except KeyboardInterrupt:
            continue
    with interrupts.deferred(then_raise=False):
        return rollback()


def _attempt(action: Callable[[], Any]) -> None:
    try:
        action()
    except BaseException:  # noqa: BLE001 - the rollback goes on
        pass


@dataclass
class Rollback:
    """The rollback of one run: the drive, what stops the motion, where the gains live, the
    backup (None if none was taken) and its file (for the line)."""

    drive: Drive
    stop: Callable[[], None]
    gains: GainStore
    backup: Mapping[str, float | int] | None
    backup_file: str
    #: writes the drive settings the run changed back; returns what failed, as text
    restore_settings: Callable[[], list[str]] | None = None

    def _abandoned(self, at: str) -> Left | None:
        if not interrupts.abandoned():
            return None
        done = ", ".join(_STEPS[: _STEPS.index(at)]) or "nothing"
        return Left(
            f"in an unknown state (rollback stopped before '{at}' after "
            f"{interrupts.presses()} Ctrl-C; done: {done}); check the drive and run "
            f"canfftune restore {self.backup_file}",
            "unknown",
            False,
        )

    def run(self) -> Left:
        """Make the drive safe (module docstring); what it was left in."""
        d = self.drive
        d.unjam()  # an interrupt may have left the SDO answer queue's lock held
        d.accept_reset()  # a node that reset is made safe like any other
        try:
            st: Cia402State | None = d.state()
        except BaseException:  # noqa: BLE001 - keep going: the next action may still work
            st = None
        if st in (None, Cia402State.OPERATION_ENABLED):
            _attempt(d.stop_quickly)  # the drive brakes the axis before it is disabled
        _attempt(self.stop)
        stop = self._abandoned("disable")
        if stop is not None:
            return stop
        text, reached = self._disable()
        if reached is not None and reached.faulted:
            try:
                text = f"{text} ({d.fault_text()})"
            except BaseException:  # noqa: BLE001
                pass
        state = reached.value if reached is not None else "unknown"
        if self.backup is None:
            return Left(text, state, None)
        stop = self._abandoned("restore the gains")
        if stop is not None:
            return stop
        note, restored = self._restore_gains()
        return Left(f"{text}, {note}{self._settings_note()}", state, restored)

    def _settings_note(self) -> str:
        """Write the settings back; "" if they are, else what to run."""
        if self.restore_settings is None:
            return ""
        try:
            failed = self.restore_settings()
        except BaseException as err:  # noqa: BLE001 - the rollback goes on
            failed = [short(err)]
        if not failed:
            return ""
        return f", settings NOT restored ({failed[0]}); run canfftune restore {self.backup_file}"

    def _disable(self) -> tuple[str, Cia402State | None]:
        """Disable: the text, and the state reached (None: unknown)."""
        d = self.drive
        try:
            st = d.disable()
            return disabled_text(st), st
        except BaseException as err:  # noqa: BLE001
            try:
                now = d.state()
                return f"{now.value} (could not disable: {short(err)})", now
            except BaseException:  # noqa: BLE001
                return f"in an unknown state (could not disable: {short(err)})", None

    def _restore_gains(self) -> tuple[str, bool]:
        """Write the backup back, each gain even if another fails, verify, one more round for
        what does not read back; says what happened, and whether they are back."""
        backup = dict(self.backup or {})
        errors: dict[str, BaseException] = {}
        todo = dict(backup)
        back: dict[str, float | int] = {}
        for _ in range(2):
            for n, v in todo.items():
                try:
                    self.gains.write({n: v})
                    errors.pop(n, None)
                except BaseException as err:  # noqa: BLE001
                    errors[n] = err
            try:
                back = self.gains.verify(backup)
            except BaseException as err:  # noqa: BLE001
                return (
                    f"old gains NOT verified ({short(err)}); run canfftune restore "
                    f"{self.backup_file}"
                ), False
            todo = {n: v for n, v in backup.items() if not same_value(back[n], v)}
            if not todo:
                return "old gains restored", True
        n = next(iter(todo))
        why = f": {short(errors[n])}" if n in errors else ""
        return (
            f"old gains NOT restored ({n} reads {back[n]!r}, the backup holds "
            f"{backup[n]!r}{why}); run canfftune restore {self.backup_file}"
        ), False
