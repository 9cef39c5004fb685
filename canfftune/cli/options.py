"""Options shared by the commands that talk to a drive: python-can's bus flags and --sim."""

from __future__ import annotations

import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import click

from ..bus import BusConfig
from ..errors import CanfftuneError

F = Callable[..., Any]


def bus_options(f: F) -> F:
    """--interface/--channel/--bitrate (python-can's config file and CAN_* env as defaults)."""
    f = click.option(
        "--bitrate",
        type=int,
        default=None,
        help="Bit rate [bit/s] (default: python-can config / CAN_BITRATE).",
    )(f)
    f = click.option(
        "--channel",
        default=None,
        help="python-can channel, e.g. vcan0, can0, 127.0.0.1:54701 for remote "
        "(default: python-can config / CAN_CHANNEL).",
    )(f)
    f = click.option(
        "--interface",
        default=None,
        help="python-can interface, e.g. socketcan, pcan, remote, virtual "
        "(default: python-can config / CAN_INTERFACE).",
    )(f)
    return f


@contextmanager
def simulated_drive(profile_path: Path, seed: int | None) -> Iterator[BusConfig]:
    """The simulated drive of the profile's [sim] table, on a fresh in-process virtual bus."""
    import can
    import canopen

    try:
        from canfftune_sim.csp import SimCspDrive as SimDrive
    except ImportError as err:  # pragma: no cover - installed with the distribution
        raise CanfftuneError(f"the simulated drive is not installed ({err})") from err
    channel = f"canfftune-sim-{uuid.uuid4().hex[:12]}"
    try:
        sim = SimDrive.from_profile(profile_path, seed=seed)
    except (ValueError, OSError) as err:
        raise CanfftuneError(f"{profile_path}: [sim]: {err}") from err
    net = canopen.Network(sim.wrap_bus(can.Bus(interface="virtual", channel=channel)))
    net.NOTIFIER_CYCLE = 0.1  # how long a shutdown waits for the receive thread [s]
    net.connect()
    try:
        sim.attach(net)
        yield BusConfig("virtual", channel, None)
    finally:
        sim.close()
        net.disconnect()


def check_run_options(
    sim: bool, bus: BusConfig, seed: int | None, dry_run: bool, store: bool
) -> None:
    """Usage errors shared by `tune --profile` and `tune --machine`."""
    if sim and (bus.interface or bus.channel or bus.bitrate):
        raise click.UsageError(
            "--sim runs on its own in-process bus: leave out --interface/--channel/--bitrate"
        )
    if seed is not None and not sim:
        raise click.UsageError("--seed sets the simulated drive's noise: it needs --sim")
    if dry_run and store:
        raise click.UsageError("--dry-run moves and writes nothing, so there is nothing to --store")


def ask(text: str) -> bool:
    """Ask the user on stderr; no answer (closed stdin, Ctrl-D) counts as no."""
    try:
        return click.confirm(text, default=False, err=True)
    except click.Abort:
        return False
