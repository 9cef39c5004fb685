"""`canfftune sim`: serve the simulated drive of a profile on a CAN bus until Ctrl-C."""

from __future__ import annotations

from pathlib import Path

import click

from ..bus.network import BusConfig, resolve
from ..errors import SimulationError
from .console import err_console
from .options import bus_options, file_option


@click.command(short_help="Serve the simulated drive of a profile on a CAN bus until Ctrl-C.")
@file_option(
    "--profile",
    "profile_path",
    "Profile whose [sim] table describes the simulated axis.",
    required=True,
)
@bus_options
@click.option("--realtime", is_flag=True, help="Pace programs like the real drive.")
@click.option(
    "--rt-priority",
    type=click.IntRange(1, 99),
    default=None,
    help="Serve under the real-time scheduler (SCHED_RR) at this priority, as a drive of its "
    "own would not wait for a busy host (Linux, needs the permission).",
)
def sim(
    profile_path: Path,
    interface: str | None,
    channel: str | None,
    bitrate: int | None,
    realtime: bool,
    rt_priority: int | None,
) -> None:
    """Serve a simulated drive (e.g. --interface remote --channel 127.0.0.1:54701, or
    --interface socketcan --channel vcan0 on Linux with vcan) until Ctrl-C."""
    import can

    if interface is None or channel is None:  # python-can's config file / CAN_* environment
        conf = resolve(BusConfig(interface, channel, bitrate))
        interface, channel = conf.get("interface"), conf.get("channel")
    if interface is None:  # resolve() names an interface or raises; says so to the type checker
        raise click.UsageError("no CAN interface: pass --interface (e.g. remote)")

    def ready(description: str) -> None:
        """The sim says it is up."""
        err_console.print(
            f"{description} (from {profile_path}); Ctrl-C stops it", highlight=False, markup=False
        )

    from canfftune_sim.serve import serve

    try:
        serve(
            str(profile_path),
            interface,
            channel,
            bitrate=bitrate,
            realtime=realtime,
            on_ready=ready,
            rt_priority=rt_priority,
        )
    except KeyboardInterrupt:
        err_console.print("stopped")
    except (OSError, ValueError, ImportError, can.CanError) as err:
        raise SimulationError(
            f"cannot serve the simulated drive on {interface}:{channel} "
            f"({type(err).__name__}: {err})"
        ) from err
