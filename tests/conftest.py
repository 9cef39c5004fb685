"""Shared test set-up: hypothesis is derandomised (seeded) everywhere; no test leaks a bus."""

from __future__ import annotations

import threading

import pytest
from hypothesis import settings

settings.register_profile("canfftune", derandomize=True, deadline=None)
settings.load_profile("canfftune")


@pytest.fixture(autouse=True)
def no_leaked_threads():
    """A test must not leave python-can notifier or simulator threads running."""
    before = {t.ident for t in threading.enumerate()}
    yield
    leaked = [
        t for t in threading.enumerate() if t.ident not in before and t.is_alive() and not t.daemon
    ]
    assert not leaked, f"threads left running: {[t.name for t in leaked]}"
