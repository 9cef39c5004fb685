"""`canfftune restore BACKUP.json`: write a backup's gains back (after the identity check), and
the settings the run changed for its duration (heartbeat supervision), if the backup has any."""

from __future__ import annotations

import contextlib
from pathlib import Path

import click

from ..bus.network import BusConfig, network
from ..errors import BackupError
from .console import console
from .options import FILE, bus_options, check_sim, file_option


@click.command()
@click.argument("backup", type=FILE)
@file_option(
    "--profile",
    "profile_path",
    "Drive profile: the backup's objects are checked against it (a backup of format 2 "
    "needs none; format 1 needs one, default the one it names).",
)
@bus_options
@click.option(
    "--sim",
    is_flag=True,
    help="Restore into a fresh simulated drive (a check; its [sim] table comes from --profile "
    "or the profile the backup names).",
)
def restore(
    backup: Path,
    profile_path: Path | None,
    interface: str | None,
    channel: str | None,
    bitrate: int | None,
    sim: bool,
) -> None:
    """Write the gains saved in BACKUP back into the drive it was taken from."""
    from ..bus.clock import MONOTONIC, Clock
    from ..bus.simulated import simulated_bus
    from ..config.profile import load_profile
    from ..drive.node import DriveNode
    from ..workflow.backup import check_against, read_backup, restore_backup

    check_sim(sim, BusConfig(interface, channel, bitrate))
    b = read_backup(backup)
    if profile_path is None and b.version == 1:
        if b.profile is None:
            raise BackupError(f"{backup} names no profile; pass --profile")
        profile_path = Path(b.profile)
    if profile_path is not None:
        check_against(b, load_profile(profile_path))
    sim_profile = profile_path or (Path(b.profile) if b.profile else None)
    if sim and sim_profile is None:
        raise click.UsageError("--sim needs --profile (its [sim] table describes the drive)")
    with contextlib.ExitStack() as stack:
        cfg: BusConfig = BusConfig(interface, channel, bitrate)
        clock: Clock = MONOTONIC
        if sim and sim_profile is not None:
            simulated = stack.enter_context(simulated_bus([(sim_profile, None)], bitrate=bitrate))
            cfg, clock = simulated.config, simulated.clock
        net = stack.enter_context(network(cfg))
        values = restore_backup(DriveNode(net, b.node_id, clock=clock), b)
    console.print(
        "restored and read back: " + ", ".join(f"{k} = {v:.7g}" for k, v in values.items()),
        markup=False,
    )
    if b.run_settings:  # what a run sets for its duration (a run that was killed left them)
        console.print(
            "run settings written back: "
            + ", ".join(f"{o.name} ({o.ref}) = {o.value}" for o in b.run_settings),
            markup=False,
        )
