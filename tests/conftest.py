"""Shared test set-up: hypothesis is derandomised (seeded) everywhere; no test leaks a bus.

The leak check counts every thread a test started and left running, daemon threads included
(python-can's notifier and the simulated drive's threads are daemon threads, so a network or a
simulated drive left open shows up here), and every python-can virtual channel it left open.
"""

from __future__ import annotations

import threading
import time

import pytest
from can.interfaces import virtual
from hypothesis import settings

settings.register_profile("canfftune", derandomize=True, deadline=None)
settings.load_profile("canfftune")

#: how long a thread that is already shutting down may take to end [s] (a notifier stops
#: within its NOTIFIER_CYCLE, a simulated drive within its chunk)
GRACE_S = 2.0


def _left(before: set[int | None]) -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.ident not in before and t.is_alive()]


@pytest.fixture(autouse=True)
def no_leaked_threads_or_buses():
    """A test must not leave a thread (daemon or not) or a virtual CAN channel behind."""
    before = {t.ident for t in threading.enumerate()}
    channels = set(virtual.channels)
    yield
    deadline = time.monotonic() + GRACE_S
    while _left(before) and time.monotonic() < deadline:
        time.sleep(0.01)
    leaked = _left(before)
    assert not leaked, f"threads left running: {[(t.name, t.daemon) for t in leaked]}"
    opened = sorted(set(virtual.channels) - channels)
    assert not opened, f"virtual CAN channels left open: {opened}"
