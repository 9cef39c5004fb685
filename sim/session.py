"""In-process simulated drives for the tool: one World, the drives on it, the host bus by name.

::

    with SimSession.from_profile("profiles/paper-axis-csp.toml") as session:
        bus = can.Bus(interface="canfftune_sim", channel=session.channel,
                      receive_own_messages=True, bitrate=1_000_000)
        ...                     # pace with session.clock (sleep_until / now), never time.sleep
        session.drives[0]       # the SimCspDrive, for tests that look inside
        session.bus_stats()     # frames, bits, wire time, load

The python-can interface ``canfftune_sim`` (entry point in ``pyproject.toml``) opens a
:class:`~canfftune_sim.canbus.HostBus` on the World named by ``channel``. In virtual mode (the
default) simulated time passes only when the host sends a frame or sleeps on ``session.clock``:
a tool that waits with ``time.sleep`` waits for nothing to happen.

Options: ``bitrate`` (1 Mbit/s), ``timing`` (``"auto"``: the measured host model
:meth:`~canfftune_sim.hosttiming.HostTiming.measured` if any axis' profile is a CSP profile,
``[drive] motion = "csp"``, else ideal; ``"measured"``, ``"ideal"`` or a
:class:`~canfftune_sim.hosttiming.HostTiming`), ``lockstep`` (the SYNC-stepped test accelerator,
:meth:`~canfftune_sim.options.DriveOptions.lockstep_preset`), ``seed`` (noise of the drives and
the host model), ``mode`` (``"virtual"`` or ``"realtime"``), ``options`` (any other
:class:`~canfftune_sim.options.DriveOptions`), ``faults`` and ``watchdog_s`` (every drive).
"""

from __future__ import annotations

import dataclasses
import tomllib
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

from .config import SimConfig, sim_config_from_dict
from .csp import SimCspDrive
from .faults import FaultPlan
from .hosttiming import HostTiming
from .options import DriveOptions
from .world import HostClock, Mode, World

#: the python-can interface name of the simulated bus
INTERFACE = "canfftune_sim"


@dataclasses.dataclass(frozen=True)
class Axis:
    """One simulated drive: its hardware and whether its profile streams CSP."""

    config: SimConfig
    csp: bool


def read_axis(profile_path: str | Path, node_id: int | None = None) -> Axis:
    """The ``[sim]`` table of a profile (``node_id`` replaces ``[drive].node_id``)."""
    path = Path(profile_path)
    with path.open("rb") as f:
        try:
            doc = tomllib.load(f)
        except tomllib.TOMLDecodeError as err:
            raise ValueError(f"{path}: not valid TOML: {err}") from err
    config = sim_config_from_dict(doc, path)
    if node_id is not None:
        config = dataclasses.replace(config, node_id=node_id)
    drive = doc.get("drive", {})
    return Axis(config, isinstance(drive, dict) and drive.get("motion") == "csp")


class SimSession:
    """A World with simulated drives (module docstring). Closes everything on :meth:`close`.

    :param axes: The drives: their hardware (node ids must differ).
    :param drive_kwargs: More keyword arguments for every
        :class:`~canfftune_sim.csp.SimCspDrive` (e.g. ``tpdo_fault``).
    """

    def __init__(
        self,
        axes: Sequence[Axis],
        *,
        mode: Mode = "virtual",
        bitrate: int = 1_000_000,
        timing: str | HostTiming = "auto",
        lockstep: bool = False,
        seed: int | None = None,
        options: DriveOptions | None = None,
        faults: FaultPlan | None = None,
        watchdog_s: float | None = None,
        channel: str | None = None,
        **drive_kwargs: Any,
    ) -> None:
        ids = [a.config.node_id for a in axes]
        if not ids or len(set(ids)) != len(ids):
            raise ValueError(f"the simulated drives need distinct node ids (got {ids})")
        host = _timing(timing, any(a.csp for a in axes), 0 if seed is None else seed)
        if lockstep:
            options = DriveOptions.lockstep_preset(**({} if options is None else _changed(options)))
        self.world = World(mode, bitrate_bit_s=bitrate, channel=channel, timing=host)
        self._started = self.world.now
        self.drives: list[SimCspDrive] = []
        try:
            for axis in axes:
                drive = SimCspDrive(
                    axis.config,
                    seed=seed,
                    options=options,
                    faults=faults,
                    watchdog_s=watchdog_s,
                    **drive_kwargs,
                )
                drive.attach(self.world, name=f"drive-{axis.config.node_id}")
                self.drives.append(drive)
            self.world.settle()  # boot-up messages on the wire before the tool's bus opens
        except BaseException:
            self.close()
            raise

    @classmethod
    def from_profile(
        cls, profile_path: str | Path, node_id: int | None = None, **kwargs: Any
    ) -> SimSession:
        """The drive of one profile's ``[sim]`` table."""
        return cls([read_axis(profile_path, node_id)], **kwargs)

    @classmethod
    def from_machine(cls, axes: Sequence[tuple[str | Path, int]], **kwargs: Any) -> SimSession:
        """One drive per machine axis: ``(profile path, node id)``."""
        return cls([read_axis(path, node_id) for path, node_id in axes], **kwargs)

    @property
    def channel(self) -> str:
        """The python-can channel of the host bus (interface ``canfftune_sim``)."""
        return self.world.channel

    @property
    def clock(self) -> HostClock:
        """The host's clock on the World: pace and wait with it."""
        return self.world.clock

    @property
    def drive(self) -> SimCspDrive:
        """The first (often the only) drive."""
        return self.drives[0]

    def bus_stats(self) -> dict[str, Any]:
        """What went over the wire so far, and the load since the World started."""
        stats = self.world.wire.stats.as_dict()
        elapsed = self.world.now - self._started
        stats["bitrate_bit_s"] = self.world.wire.bitrate_bit_s
        stats["elapsed_s"] = elapsed
        stats["load"] = stats["wire_time_s"] / elapsed if elapsed > 0 else 0.0
        return stats

    def close(self) -> None:
        """Take the drives off and close the World (its host buses too). Idempotent."""
        for drive in getattr(self, "drives", []):
            drive.close()
        world = getattr(self, "world", None)
        if world is not None:
            world.close()

    def __enter__(self) -> SimSession:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def _timing(timing: str | HostTiming, csp: bool, seed: int) -> HostTiming:
    if isinstance(timing, HostTiming):
        return timing
    if timing == "auto":
        timing = "measured" if csp else "ideal"
    if timing == "measured":
        return HostTiming.measured(seed=seed)
    if timing == "ideal":
        return HostTiming.ideal()
    raise ValueError(f"timing (={timing!r}) must be 'auto', 'measured', 'ideal' or a HostTiming")


def _changed(options: DriveOptions) -> dict[str, Any]:
    """The fields of ``options`` that differ from the defaults (kept over the lockstep preset)."""
    base = DriveOptions()
    return {
        f.name: getattr(options, f.name)
        for f in dataclasses.fields(DriveOptions)
        if getattr(options, f.name) != getattr(base, f.name)
    }
