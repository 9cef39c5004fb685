"""`canfftune scan`: list the nodes on a bus, their identity (0x1018) and which profile fits."""

from __future__ import annotations

import contextlib
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from ..bus.network import BusConfig, network
from ..errors import BusError
from .console import console, err_console

if TYPE_CHECKING:  # rich, python-can and canopen load when the bus is scanned
    from rich.table import Table

    from ..config.profile import Profile
    from ..workflow.scan import NodeInfo
from .options import bus_options, check_sim, file_option


def _hex(v: int | None) -> str | None:
    return None if v is None else f"0x{v:08X}"


@click.command()
@bus_options
@click.option(
    "--profiles",
    "profile_paths",
    multiple=True,
    type=click.Path(exists=True, path_type=Path),
    help="Profile files or folders to match against (repeatable; default: ./profiles "
    "if it exists).",
)
@click.option(
    "--sim",
    is_flag=True,
    help="Scan the simulated drives of --machine on an in-process virtual bus.",
)
@file_option("--machine", "machine_path", "With --sim: the machine file whose axes are simulated.")
@click.option(
    "--wait-s",
    type=click.FloatRange(0.01, 10.0),
    default=0.5,
    show_default=True,
    help="How long to wait for answers [s].",
)
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object on stdout.")
def scan(
    interface: str | None,
    channel: str | None,
    bitrate: int | None,
    profile_paths: tuple[Path, ...],
    sim: bool,
    machine_path: Path | None,
    wait_s: float,
    as_json: bool,
) -> None:
    """List the CANopen nodes on the bus with their identity and the profiles that fit."""
    check_sim(sim, BusConfig(interface, channel, bitrate))
    if sim != (machine_path is not None):
        raise click.UsageError(
            "--sim and --machine go together (the machine file says which drives to simulate)"
        )
    from ..bus.clock import MONOTONIC, Clock
    from ..bus.simulated import simulated_bus
    from ..config.machine import load_machine
    from ..workflow.scan import fitting_profiles, load_profiles, scan_bus

    paths = list(profile_paths) or ([Path("profiles")] if Path("profiles").is_dir() else [])
    profiles, problems = load_profiles(paths)
    for text in problems:
        err_console.print(f"skipped {text}", style="yellow", markup=False, highlight=False)
    with contextlib.ExitStack() as stack:
        cfg: BusConfig = BusConfig(interface, channel, bitrate)
        clock: Clock = MONOTONIC
        if machine_path is not None:
            drives = [(a.profile_path, a.node_id) for a in load_machine(machine_path).axes]
            simulated = stack.enter_context(simulated_bus(drives, bitrate=bitrate))
            cfg, clock = simulated.config, simulated.clock
        net = stack.enter_context(network(cfg))
        nodes = scan_bus(net, wait_s, clock=clock)
    rows = [_row(n, fitting_profiles(n, profiles)) for n in nodes]
    if as_json:
        click.echo(json.dumps({"nodes": rows}))
    if not rows:  # like grep: nothing found is exit 1
        raise BusError(
            f"no node answered on {cfg.describe()} within {wait_s:g} s; check power, wiring "
            "and bit rate, or wait longer (--wait-s)"
        )
    if as_json:
        return
    console.print(_table(nodes, rows))
    for n in nodes:
        if n.warning:
            err_console.print(
                f"warning: node {n.node_id}: {n.warning}",
                style="yellow",
                markup=False,
                highlight=False,
                soft_wrap=True,
            )


def _row(n: NodeInfo, fits: list[Profile]) -> dict[str, Any]:
    """One node as JSON."""
    return {
        "node_id": n.node_id,
        "device_type": _hex(n.device_type),
        "vendor_id": _hex(n.vendor_id),
        "product_code": _hex(n.product_code),
        "revision": _hex(n.revision),
        "serial": _hex(n.serial),
        "device_name": n.device_name,
        "answers": n.answers,
        "warning": n.warning,
        "profiles": [
            {"name": p.drive.name, "path": p.path, "motion": p.drive.motion} for p in fits
        ],
    }


def _table(nodes: list[NodeInfo], rows: list[dict[str, Any]]) -> Table:
    """The nodes as a table (a warning column if any node has one)."""
    from rich.table import Table

    t = Table(title="Nodes on the bus", title_justify="left")
    warned = any(n.warning for n in nodes)
    cols = ("node", "vendor", "product", "revision", "name", "fitting profiles")
    for col in (*cols, "warning") if warned else cols:
        t.add_column(col, justify="right" if col == "node" else "left")
    for n, r in zip(nodes, rows, strict=True):
        t.add_row(
            str(n.node_id),
            *(
                f"0x{v:X}" if v is not None else "?"
                for v in (n.vendor_id, n.product_code, n.revision)
            ),
            n.device_name or "",
            ", ".join(p["name"] for p in r["profiles"]) or "none",
            *((n.warning or "",) if warned else ()),
        )
    return t
