"""Machine files for the tests, and simulated machines whose drives the tests can inspect."""

from __future__ import annotations

import contextlib
import dataclasses
import uuid
from collections.abc import Iterator
from pathlib import Path

import can
import canopen

from canfftune.bus.network import BusConfig
from canfftune.cli import main
from canfftune.config.machine import Machine
from canfftune_sim.config import load_sim_config
from canfftune_sim.csp import SimCspDrive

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
    """The machine's simulated drives (or ``only`` those axes) on one virtual bus of their
    own, by axis name; on ``channel`` (default a new one)."""
    channel = channel or f"machine-test-{uuid.uuid4().hex[:10]}"
    net = canopen.Network(can.Bus(interface="virtual", channel=channel))
    net.NOTIFIER_CYCLE = 0.05
    net.connect()
    out: dict[str, SimCspDrive] = {}
    try:
        for a in machine.axes:
            if only is not None and a.name not in only:
                continue
            sim = SimCspDrive(
                dataclasses.replace(load_sim_config(a.profile_path), node_id=a.node_id)
            )
            out[a.name] = sim
            sim.attach(net)
        yield out, BusConfig("virtual", channel)
    finally:
        for sim in out.values():
            sim.close()
        net.disconnect()
