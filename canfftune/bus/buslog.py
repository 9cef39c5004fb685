"""The bus log for support: every frame the tool received and every frame it sent, written with
python-can's writers (``can.Logger`` picks the format by the suffix: ``.blf`` Vector BLF,
``.asc`` Vector ASCII, ``.log`` SocketCAN candump; ``.gz`` after it compresses).

Received frames keep the timestamps the CAN interface gave them; a frame the tool sends is
written as it is handed to the interface (so that in the file it comes before every frame that
answers it), stamped with ``stamp()`` (the time base of the interface's timestamps:
:func:`time.time` for real interfaces, the simulation's clock for the simulated bus) and marked
as transmitted; a frame the adapter then fails to send is sent again by the SDO policy and
appears twice. The tool's own heartbeat is sent by the adapter's
cyclic task (the kernel on SocketCAN), so the tool never sees those frames and they are not in
the log; the log's owner notes their COB-ID and period instead (the run's report). Where the
interface echoes the tool's own frames (``receive_own_messages``, for the CSP path) an echo is
not written again, except for the COB-IDs in :attr:`BusLog.echoed` (the cyclic frames of the
adapter, e.g. the CSP stream's SYNC, which are logged only by their echo, at their wire time).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path

import can

from ..errors import BusError

#: the formats a bus log may have (suffix, with an optional ``.gz``); all can be read back
LOG_SUFFIXES = (".blf", ".asc", ".log")
#: the bus log's name in a run folder
DEFAULT_LOG_NAME = "bus.blf"


def check_log_name(path: Path) -> None:
    """ValueError naming the suffixes if ``path`` is not a bus log python-can can write and
    read back."""
    suffixes = [s.lower() for s in path.suffixes]
    if suffixes[-1:] == [".gz"]:
        suffixes = suffixes[:-1]
    if not suffixes or suffixes[-1] not in LOG_SUFFIXES:
        raise ValueError(
            f"{path}: a bus log ends in {', '.join(LOG_SUFFIXES)} (optionally .gz), "
            f"not {path.suffix or 'nothing'}"
        )


class BusLog(can.Listener):
    """A log file of every frame (module docstring); thread-safe (the notifier writes what is
    received, the tool's threads what they send). It writes, it does not count: the network's
    meter (:mod:`.meter`) is the one count of the tool's frames."""

    def __init__(self, path: Path, stamp: Callable[[], float] = time.time) -> None:
        check_log_name(path)
        self.path = path
        self.stamp = stamp
        #: the COB-IDs whose echo is logged (module docstring)
        self.echoed: set[int] = set()
        #: why the log stopped early (None: it did not)
        self.error: str | None = None
        self._lock = threading.Lock()
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            self._writer: can.Listener | None = can.Logger(str(path))
        except (OSError, ValueError) as err:
            raise BusError(f"cannot write the bus log {path} ({err})") from err

    def on_message_received(self, msg: can.Message) -> None:
        """A received frame (notifier thread)."""
        if not msg.is_rx and msg.arbitration_id not in self.echoed:
            return  # the echo of a frame already logged by :meth:`sent`
        self._write(_copy(msg, msg.timestamp, msg.is_rx))

    def sent(self, msg: can.Message) -> None:
        """A frame the tool sends (module docstring)."""
        self._write(_copy(msg, self.stamp(), False))

    def _write(self, msg: can.Message) -> None:
        with self._lock:
            if self._writer is None:
                return
            try:
                self._writer.on_message_received(msg)
            except Exception as err:  # noqa: BLE001 - a log must never stop the run
                self.error = f"{type(err).__name__}: {err}"
                writer, self._writer = self._writer, None
                writer.stop()

    def stop(self) -> None:
        """Flush and close the file (idempotent)."""
        with self._lock:
            writer, self._writer = self._writer, None
        if writer is not None:
            writer.stop()


def _copy(msg: can.Message, timestamp: float, is_rx: bool) -> can.Message:
    """The frame as the log writes it: no channel (the writers number channels, an interface's
    channel name is no number), the direction."""
    return can.Message(
        timestamp=timestamp,
        arbitration_id=msg.arbitration_id,
        is_extended_id=msg.is_extended_id,
        is_remote_frame=msg.is_remote_frame,
        is_error_frame=msg.is_error_frame,
        dlc=msg.dlc,
        data=bytes(msg.data),
        is_rx=is_rx,
    )
