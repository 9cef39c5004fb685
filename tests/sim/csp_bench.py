"""A scripted bench for the simulated CSP drive: frames sent at known world times, every frame
on the wire and every loop tick of the drive recorded (the drive's insides, read directly).

No canfftune code: SDO through canopen's client, PDO frames by hand. Ideal host timing unless a
test injects a model, so a frame sent at ``t`` enters the wire at ``t``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import struct
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import can
import canopen

from canfftune_sim.config import SimConfig, load_sim_config
from canfftune_sim.csp import SimCspDrive
from canfftune_sim.hosttiming import HostTiming
from canfftune_sim.options import DriveOptions
from canfftune_sim.world import World

PROFILE = Path(__file__).resolve().parents[2] / "profiles" / "paper-axis.toml"
CONFIG = load_sim_config(PROFILE)
NODE = CONFIG.node_id
SYNC, RPDO1, TPDO1, TPDO2, EMCY = 0x80, 0x200 + NODE, 0x180 + NODE, 0x280 + NODE, 0x80 + NODE
#: what a TPDO entry packs as, by object
FORMATS = {0x6041: "H", 0x6062: "i", 0x6064: "i", 0x606C: "i", 0x6077: "h", 0x6078: "h"}
FORMATS |= {0x60F4: "i", 0x603F: "H", 0x6061: "b", 0x607A: "i", 0x2030: "B"}
BITS = {"H": 16, "h": 16, "i": 32, "b": 8, "B": 8}


class Listener:
    """A passive node on the World that keeps every frame it sees (with its delivery time)."""

    def __init__(self, world: World) -> None:
        self.got: list[can.Message] = []
        world.attach(self, "listener")

    def next_wakeup(self) -> float:
        return float("inf")

    def wake(self) -> None:
        pass

    def on_frame(self, msg: can.Message) -> None:
        self.got.append(msg)

    def frames(self, can_id: int) -> list[can.Message]:
        return [m for m in self.got if m.arbitration_id == can_id]

    def take(self) -> list[can.Message]:
        """The frames seen since the last call."""
        out, self.got = self.got, []
        return out


@dataclasses.dataclass
class Tick:
    """One loop tick of the drive: its time, what it sampled, the demand it applied."""

    t: float
    position: int
    demand: float
    vel: float
    offset: int


@dataclasses.dataclass
class CspBench:
    world: World
    drive: SimCspDrive
    bus: can.BusABC
    net: canopen.Network
    node: canopen.RemoteNode
    wire: Listener
    ticks: list[Tick]
    tpdo_maps: Sequence[Sequence[int]]

    @property
    def clock(self) -> Any:
        return self.world.clock

    def dl(self, index: int, sub: int, fmt: str, value: int) -> None:
        self.node.sdo.download(index, sub, struct.pack("<" + fmt, value))

    def up(self, index: int, sub: int, fmt: str) -> int:
        return int(struct.unpack("<" + fmt, self.node.sdo.upload(index, sub))[0])

    def send(self, can_id: int, data: bytes = b"") -> None:
        self.bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))

    def cycle(self, t: float, target: int | None = None, offset: int | None = None) -> None:
        """The RPDO (if a target) 0.3 ms before ``t``, then SYNC at ``t`` [world s]."""
        if target is not None:
            self.clock.sleep_until(t - 3e-4)
            data = struct.pack("<i", target) + (
                b"" if offset is None else struct.pack("<h", offset)
            )
            self.send(RPDO1, data)
        self.clock.sleep_until(t)
        self.send(SYNC)

    def tpdo(self, number: int = 1) -> list[tuple[float, tuple[int, ...]]]:
        """(delivery time, values) of every TPDO ``number`` on the wire."""
        objects = self.tpdo_maps[number - 1]
        fmt = "<" + "".join(FORMATS[i] for i in objects)
        return [
            (m.timestamp, struct.unpack(fmt, bytes(m.data)))
            for m in self.wire.frames(0x180 + 0x100 * (number - 1) + NODE)
        ]

    def syncs(self) -> list[float]:
        """Delivery times of the SYNC frames."""
        return [m.timestamp for m in self.wire.frames(SYNC)]

    def emcy(self) -> list[tuple[float, int]]:
        return [(m.timestamp, struct.unpack_from("<H", m.data)[0]) for m in self.wire.frames(EMCY)]

    def state(self) -> int:
        return self.up(0x6041, 0, "H") & 0x6F

    def enable(self) -> int:
        """Mode 8, Operation Enabled; returns position actual."""
        self.dl(0x6060, 0, "b", 8)
        self.clock.sleep(0.005)  # 0x6061 follows after the mode-switch delay
        for cw in (0x06, 0x07, 0x0F):
            self.dl(0x6040, 0, "H", cw)
        return self.up(0x6064, 0, "i")


def _map(b: CspBench, com: int, mapping: int, cob: int, objects: Sequence[int]) -> None:
    b.dl(com, 1, "I", 0x80000000 | cob)
    b.dl(com, 2, "B", 1)
    b.dl(mapping, 0, "B", 0)
    for sub, index in enumerate(objects, start=1):
        bits = 16 if index == 0x60B2 else BITS[FORMATS[index]]
        b.dl(mapping, sub, "I", index << 16 | bits)
    b.dl(mapping, 0, "B", len(objects))
    b.dl(com, 1, "I", cob)


@contextlib.contextmanager
def csp_bench(
    options: DriveOptions | None = None,
    *,
    config: SimConfig = CONFIG,
    rpdo: Sequence[int] = (0x607A,),
    tpdos: Sequence[Sequence[int]] = ((0x6064, 0x6062),),
    period: tuple[int, int] = (2, -3),
    timing: HostTiming | None = None,
    seed: int = 1,
    operational: bool = True,
) -> Iterator[CspBench]:
    """A drive with RPDO1 and TPDO1.. mapped (type 1), the period set, NMT Operational."""
    world = World(timing=timing)
    drive = SimCspDrive(config, seed=seed, options=options or DriveOptions())
    bus = world.host_bus()
    net = canopen.Network(bus)
    net.NOTIFIER_CYCLE = 0.02
    ticks: list[Tick] = []
    try:
        wire = Listener(world)
        drive.attach(world)
        real_tick = drive.tick

        def tick() -> None:
            t, p = drive.clock.next_s, drive.axis.position_counts
            real_tick()
            i = drive.interp
            ticks.append(Tick(t, p, drive._last_demand, i.vel, i.offset))

        drive.tick = tick  # type: ignore[method-assign]
        net.connect()
        node = canopen.RemoteNode(NODE, drive.node.object_dictionary)
        net.add_node(node)
        node.sdo.RESPONSE_TIMEOUT = 0.5
        b = CspBench(world, drive, bus, net, node, wire, ticks, tpdos)
        if rpdo:
            _map(b, 0x1400, 0x1600, RPDO1, rpdo)
        for n, objects in enumerate(tpdos):
            _map(b, 0x1800 + n, 0x1A00 + n, 0x180 + 0x100 * n + NODE, objects)
        b.dl(0x60C2, 1, "B", period[0])
        b.dl(0x60C2, 2, "b", period[1])
        if operational:
            node.nmt.state = "OPERATIONAL"
        yield b
    finally:
        net.disconnect()
        drive.close()
        world.close()
