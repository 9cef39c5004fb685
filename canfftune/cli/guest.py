"""The options of ``tune`` about the tool on the bus: its node id, ``--sync``, the store group,
the bus log; and opening the network as a guest (:mod:`canfftune.workflow.guest`)."""

from __future__ import annotations

import contextlib
import dataclasses
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import click

from ..bus.network import BusConfig
from ..config.canopen import SYNC_MODES, CanopenSettings, SyncMode, store_subindex

if TYPE_CHECKING:  # python-can and the workflow load when the run opens its bus
    from ..bus.clock import Clock
    from ..bus.guest import GuestNetwork
    from ..config.profile import Profile
    from ..workflow.guest import GuestSession
    from .options import RunFlags

F = Callable[..., Any]
#: the option names this module adds (popped before the run flags are read)
GUEST_KEYS = ("tool_node_id", "sync", "store_group", "bus_log", "no_bus_log")


@dataclass(frozen=True)
class GuestFlags:
    """``--tool-node-id`` (None: the profile's), ``--sync``, ``--store-group`` as a 0x1010
    subindex (None: the profile's), ``--bus-log`` (None: ``bus.blf`` in the run folder),
    ``--no-bus-log``."""

    tool_node_id: int | None = None
    sync: SyncMode = "own"
    store_subindex: int | None = None
    bus_log: Path | None = None
    no_bus_log: bool = False

    @classmethod
    def pop_from(cls, run: dict[str, Any]) -> GuestFlags:
        """Take this module's options out of the command's keyword arguments."""
        raw = {k: run.pop(k) for k in GUEST_KEYS if k in run}
        group = raw.pop("store_group", None)
        sub = None if group is None else store_subindex(group)
        if group is not None and sub is None:
            raise click.UsageError(
                f"--store-group {group!r}: expected application, communication, all or a "
                "manufacturer-specific 0x1010 subindex 4..127"
            )
        if raw.get("bus_log") is not None and raw.get("no_bus_log"):
            raise click.UsageError("give --bus-log FILE or --no-bus-log, not both")
        if raw.get("bus_log") is not None:
            from ..bus.buslog import check_log_name

            try:
                check_log_name(raw["bus_log"])
            except ValueError as err:
                raise click.UsageError(f"--bus-log {err}") from None
        flags = cls(**{k: v for k, v in raw.items() if v is not None})
        return dataclasses.replace(flags, store_subindex=sub)

    def settings(self, profile: Profile) -> CanopenSettings:
        """The profile's ``[canopen]`` with the flags applied."""
        cfg = profile.canopen
        if self.tool_node_id is not None:
            cfg = dataclasses.replace(cfg, tool_node_id=self.tool_node_id)
        return cfg

    def log_path(self, run_dir: Path) -> Path | None:
        """Where the bus log goes (None: no log)."""
        from ..bus.buslog import DEFAULT_LOG_NAME

        if self.no_bus_log:
            return None
        return self.bus_log if self.bus_log is not None else run_dir / DEFAULT_LOG_NAME


def guest_options(f: F) -> F:
    """--tool-node-id, --sync, --store-group, --bus-log, --no-bus-log."""
    options: list[Callable[[F], F]] = [
        click.option(
            "--tool-node-id",
            type=click.IntRange(1, 127),
            default=None,
            help="Node id of the tool's heartbeat (default: the profile's [canopen] "
            "tool_node_id, 127).",
        ),
        click.option(
            "--sync",
            type=click.Choice(SYNC_MODES),
            default="own",
            show_default=True,
            help="CSP: produce the SYNC (own) or pace on the SYNC another producer sends "
            "(external).",
        ),
        click.option(
            "--store-group",
            default=None,
            help="What --store saves (0x1010): application (default), communication, all, or "
            "a manufacturer subindex 4..127.",
        ),
        click.option(
            "--bus-log",
            type=click.Path(dir_okay=False, path_type=Path),
            default=None,
            help="Write every frame of the run here (.blf, .asc or .log; default bus.blf in "
            "the run folder).",
        ),
        click.option("--no-bus-log", is_flag=True, help="Write no bus log."),
    ]
    for opt in reversed(options):
        f = opt(f)
    return f


