"""Machine files for the tests, and simulated machines whose drives the tests can inspect."""

from __future__ import annotations

import contextlib
import uuid
from collections.abc import Iterator
from pathlib import Path

import can

from canfftune.bus.clock import Clock
from canfftune.bus.network import BusConfig
from canfftune.cli import main
from canfftune.config.machine import Machine
from canfftune_sim.csp import SimCspDrive
from canfftune_sim.session import INTERFACE, SimSession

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
    python-can virtual bus (``channel``, default a new one), by axis name: a bus another
    process' tool could reach (for the command line's ``--interface virtual``)."""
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


@contextlib.contextmanager
def virtual_sims(machine: Machine) -> Iterator[tuple[dict[str, SimCspDrive], BusConfig, Clock]]:
    """The machine's simulated drives on an in-process simulated bus in virtual time (an
    ideal host): by axis name, the bus config (own frames echoed) and the clock to run with."""
    axes = list(machine.axes)
    with SimSession.from_machine(
        [(a.profile_path, a.node_id) for a in axes], timing="ideal"
    ) as session:
        yield (
            dict(zip((a.name for a in axes), session.drives, strict=True)),
            BusConfig(INTERFACE, session.channel, receive_own_messages=True),
            session.clock,
        )
