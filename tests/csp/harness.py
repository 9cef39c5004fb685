"""A simulated CSP drive and the tool's network on one simulated bus, for the CSP tests."""

from __future__ import annotations

import contextlib
import dataclasses
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import canopen

from canfftune.bus.clock import Clock
from canfftune.config.profile import Profile, profile_from_dict
from canfftune.drive.drive import Drive
from canfftune_sim.config import sim_config_from_dict
from canfftune_sim.csp import SimCspDrive
from canfftune_sim.session import INTERFACE, Axis, SimSession

CSP_PROFILE = Path("profiles/paper-axis-csp.toml")
OFFSETS_PROFILE = Path("profiles/paper-axis-csp-offsets.toml")
STANDARD_PROFILE = Path("profiles/cia402-csp.toml")


class Quiet:
    """A Reporter that records the step lines."""

    def __init__(self) -> None:
        self.steps: list[str] = []

    def step(self, text: str) -> None:
        self.steps.append(text)

    def progress(self, label, total, unit):
        return lambda done, total: None

    def end_progress(self) -> None:
        pass


def document(path: Path = CSP_PROFILE, **csp: Any) -> dict[str, Any]:
    """A profile's TOML document with ``[csp]`` keys replaced (None deletes one)."""
    doc = tomllib.loads(path.read_text())
    for k, v in csp.items():
        if v is None:
            doc["csp"].pop(k, None)
        else:
            doc["csp"][k] = v
    return doc


def profile(path: Path = CSP_PROFILE, **csp: Any) -> Profile:
    return profile_from_dict(document(path, **csp), str(path))


@dataclasses.dataclass
class Bench:
    sim: SimCspDrive
    net: canopen.Network
    drive: Drive
    profile: Profile
    session: SimSession

    @property
    def clock(self) -> Clock:
        """The simulation's clock: every wait of the tool goes through it."""
        return self.session.clock


@contextlib.contextmanager
def bench(
    prof: Profile | None = None,
    doc: dict[str, Any] | None = None,
    lockstep: bool | None = None,
    timing: Any = "ideal",
    **sim_kw: Any,
) -> Iterator[Bench]:
    """The sim of the profile's [sim] table and a tool-side drive on one simulated bus with
    the tool's own frames echoed, a host as ``timing`` says (default ideal); ``lockstep``
    (default: when the profile paces lockstep) the SYNC-stepped test accelerator instead of the
    free-running drive."""
    prof = prof or profile()
    doc = doc or tomllib.loads(Path(prof.path).read_text())
    if lockstep is None:
        lockstep = (prof.csp or {}).get("pacing") == "lockstep"
    with contextlib.ExitStack() as stack:  # closed in reverse, also when a step fails
        session = stack.enter_context(
            SimSession(
                [Axis(sim_config_from_dict(doc, prof.path), csp=True)],
                lockstep=lockstep,
                timing=timing,
                **sim_kw,
            )
        )
        net = _network(stack, session.channel)
        drive = Drive(net, prof, sdo_timeout_s=0.3, clock=session.clock)
        yield Bench(session.drive, net, drive, prof, session)


def _network(stack: contextlib.ExitStack, channel: str) -> canopen.Network:
    """A connected network on the simulated bus ``channel``, disconnected when ``stack``
    closes."""
    bus = can.Bus(interface=INTERFACE, channel=channel, receive_own_messages=True)
    net = canopen.Network(bus)
    net.NOTIFIER_CYCLE = 0.05
    stack.callback(bus.shutdown)  # if connect() fails, the bus still closes
    net.connect()
    stack.callback(net.disconnect)
    return net