def check_sync(flags: GuestFlags, profiles: Sequence[Profile]) -> None:
    """``--sync external`` is for CSP profiles (the program table uses no SYNC)."""
    if flags.sync == "external" and not any(p.drive.motion == "csp" for p in profiles):
        raise click.UsageError(
            "--sync external paces a CSP stream on another producer's SYNC: it needs a profile "
            'with [drive] motion = "csp"'
        )


@contextlib.contextmanager
def open_guest(
    cfg: BusConfig,
    drives: Sequence[tuple[Profile, int]],
    flags: GuestFlags,
    clock: Clock,
    log_path: Path | None,
    simulated: bool,
) -> Iterator[tuple[GuestNetwork, GuestSession]]:
    """The network for the ``(profile, node id)`` drives as a guest, and its session (not yet
    opened: :meth:`GuestSession.open`); the settings are the first profile's ``[canopen]``; sent
    frames are stamped on ``clock`` on a simulated bus (its time base), else with
    :func:`time.time` (the interfaces')."""
    from ..bus.guest import cyclic_task_ends_with_process, guest_network
    from ..workflow.guest import GuestPolicy, GuestSession

    profiles = [p for p, _ in drives]
    check_sync(flags, profiles)
    settings = flags.settings(profiles[0])
    csp = any(p.drive.motion == "csp" for p in profiles)
    sync_ids = {_sync_id(p) for p in profiles}
    stamp = clock.now if simulated else time.time
    nodes = [n for _, n in drives]
    with guest_network(cfg, nodes, settings.tool_node_id, log_path, stamp, sync_ids, clock) as net:
        thread_timed = net.bus is not None and not cyclic_task_ends_with_process(net.bus)
        settings = settings.resolved(cfg.resolved_bitrate(), thread_timed)
        policy = GuestPolicy(settings, flags.sync, sends_sync_and_nmt=csp)
        yield net, GuestSession(net, policy, clock)


@contextlib.contextmanager
def open_run_bus(
    bus: BusConfig,
    run: RunFlags,
    drives: Sequence[tuple[Profile, Path, int | None]],
    flags: GuestFlags,
    log_path: Path | None,
) -> Iterator[tuple[GuestNetwork, GuestSession, Clock, int | None]]:
    """The bus a tune works on, as a guest (:func:`open_guest`): ``bus``, or with ``--sim``
    the in-process simulated one with a drive for each ``(profile, its file, node id or None:
    the profile's)``, in virtual time unless ``--realtime``. The tool's own frames are echoed
    where a CSP axis times its frames by them. Yields the network, its session, the clock every
    wait uses and the bit rate [bit/s] (None: the interface's own, unknown)."""
    from ..bus.clock import MONOTONIC

    with contextlib.ExitStack() as stack:
        cfg, clock = bus, cast("Clock", MONOTONIC)
        if run.sim:
            from ..bus.simulated import simulated_bus

            sims = [(path, node) for _, path, node in drives]
            sim = stack.enter_context(
                simulated_bus(sims, run.seed, bitrate=bus.bitrate, realtime=run.realtime)
            )
            cfg, clock = sim.config, sim.clock
        own = any(p.drive.motion == "csp" for p, _, _ in drives)
        cfg = dataclasses.replace(cfg, receive_own_messages=own)
        axes = [(p, p.drive.node_id if n is None else n) for p, _, n in drives]
        net, session = stack.enter_context(open_guest(cfg, axes, flags, clock, log_path, run.sim))
        yield net, session, clock, cfg.resolved_bitrate()


def _sync_id(profile: Profile) -> int:
    """The SYNC COB-ID a CSP profile configures (0x080 if none)."""
    raw = (profile.csp or {}).get("sync_cob_id", 0x80)
    return raw if isinstance(raw, int) and 0 < raw <= 0x7FF else 0x80
