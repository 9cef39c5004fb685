"""The simulated CSP drive on its own: PDO rules, periods, the SYNC-stepped test accelerator
(``lockstep``) and the table drive unchanged by CSP."""

from __future__ import annotations

import contextlib
import struct
import threading

import can
import canopen
import numpy as np
import pytest
from canopen.sdo import SdoAbortedError

from canfftune.config.profile import load_profile
from canfftune.motion.path import Move
from canfftune.motion.table import Polling, TablePath
from canfftune_sim.config import load_sim_config
from canfftune_sim.csp import SimCspDrive
from canfftune_sim.node import SimDrive
from canfftune_sim.options import DriveOptions
from canfftune_sim.session import INTERFACE
from canfftune_sim.world import World


class Quiet:
    """A Reporter that says nothing."""

    def step(self, text: str) -> None:
        pass

    def progress(self, label, total, unit):
        return lambda done, total: None

    def end_progress(self) -> None:
        pass


@contextlib.contextmanager
def client(sim_cls=SimCspDrive, profile="profiles/paper-axis.toml", remote=True, lockstep=True):
    """The sim (by default the SYNC-stepped test accelerator) on a simulated bus and
    (``remote``) a canopen RemoteNode describing it with the sim's own dictionary."""
    with contextlib.ExitStack() as stack:  # closed in reverse, also when a step fails
        world = stack.enter_context(World())
        options = DriveOptions.lockstep_preset() if lockstep else None
        sim = sim_cls(load_sim_config(profile), options=options)
        stack.callback(sim.close)
        sim.attach(world)  # its boot-up is sent before the tool's bus exists, as with --sim
        world.settle()
        net = _network(stack, world.channel)
        node = canopen.RemoteNode(1, sim.node.object_dictionary)
        node.sdo.RESPONSE_TIMEOUT = 0.5
        if remote:
            net.add_node(node)
        yield sim, net, node


def _network(stack: contextlib.ExitStack, channel: str) -> canopen.Network:
    """A connected network on the simulated bus ``channel``, disconnected when ``stack``
    closes."""
    bus = can.Bus(interface=INTERFACE, channel=channel)
    net = canopen.Network(bus)
    net.NOTIFIER_CYCLE = 0.05
    stack.callback(bus.shutdown)  # if connect() fails, the bus still closes
    net.connect()
    stack.callback(net.disconnect)
    return net


def _map(node, kind, number, cob, *objects):
    m = (node.rpdo if kind == "r" else node.tpdo)[number]
    m.clear()
    for index in objects:
        m.add_variable(index)
    m.cob_id, m.trans_type, m.enabled = cob, 1, True
    m.save()
    return m


def _abort(fn) -> int:
    with pytest.raises(SdoAbortedError) as err:
        fn()
    return int(err.value.code)


class Frames:
    """TPDO frames as they arrive, with an event per SYNC answered (the last TPDO)."""

    def __init__(self, net, *cobs):
        self.got: list[tuple[int, bytes]] = []
        self.done = threading.Event()
        self.last = cobs[-1]
        for cob in cobs:
            net.subscribe(cob, self.on)

    def on(self, cob, data, ts):
        self.got.append((cob, bytes(data)))
        if cob == self.last:
            self.done.set()


def _enable_csp(node, period=(4, -4)):
    node.sdo.download(0x60C2, 1, bytes([period[0]]))
    node.sdo.download(0x60C2, 2, struct.pack("<b", period[1]))
    node.sdo.download(0x6060, 0, struct.pack("<b", 8))
    node.nmt.state = "OPERATIONAL"
    for cw in (0x06, 0x07, 0x0F):
        node.sdo.download(0x6040, 0, struct.pack("<H", cw))


def _sync(net, frames, count=None):
    frames.done.clear()
    net.send_message(0x80, b"" if count is None else bytes([count]))
    assert frames.done.wait(2.0)


