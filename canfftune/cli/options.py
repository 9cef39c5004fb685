"""Options shared by the commands that talk to a drive: python-can's bus flags, --sim's usage
rules, and the confirmation prompt."""

from __future__ import annotations

import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import click

from ..bus.network import BusConfig

F = Callable[..., Any]


#: a file given on the command line (a directory is a usage error)
FILE = click.Path(dir_okay=False, path_type=Path)


def file_option(flag: str, dest: str, help: str, required: bool = False) -> Callable[[F], F]:
    """An option naming a file (``--profile``, ``--machine``), into ``dest``."""
    return click.option(flag, dest, type=FILE, required=required, help=help)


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


@dataclass(frozen=True)
class RunFlags:
    """The run flags of ``tune`` (one axis or a machine): simulate (with a noise seed, in real
    time), do not ask, stop before the first motion, store, repeat the test program, print
    JSON, the most refinement iterations (None: as many as pay, up to three), with the dry run
    the probe move only."""

    sim: bool = False
    seed: int | None = None
    realtime: bool = False
    yes: bool = False
    dry_run: bool = False
    store: bool = False
    repeat: int = 1
    as_json: bool = False
    refine: int | None = None
    probe: bool = False


def check_sim(sim: bool, bus: BusConfig) -> None:
    """``--sim`` brings its own bus (``--bitrate`` sets its bit rate): refuse the other bus
    flags with it."""
    if sim and (bus.interface or bus.channel):
        raise click.UsageError(
            "--sim runs on its own in-process bus: leave out --interface/--channel "
            "(--bitrate sets its bit rate)"
        )


def check_run_options(bus: BusConfig, flags: RunFlags) -> None:
    """Usage errors shared by `tune --profile` and `tune --machine`."""
    check_sim(flags.sim, bus)
    if flags.seed is not None and not flags.sim:
        raise click.UsageError("--seed sets the simulated drive's noise: it needs --sim")
    if flags.realtime and not flags.sim:
        raise click.UsageError(
            "--realtime runs the simulated drive at wall-clock speed: it needs --sim"
        )
    if flags.dry_run and flags.store:
        raise click.UsageError("--dry-run moves and writes nothing, so there is nothing to --store")
    if flags.probe and not flags.dry_run:
        raise click.UsageError("--probe runs the probe move only: it needs --dry-run")


def ask(text: str) -> bool:
    """Ask the user on stderr; no answer (closed stdin, Ctrl-D) counts as no."""
    try:
        return click.confirm(text, default=False, err=True)
    except click.Abort:
        return False


def has_terminal() -> bool:
    """Whether stdin is a terminal someone can answer the confirmation on."""
    return sys.stdin is not None and sys.stdin.isatty()


def confirmation(
    flags: RunFlags, confirm: Callable[[str], bool] | None = None
) -> Callable[[str], bool] | None:
    """How a run asks before the first motion: not at all with ``--sim`` or ``--yes`` (nor in a
    ``--dry-run`` without a terminal: nothing moves), else ``confirm`` (default :func:`ask`); a
    usage error when nobody can answer (no terminal), before anything is opened."""
    if flags.sim or flags.yes:
        return None
    if confirm is not None:
        return confirm
    if not has_terminal():
        if flags.dry_run:
            return None
        raise click.UsageError("no terminal to confirm: pass --yes")
    return ask
