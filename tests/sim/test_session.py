"""The in-process session factory, the frame-fault link and `canfftune sim`'s refusal of a node id
that already answers."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import can
import canopen
import pytest

from canfftune.bus.clock import ClockQueue
from canfftune_sim.csp import SimCspDrive
from canfftune_sim.faults import At, FaultPlan
from canfftune_sim.serve import NodeIdInUse, RemoteHub, serve
from canfftune_sim.session import SimSession
from canfftune_sim.world import World

from .csp_bench import Listener

PROFILES = Path(__file__).resolve().parents[2] / "profiles"
READ_1000 = bytes([0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0])


def _read(bus: can.BusABC, node_id: int, index: int = 0x1000, clock: Any = None) -> int:
    """An SDO read; with ``clock`` (a virtual world with adapter latencies) the answer is
    waited for on it, as the tool does."""
    net = canopen.Network(bus)
    net.NOTIFIER_CYCLE = 0.02
    net.connect()
    try:
        node = canopen.RemoteNode(node_id, canopen.ObjectDictionary())
        net.add_node(node)
        node.sdo.RESPONSE_TIMEOUT = 0.2
        if clock is not None:
            node.sdo.responses = ClockQueue(clock)
        return int.from_bytes(node.sdo.upload(index, 0), "little")
    finally:
        net.disconnect()


def test_the_tool_opens_the_session_bus_through_python_can() -> None:
    with SimSession.from_profile(PROFILES / "paper-axis-csp.toml") as session:
        assert isinstance(session.drive, SimCspDrive) and session.drives == [session.drive]
        assert session.world.timing.wake.median_s > 0  # CSP profile: the measured host model
        bus = can.Bus(
            interface="canfftune_sim",
            channel=session.channel,
            receive_own_messages=True,
            bitrate=1_000_000,
        )
        assert _read(bus, 1, clock=session.clock) == 0x00020192
        t = session.clock.now()
        session.clock.sleep(0.01)
        assert session.clock.now() >= t + 0.01
        stats = session.bus_stats()
        assert stats["frames"] >= 3 and 0 < stats["load"] < 1
        with pytest.raises(can.CanInitializationError, match="1000000 bit/s, not 500000"):
            can.Bus(interface="canfftune_sim", channel=session.channel, bitrate=500_000)
    with pytest.raises(KeyError):
        World.lookup(session.channel)  # closed with its buses


def test_table_profiles_get_an_ideal_host_and_options_reach_the_drives() -> None:
    with SimSession.from_profile(PROFILES / "paper-axis.toml", lockstep=True, seed=3) as s:
        assert s.world.timing.wake.median_s == 0
        assert s.drive.options.lockstep and s.drive.seed == 3
        assert _read(s.world.host_bus(), 1, 0x2FF0) == 1


def test_a_machine_session_puts_every_axis_at_its_node_id() -> None:
    axes = [(PROFILES / "paper-axis.toml", 1), (PROFILES / "vertical-axis.toml", 2)]
    with SimSession.from_machine(axes, timing="ideal", bitrate=500_000) as s:
        assert [d.config.node_id for d in s.drives] == [1, 2]
        assert s.world.wire.bitrate_bit_s == 500_000
        for node_id in (1, 2):
            assert _read(s.world.host_bus(), node_id) == 0x00020192
    with pytest.raises(ValueError, match="distinct node ids"):
        SimSession.from_machine([(PROFILES / "paper-axis.toml", 1)] * 2)


# --------------------------------------------------------------------------- the fault link
def _faulty(plan: FaultPlan) -> tuple[SimSession, Listener, can.BusABC]:
    s = SimSession.from_profile(PROFILES / "paper-axis.toml", faults=plan, timing="ideal")
    return s, Listener(s.world), s.world.host_bus()


def test_a_held_back_frame_arrives_later_in_world_time_with_those_behind_it() -> None:
    s, wire, bus = _faulty(FaultPlan(delay=1.0, delay_s=0.01))
    with s:
        t0 = s.world.now
        bus.send(can.Message(arbitration_id=0x601, data=READ_1000, is_extended_id=False))
        bus.send(can.Message(arbitration_id=0x601, data=READ_1000, is_extended_id=False))
        s.clock.sleep(0.05)
        answers = wire.frames(0x581)
        assert len(answers) == 2
        assert answers[0].timestamp - t0 > 0.02  # request and answer held 10 ms each
        assert s.drive.faults.injected["delay"] == 5  # and the boot-up message


def test_duplicated_and_silent() -> None:
    s, wire, bus = _faulty(FaultPlan(duplicate=1.0))
    with s:
        bus.send(can.Message(arbitration_id=0x601, data=READ_1000, is_extended_id=False))
        s.clock.sleep(0.01)
        assert len(wire.frames(0x581)) == 4  # the request twice, each answer twice
    s, wire, bus = _faulty(FaultPlan(silent=At()))
    with s:
        bus.send(can.Message(arbitration_id=0x601, data=READ_1000, is_extended_id=False))
        s.clock.sleep(0.01)
        assert wire.frames(0x581) == [] and wire.frames(0x701) == []


# --------------------------------------------------------------------------- canfftune sim
def test_serve_refuses_a_node_id_that_already_answers() -> None:
    hub = RemoteHub(0, virtual_channel="test-session-duplicate")
    stop = threading.Event()
    ready = threading.Event()
    first = threading.Thread(
        target=serve,
        args=(PROFILES / "paper-axis.toml", "remote", hub.address.channel),
        kwargs={"stop": stop, "on_ready": lambda d: ready.set()},
    )
    first.start()
    try:
        assert ready.wait(10.0)
        with pytest.raises(NodeIdInUse, match=f"{hub.address.channel}.*already has a node 1"):
            serve(PROFILES / "paper-axis.toml", "remote", hub.address.channel)
        assert issubclass(NodeIdInUse, OSError)
    finally:
        stop.set()
        first.join(10.0)
        hub.close()
    assert not first.is_alive()