def test_pdo_mapping_rules():
    with client() as (sim, net, node):
        node.nmt.state = "PRE-OPERATIONAL"
        _map(node, "t", 1, 0x181, 0x6064, 0x606C)
        assert sim.pdos.tpdo[0].valid and sim.pdos.tpdo[0].mapped() == [
            (0x6064, 0, 32),
            (0x606C, 0, 32),
        ]
        # a valid PDO: mapping and COB-ID cannot change
        assert _abort(lambda: node.sdo.download(0x1A00, 0, b"\0")) == 0x08000022
        assert _abort(lambda: node.sdo.download(0x1800, 1, struct.pack("<I", 0x191))) == 0x06090030
        node.sdo.download(0x1800, 1, struct.pack("<I", 0x80000181))  # invalid first: fine
        node.sdo.download(0x1A00, 0, b"\0")
        # not mappable (a gain), or in the wrong direction, or wrong length
        assert (
            _abort(lambda: node.sdo.download(0x1A00, 1, struct.pack("<I", 0x20010120)))
            == 0x06040041
        )
        assert (
            _abort(lambda: node.sdo.download(0x1600, 1, struct.pack("<I", 0x60640020)))
            == 0x06040041
        )
        assert (
            _abort(lambda: node.sdo.download(0x1A00, 1, struct.pack("<I", 0x60640010)))
            == 0x06040041
        )
        # more than 64 bits
        for sub, entry in enumerate((0x60640020, 0x606C0020, 0x60410010), start=1):
            node.sdo.download(0x1A00, sub, struct.pack("<I", entry))
        assert _abort(lambda: node.sdo.download(0x1A00, 0, b"\x03")) == 0x06040042
        # entries only while the count is 0
        node.sdo.download(0x1A00, 0, b"\x02")
        assert (
            _abort(lambda: node.sdo.download(0x1A00, 1, struct.pack("<I", 0x60410010)))
            == 0x08000022
        )
        assert _abort(lambda: node.sdo.download(0x1800, 2, b"\xf1")) == 0x06090030


def test_modes_and_periods():
    with client() as (sim, net, node):
        assert _abort(lambda: node.sdo.download(0x6060, 0, struct.pack("<b", 3))) == 0x06090030
        assert _abort(lambda: node.sdo.download(0x1006, 0, struct.pack("<I", 100))) == 0x06090032
        node.sdo.download(0x1006, 0, struct.pack("<I", 2000))
        assert sim.cycles_per_sync == pytest.approx(5.0)
        assert _abort(lambda: node.sdo.download(0x1019, 0, b"\x10")) == 0x08000022  # 0x1006 != 0
        node.sdo.download(0x1006, 0, struct.pack("<I", 0))
        node.sdo.download(0x1019, 0, b"\x10")
        assert struct.unpack("<I", node.sdo.upload(0x6502, 0))[0] & 0x80  # CSP supported
        node.sdo.download(0x6060, 0, struct.pack("<b", 8))
        assert struct.unpack("<b", node.sdo.upload(0x6061, 0))[0] == 8
        # a table program does not start in CSP mode
        node.sdo.download(0x2010, 0, np.zeros(10, "<i4").tobytes())
        for cw in (0x06, 0x07, 0x0F):
            node.sdo.download(0x6040, 0, struct.pack("<H", cw))
        assert _abort(lambda: node.sdo.download(0x2011, 1, b"\x01")) == 0x08000022
        # the period cannot change while following setpoints
        assert _abort(lambda: node.sdo.download(0x60C2, 1, b"\x02")) == 0x08000022


