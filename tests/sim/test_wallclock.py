"""The wall-minus-monotonic offset of the served world's timestamps survives a preemption."""

from __future__ import annotations

import pytest

from canfftune_sim import wallclock
from tests.helpers import PreemptedClocks


def test_a_preemption_between_the_clocks_does_not_reach_the_offset(monkeypatch):
    fake = PreemptedClocks()
    monkeypatch.setattr(wallclock.time, "monotonic", fake.monotonic)
    monkeypatch.setattr(wallclock.time, "time", fake.time)
    assert wallclock.wall_minus_monotonic() == pytest.approx(1000.0, abs=1e-6)
    naive = PreemptedClocks()
    assert naive.time() - naive.monotonic() == pytest.approx(999.995, abs=1e-5)  # the old read
