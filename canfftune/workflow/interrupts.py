"""Ctrl-C, SIGTERM and SIGHUP: stop the run once, then let the rollback finish.

The first of these signals raises :class:`~canfftune.errors.InterruptSignal` (a
``KeyboardInterrupt``) where the program is, so the workflow stops and rolls back. Every later
one is only counted: the rollback that makes the drive safe must not be cut short by a second
press (people press Ctrl-C twice). While a :func:`deferred` block runs (the rollback, a restore)
even the first signal waits until the block ends. :func:`presses` says how many signals came;
the rollback gives up after :data:`ABANDON_AFTER` of them and says where it stopped.

Handlers can only be installed in the main thread; elsewhere :func:`handling` does nothing and
the process keeps Python's defaults.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from types import FrameType
from typing import Any

from ..errors import InterruptSignal

#: the signals handled like Ctrl-C
SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
#: presses after which the rollback stops where it is (the first stops the run)
ABANDON_AFTER = 3


class _State:
    """What the handler has seen (one per process). The lock is reentrant: the handler runs in
    the main thread between any two bytecodes, also while that thread holds the lock."""

    def __init__(self) -> None:
        self.lock = threading.RLock()
        self.received: list[int] = []
        self.raised = False
        self.deferred = 0
        self.installed = 0
        self.settled = False


_STATE = _State()


def _handler(signum: int, frame: FrameType | None) -> None:
    with _STATE.lock:
        _STATE.received.append(signum)
        if _STATE.raised or _STATE.deferred or _STATE.settled:
            return
        _STATE.raised = True
    raise InterruptSignal(signum)


def presses() -> int:
    """How many signals arrived since :func:`handling` began."""
    return len(_STATE.received)


def abandoned() -> bool:
    """True once the user pressed Ctrl-C :data:`ABANDON_AFTER` times: stop the rollback."""
    return presses() >= ABANDON_AFTER


@contextmanager
def handling() -> Iterator[None]:
    """Install the handler for :data:`SIGNALS` for the duration (main thread only), restoring
    the previous handlers after."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous: dict[int, Any] = {s: signal.getsignal(s) for s in SIGNALS}
    with _STATE.lock:
        if not _STATE.installed:
            _STATE.received.clear()
            _STATE.raised = False
        _STATE.installed += 1
    for s in SIGNALS:
        signal.signal(s, _handler)
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        with _STATE.lock:
            _STATE.installed -= 1
            if not _STATE.installed:
                _STATE.settled = False


def settle() -> None:
    """The work that could be stopped is over (the run ended, rolled back or not): from here
    until :func:`handling` ends, signals only count, so the report is printed whole."""
    with _STATE.lock:
        _STATE.settled = True


@contextmanager
def deferred(then_raise: bool = True) -> Iterator[None]:
    """Run the block to its end whatever is pressed. A first signal that arrived meanwhile is
    raised when the block ends if ``then_raise`` (else it only counts, as do later ones: the
    caller is stopping anyway and says so)."""
    with _STATE.lock:
        _STATE.deferred += 1
    pending: int | None = None
    try:
        yield
    finally:
        with _STATE.lock:
            _STATE.deferred -= 1
            if _STATE.received and not (_STATE.raised or _STATE.deferred or _STATE.settled):
                _STATE.raised = True
                pending = _STATE.received[0] if then_raise else None
    if pending is not None:
        raise InterruptSignal(pending)