@pytest.mark.parametrize(
    "period,per_sync", [((4, -4), [1, 1, 1, 1]), ((1, -3), [3, 2, 3, 2]), ((2, -3), [5, 5, 5, 5])]
)
def test_each_sync_advances_fs_times_the_period(period, per_sync):
    with client() as (sim, net, node):
        node.nmt.state = "PRE-OPERATIONAL"
        _map(node, "r", 1, 0x201, 0x607A)
        _map(node, "t", 1, 0x181, 0x6064, 0x606C)
        _map(node, "t", 2, 0x281, 0x6041, 0x6077, 0x2030)
        frames = Frames(net, 0x181, 0x281)
        _enable_csp(node, period)
        before = sim.axis.cycle
        assert sim.axis.cycle == before  # no SYNC, no time
        steps = []
        for k in range(4):
            c0 = sim.axis.cycle
            _sync(net, frames, k + 1)
            steps.append(sim.axis.cycle - c0)
        assert steps == per_sync
        # what the TPDOs carry is what SDO reads now
        pos, vel = struct.unpack("<ii", frames.got[-2][1])
        assert pos == struct.unpack("<i", node.sdo.upload(0x6064, 0))[0]
        assert vel == struct.unpack("<i", node.sdo.upload(0x606C, 0))[0]
        sw, torque, echo = struct.unpack("<HhB", frames.got[-1][1])
        assert sw & 0x6F == 0x27 and echo == 4
        assert torque == struct.unpack("<h", node.sdo.upload(0x6077, 0))[0]
        # pre-operational: no PDOs, no time
        node.nmt.state = "PRE-OPERATIONAL"
        c0, n = sim.axis.cycle, len(frames.got)
        net.send_message(0x80, b"")
        node.sdo.upload(0x6041, 0)  # after the SYNC on the same bus
        assert sim.axis.cycle == c0 and len(frames.got) == n


def _stream(sim, net, node, targets):
    """Stream targets, one per SYNC; returns the TPDO frames."""
    node.nmt.state = "PRE-OPERATIONAL"
    rpdo = _map(node, "r", 1, 0x201, 0x607A, 0x60B2)
    _map(node, "t", 1, 0x181, 0x6064, 0x606C)
    frames = Frames(net, 0x181)
    _enable_csp(node, (1, -3))
    p0 = struct.unpack("<i", node.sdo.upload(0x6064, 0))[0]
    for k, t in enumerate(targets):
        rpdo.data = bytearray(struct.pack("<ih", p0 + int(t), 100 if k > 10 else 0))
        rpdo.transmit()
        _sync(net, frames)
    return [f for _, f in frames.got]


def test_streams_are_deterministic_and_follow_the_setpoints():
    targets = np.rint(2000 * (1 - np.cos(np.linspace(0, np.pi, 200))))
    runs = []
    for _ in range(2):
        with client() as (sim, net, node):
            runs.append(_stream(sim, net, node, targets))
            assert sim.torque_offset == 100
            last = struct.unpack("<i", runs[-1][-1][:4])[0]
    assert runs[0] == runs[1]
    assert 3000 < last < 4500  # it followed the 4000-count move (still catching up at its end)


def test_the_table_drive_is_unchanged():
    """Everything of SimDrive works the same on SimCspDrive: the same recording, byte-exact."""
    from canfftune.drive.drive import Drive
    from canfftune.drive.gains import DriveGains
    from canfftune.planning.program import Segment, build_program
    from canfftune.planning.scurve import MoveLimits

    traj = build_program([Segment(20.0, MoveLimits(100.0, 2000.0, 1e5))], 2500.0, 0.02, 0.02)
    out = []
    for cls in (SimDrive, SimCspDrive):
        with client(cls, remote=False, lockstep=False) as (sim, net, _):
            clock = sim.world.clock
            drive = Drive(
                net, load_profile("profiles/paper-axis.toml"), sdo_timeout_s=0.5, clock=clock
            )
            gains = DriveGains(drive)
            gains.write({"kaff": 7854.0, "kc": 2000.0})
            channels = ("position_demand", "position_actual", "current_actual")
            rec = TablePath(drive, Polling(poll_s=0.001), clock).play(
                Move(traj, channels, "move"), Quiet()
            )
            assert gains.read()["kaff"] == 7854.0
            out.append(rec)
    for name in out[0].channels:
        np.testing.assert_array_equal(out[0].channels[name], out[1].channels[name])
