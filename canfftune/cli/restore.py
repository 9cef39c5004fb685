"""`canfftune restore BACKUP.json`: write a backup's gains back (after the identity check)."""

from __future__ import annotations

import contextlib
import json
from pathlib import Path

import click

from ..bus import BusConfig, network
from ..drive import Drive
from ..errors import CanfftuneError
from ..profile import load_profile
from ..tune import restore_backup
from .console import console
from .options import bus_options, simulated_drive


@click.command()
@click.argument("backup", type=click.Path(dir_okay=False, path_type=Path))
@click.option(
    "--profile",
    "profile_path",
    type=click.Path(dir_okay=False, path_type=Path),
    help="Drive profile (default: the one named in the backup).",
)
@bus_options
@click.option("--sim", is_flag=True, help="Restore into a fresh simulated drive (a check).")
def restore(
    backup: Path,
    profile_path: Path | None,
    interface: str | None,
    channel: str | None,
    bitrate: int | None,
    sim: bool,
) -> None:
    """Write the gains saved in BACKUP back into the drive it was taken from."""
    if sim and (interface or channel or bitrate):
        raise click.UsageError(
            "--sim runs on its own in-process bus: leave out --interface/--channel/--bitrate"
        )
    try:
        doc = json.loads(backup.read_text(encoding="utf-8"))
        if (
            not isinstance(doc, dict)
            or doc.get("canfftune_backup") != 1
            or not isinstance(doc.get("objects"), dict)
        ):
            raise ValueError("not a canfftune backup file")
    except (OSError, ValueError) as err:
        why = err.strerror if isinstance(err, OSError) and err.strerror else err
        raise CanfftuneError(f"{backup}: cannot use this backup ({why})") from err
    named = doc.get("profile")
    if profile_path is None and not isinstance(named, str):
        raise CanfftuneError(f"{backup} names no profile; pass --profile")
    path = profile_path or Path(str(named))
    profile = load_profile(path)
    if profile.drive.node_id != doc.get("node_id"):
        raise CanfftuneError(
            f"{backup} is from node {doc.get('node_id')}, the profile {path} "
            f"addresses node {profile.drive.node_id}"
        )
    with contextlib.ExitStack() as stack:
        cfg = (
            stack.enter_context(simulated_drive(path, None))
            if sim
            else BusConfig(interface, channel, bitrate)
        )
        net = stack.enter_context(network(cfg))
        values = restore_backup(Drive(net, profile), doc)
    console.print(
        "restored and read back: " + ", ".join(f"{k} = {v:.7g}" for k, v in values.items())
    )
