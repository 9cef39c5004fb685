"""``--sim``: the simulated drives of profiles on an in-process, bit-timed simulated CAN bus.

The simulated drive is its own package (``canfftune_sim``, from ``sim/``); it is imported here
only when a simulation is asked for, and it never imports canfftune. Its bus is opened like any
other python-can bus (interface ``canfftune_sim``, the session's channel), and the session's
clock is the clock every wait of the run must use: in virtual time (the default) simulated time
passes only when the tool sleeps on that clock or sends a frame, so a run is faster than real
time; with ``realtime`` the drives and the bus run at wall-clock speed, as real ones do.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import SimulationError
from .clock import Clock
from .network import BusConfig

#: the simulated bus' bit rate when none is given [bit/s]
DEFAULT_BITRATE = 1_000_000


@dataclass(frozen=True)
class SimulatedBus:
    """An open simulation: the bus to connect to, the clock to wait with, and the session
    (``canfftune_sim.session.SimSession``: its drives and ``bus_stats()``)."""

    config: BusConfig
    clock: Clock
    session: Any

    def bus_stats(self) -> dict[str, Any]:
        """Frames, payload bytes, wire time [s], bit rate [bit/s] and load of the bus so far."""
        return dict(self.session.bus_stats())


@contextmanager
def simulated_bus(
    drives: Sequence[tuple[Path, int | None]],
    seed: int | None = None,
    *,
    bitrate: int | None = None,
    realtime: bool = False,
    lockstep: bool = False,
    **session_kwargs: Any,
) -> Iterator[SimulatedBus]:
    """The simulated drive of each ``(profile path, node id)`` (its ``[sim]`` table; node id
    None: the table's) on one new simulated bus at ``bitrate`` [bit/s] (default 1 Mbit/s);
    yields it and closes everything after. ``lockstep``: the SYNC-stepped test accelerator
    instead of free-running drives (tests only). Other keyword arguments go to the session."""
    try:
        from canfftune_sim.session import INTERFACE, SimSession
    except ImportError as err:  # pragma: no cover - installed with the distribution
        raise SimulationError(f"the simulated drive is not installed ({err})") from err
    rate = DEFAULT_BITRATE if bitrate is None else int(bitrate)
    try:
        session = SimSession.from_machine(
            [(path, node_id) for path, node_id in drives],
            seed=seed,
            bitrate=rate,
            mode="realtime" if realtime else "virtual",
            lockstep=lockstep,
            **session_kwargs,
        )
    except (ValueError, OSError) as err:
        where = drives[0][0] if len(drives) == 1 else "the machine's profiles"
        raise SimulationError(f"{where}: [sim]: {err}") from err
    try:
        yield SimulatedBus(BusConfig(INTERFACE, session.channel, rate), session.clock, session)
    finally:
        session.close()
