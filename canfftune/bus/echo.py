"""The echo of the tool's own frames where the interface does not mark it.

With ``receive_own_messages`` (the CSP path times its frames by their echo) every frame the tool
sends comes back to it; python-can marks such an echo with ``is_rx`` False, and the network's
listeners skip it by that (the meter counted the frame when it was sent, the watch must not take
the tool's own SDO requests or SYNC for another master's, the bus log wrote it already).
python-can-remote 0.3 does not carry the flag over its websocket: its echoes come back as
received frames. On such an interface :class:`EchoMarker`, the first listener of the network,
marks them: each frame the network sent comes back once (the first received frame equal to one
still awaited is its echo), and every frame on the COB-ID of one of the tool's cyclic frames
(SYNC, its heartbeat) is the tool's own.
"""

from __future__ import annotations

import threading
from collections import Counter

import can

#: the interfaces (bus classes' modules) whose echoes come back unmarked
_UNMARKED_ECHOES = ("can_remote",)


def echoes_unmarked(bus: can.BusABC) -> bool:
    """Whether ``bus`` hands the tool's own frames back without ``is_rx`` False."""
    return type(bus).__module__.startswith(_UNMARKED_ECHOES)


def _key(msg: can.Message) -> tuple[int, bool, bytes]:
    return msg.arbitration_id, bool(msg.is_remote_frame), bytes(msg.data)


class EchoMarker(can.Listener):
    """Sets ``is_rx`` False on the echo of a frame the tool sent (module docstring);
    thread-safe."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._awaited: Counter[tuple[int, bool, bytes]] = Counter()
        #: the COB-IDs of the tool's cyclic frames
        self.cyclic: set[int] = set()

    def sent(self, msg: can.Message) -> None:
        """A frame the network sends: its echo is awaited."""
        with self._lock:
            self._awaited[_key(msg)] += 1

    def on_message_received(self, msg: can.Message) -> None:
        """Mark ``msg`` as the tool's own if it is an echo."""
        if not msg.is_rx:
            return
        if msg.arbitration_id in self.cyclic:
            msg.is_rx = False
            return
        key = _key(msg)
        with self._lock:
            if self._awaited[key] > 0:
                self._awaited[key] -= 1
                msg.is_rx = False
