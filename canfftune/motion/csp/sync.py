"""The tool's own SYNC for a whole run: one producer, one grid, every move paced on its echoes.

A drive locks its loop clock to the SYNC with a PLL whose bandwidth is a fraction of a hertz.
A periodic SYNC started afresh for every move starts at a new phase; a drive whose lock
survives the short gap between two moves (a few periods without SYNC) then sees a phase step of
up to half a period and pulls it in over seconds, its interpolation segments sliding against
the instants it samples the TPDOs at for the whole move. In the simulated drive (PLL 0.2 Hz) a
probe move followed 19 ms later by the test program gave a 0.93 ms step, still 0.1 ms off 0.8 s
later, and the test program's J, fitted over 100-sample windows, wandered between -2.6 % and
+5 % with it (``j_segments`` refused the run). So the path starts its SYNC once, before the
first move, and keeps it until the run's settings are restored (:meth:`OwnSync.stop`); every
move paces on the SYNC frames coming back from the wire (``receive_own_messages``) exactly as
on another producer's SYNC (:func:`~.stream.stream_external`). An interface that does not loop
the tool's frames back gives no echo to pace on: :func:`start_own_sync` then returns None and
each move starts its own periodic SYNC (:func:`~.stream.stream_wall_clock`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import canopen

from ...bus.clock import Clock, stamp_offset
from ...config.csp import CspConfig
from ...drive.drive import Drive
from ...errors import SafetyLimitError
from .deadline import periodic_sync
from .stream import Subscription, SyncSeen

#: how long to wait for the first echo of the own SYNC before pacing without it [SYNC periods]
ECHO_WAIT_PERIODS = 20
#: how far the external SYNC's measured period may be from ``1 / csp.cycle_hz`` (relative)
EXTERNAL_PERIOD_TOLERANCE = 0.02
#: how long to wait for the first external SYNC frame once the stream starts [s]
EXTERNAL_FIRST_SYNC_S = 0.5


@dataclass
class OwnSync:
    """The run's periodic SYNC (``task``) and what the host saw of it (``seen``)."""

    seen: SyncSeen
    task: Any
    subscription: Subscription

    def stop(self) -> None:
        """Stop sending SYNC and forget the echoes (idempotent)."""
        if self.task is not None:
            self.task.stop()
            self.task = None
        self.subscription.close()


def watch_sync(
    net: canopen.Network, cob_id: int, period_s: float, clock: Clock
) -> tuple[SyncSeen, Subscription]:
    """The SYNC frames on ``cob_id`` (period ``period_s`` [s]) as the host sees them, and the
    subscription that feeds them (close it when done)."""
    seen = SyncSeen(clock, period_s, stamp_offset(clock))
    sub = Subscription(net)
    sub.add(cob_id, seen.on_sync)
    return seen, sub


def start_own_sync(
    net: canopen.Network, cob_id: int, period_s: float, clock: Clock
) -> OwnSync | None:
    """Start the periodic SYNC on ``cob_id`` every ``period_s`` [s] and wait for its first echo
    (:data:`ECHO_WAIT_PERIODS`); None (the SYNC stopped again) if none comes back."""
    seen, sub = watch_sync(net, cob_id, period_s, clock)
    task = periodic_sync(net, cob_id, period_s, clock)
    deadline = clock.now() + ECHO_WAIT_PERIODS * period_s
    while seen.latest()[0] < 0 and clock.now() < deadline:
        clock.sleep_until(clock.now() + period_s / 4)
    own = OwnSync(seen, task, sub)
    if seen.latest()[0] < 0:
        own.stop()
        return None
    return own


def external_sync(drive: Drive) -> Any:
    """The SYNC of another producer the run paces on (``--sync external``: an
    :class:`~canfftune.bus.watch.ExternalSync`), None if the tool produces SYNC itself."""
    return getattr(drive.node.network, "external_sync", None)


def check_external_sync(cfg: CspConfig, ext: Any) -> None:
    """SafetyLimitError unless the stream can pace on the external SYNC ``ext``: same COB-ID as
    ``csp.sync_cob_id``, a period of ``1 / csp.cycle_hz``, and not the lockstep pacing."""
    if ext is None:
        return
    if cfg.pacing == "lockstep":
        raise SafetyLimitError(
            '--sync external cannot pace a lockstep test drive (csp.pacing = "lockstep"): '
            "use the drive's own SYNC"
        )
    if ext.cob_id != cfg.sync_cob_id:
        raise SafetyLimitError(
            f"the external SYNC is on COB-ID 0x{ext.cob_id:03X}, the profile's csp.sync_cob_id "
            f"is 0x{cfg.sync_cob_id:03X}: set sync_cob_id = 0x{ext.cob_id:03X}"
        )
    want = 1.0 / cfg.cycle_hz
    if not ext.period_s or abs(ext.period_s / want - 1.0) > EXTERNAL_PERIOD_TOLERANCE:
        rate = f"{1.0 / ext.period_s:.4g} Hz" if ext.period_s else "an unknown rate (one frame)"
        raise SafetyLimitError(
            f"the external SYNC runs at {rate}, the profile's csp.cycle_hz is {cfg.cycle_hz:g} "
            "Hz: set cycle_hz to the machine's SYNC rate (it must divide scaling.fs_hz)"
        )
