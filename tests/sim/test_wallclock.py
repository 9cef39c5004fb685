"""The wall-minus-monotonic offset of the served world's timestamps survives a preemption."""

from __future__ import annotations

import itertools

import pytest

from canfftune_sim import wallclock


class _Preempted:
    """Clocks whose thread loses the CPU for 5 ms right after its first read of either clock;
    the wall clock is 1000 s ahead of the monotonic one."""

    def __init__(self) -> None:
        self.t = 10.0
        self.reads = itertools.count()

    def _read(self) -> float:
        self.t += 1e-7
        if next(self.reads) == 1:
            self.t += 5e-3  # the preemption after the first read
        return self.t

    def monotonic(self) -> float:
        return self._read()

    def time(self) -> float:
        return self._read() + 1000.0


def test_a_preemption_between_the_clocks_does_not_reach_the_offset(monkeypatch):
    fake = _Preempted()
    monkeypatch.setattr(wallclock.time, "monotonic", fake.monotonic)
    monkeypatch.setattr(wallclock.time, "time", fake.time)
    assert wallclock.wall_minus_monotonic() == pytest.approx(1000.0, abs=1e-6)
    naive = _Preempted()
    assert naive.time() - naive.monotonic() == pytest.approx(999.995, abs=1e-5)  # the old read
