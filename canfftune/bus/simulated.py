"""``--sim``: the simulated drives of profiles on a fresh in-process virtual CAN bus.

The simulated drive is its own package (``canfftune_sim``, from ``sim/``); it is imported here
only when a simulation is asked for, and it never imports canfftune.
"""

from __future__ import annotations

import dataclasses
import uuid
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from ..errors import SimulationError
from .network import NOTIFIER_CYCLE_S, BusConfig


def _make(path: Path, node_id: int | None, seed: int | None) -> Any:
    from canfftune_sim.config import load_sim_config
    from canfftune_sim.csp import SimCspDrive

    if node_id is None:
        return SimCspDrive.from_profile(path, seed=seed)
    return SimCspDrive(dataclasses.replace(load_sim_config(path), node_id=node_id), seed=seed)


@contextmanager
def simulated_bus(
    drives: Sequence[tuple[Path, int | None]], seed: int | None = None
) -> Iterator[BusConfig]:
    """The simulated drive of each ``(profile path, node id)`` (its ``[sim]`` table; node id
    None: the table's) on one new virtual bus, CSP-capable so that any profile works; yields the
    bus to connect to and closes everything after. A single drive's fault layer (if its
    ``[sim]`` injects frame faults) wraps the bus."""
    try:
        import can
        import canopen

        import canfftune_sim  # noqa: F401 - installed with the distribution
    except ImportError as err:  # pragma: no cover
        raise SimulationError(f"the simulated drive is not installed ({err})") from err
    channel = f"canfftune-sim-{uuid.uuid4().hex[:12]}"
    sims: list[Any] = []
    for path, node_id in drives:
        try:
            sims.append(_make(path, node_id, seed))
        except (ValueError, OSError) as err:
            raise SimulationError(f"{path}: [sim]: {err}") from err
    bus = can.Bus(interface="virtual", channel=channel)
    net = canopen.Network(sims[0].wrap_bus(bus) if len(sims) == 1 else bus)
    net.NOTIFIER_CYCLE = NOTIFIER_CYCLE_S
    net.connect()
    try:
        for sim in sims:
            sim.attach(net)
        yield BusConfig("virtual", channel, None)
    finally:
        for sim in sims:
            sim.close()
        net.disconnect()
