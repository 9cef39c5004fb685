"""Machine files for the tests, and simulated machines whose drives the tests can inspect."""

from __future__ import annotations

import contextlib
import uuid
from collections.abc import Iterator
from pathlib import Path

import can

from canfftune.bus.network import BusConfig
from canfftune.cli import main
from canfftune.config.machine import Machine
from canfftune_sim.csp import SimCspDrive
from canfftune_sim.session import SimSession

PROFILES = Path("profiles").resolve()


#: the real command line (``tune --machine``, ``scan``)
cli = main


def axis(name: str, profile: str, node_id: int, extra: str = "") -> str:
    return (
        f'[[axis]]\nname = "{name}"\nprofile = "{PROFILES / profile}"\nnode_id = {node_id}\n'
        f"{extra}\n"
    )


@contextlib.contextmanager
def sims(
    machine: Machine, channel: str | None = None, only: tuple[str, ...] | None = None
) -> Iterator[tuple[dict[str, SimCspDrive], BusConfig]]:
    """The machine's simulated drives (or ``only`` those axes), running in real time behind a
    python-can virtual bus (``channel``, default a new one), by axis name."""
    channel = channel or f"machine-test-{uuid.uuid4().hex[:10]}"
    axes = [a for a in machine.axes if only is None or a.name in only]
    bus = can.Bus(interface="virtual", channel=channel)
    try:
        with SimSession.from_machine(
            [(a.profile_path, a.node_id) for a in axes], mode="realtime", timing="ideal"
        ) as session:
            session.world.gateway(bus)
            yield (
                dict(zip((a.name for a in axes), session.drives, strict=True)),
                BusConfig("virtual", channel),
            )
    finally:
        bus.shutdown()
