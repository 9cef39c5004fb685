"""Named one-shot timers in world time: how a node on the World schedules what it does.

A node's ``next_wakeup()`` is the earliest of its timers (and its next loop tick); ``wake()``
runs the ones that are due. Nothing here sleeps or reads a clock: times are ``World.now`` values.
"""

from __future__ import annotations

import math
from collections.abc import Callable

#: two times closer than this [s] are the same instant (ticks are sums of float periods)
EPS_S = 1e-9


class Timers:
    """At most one pending time per name; setting a name again replaces it."""

    def __init__(self) -> None:
        self._due: dict[str, tuple[float, Callable[[], None]]] = {}
        #: the earliest pending time (cached: asked after every event of the World)
        self.first = math.inf

    def set(self, name: str, at_s: float, action: Callable[[], None]) -> None:
        """Run ``action`` when the world reaches ``at_s`` [s]."""
        old = self._due.get(name)
        self._due[name] = (at_s, action)
        if at_s < self.first:
            self.first = at_s
        elif old is not None and old[0] <= self.first:
            self._recompute()

    def cancel(self, name: str) -> None:
        old = self._due.pop(name, None)
        if old is not None and old[0] <= self.first:
            self._recompute()

    def clear(self) -> None:
        self._due.clear()
        self.first = math.inf

    def _recompute(self) -> None:
        self.first = min((t for t, _ in self._due.values()), default=math.inf)

    def __contains__(self, name: str) -> bool:
        return name in self._due

    def at(self, name: str) -> float:
        """When ``name`` is due, ``math.inf`` if it is not set."""
        entry = self._due.get(name)
        return math.inf if entry is None else entry[0]

    def next(self) -> float:
        """The earliest pending time, ``math.inf`` if none."""
        return self.first

    def run_due(self, now_s: float) -> None:
        """Run every timer due at ``now_s`` in time order (also ones an action sets for now)."""
        while self.first <= now_s + EPS_S:
            due = sorted((t, name) for name, (t, _) in self._due.items() if t <= now_s + EPS_S)
            for _, name in due:
                entry = self._due.pop(name, None)
                if entry is not None:
                    self._recompute()
                    entry[1]()
