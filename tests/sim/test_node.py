"""SimDrive over CANopen: canopen's RemoteNode / BaseNode402 against the sim on the World.

Identity, gains, CiA 402 state machine (fault, fault reset, quick stop), program + recorder end to
end, store + power cycle. Virtual time: waits poll the drive in world time (the host clock), so
nothing depends on the machine's speed; the one realtime test checks pacing to the wall clock.
"""

from __future__ import annotations

import dataclasses
import struct
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import can
import canopen
import numpy as np
import pytest
from canopen.sdo import SdoAbortedError
from numpy.testing import assert_allclose

from canfftune_sim.cia402 import State, next_state
from canfftune_sim.config import load_sim_config
from canfftune_sim.node import EDS_PATH, SAVE_SIGNATURE, SimDrive
from canfftune_sim.options import DriveOptions
from canfftune_sim.world import World

from .csp_bench import Listener

PROFILE = Path(__file__).resolve().parents[2] / "profiles" / "paper-axis.toml"
CONFIG = load_sim_config(PROFILE)
NODE_ID = CONFIG.node_id
LSB = CONFIG.program_lsb_per_count


@dataclasses.dataclass
class Bench:
    world: World
    drive: SimDrive
    net: canopen.Network
    node: canopen.BaseNode402
    monitor: Listener

    def frames(self) -> list[can.Message]:
        return self.monitor.take()

    def wait_for(self, predicate: Callable[[], bool], timeout_s: float = 5.0) -> None:
        """Poll ``predicate`` every ms of world time until it holds (TimeoutError after
        ``timeout_s`` of world time)."""
        wait_for(self.world, predicate, timeout_s)


@contextmanager
def bench(mode: str = "virtual", **kwargs: object) -> Iterator[Bench]:
    """A SimDrive and a BaseNode402 client on a fresh World; all closed on exit."""
    config = kwargs.pop("config", CONFIG)
    world = World(mode)  # type: ignore[arg-type]
    drive = SimDrive(config, **kwargs)  # type: ignore[arg-type]
    net = canopen.Network(world.host_bus())
    net.NOTIFIER_CYCLE = 0.02
    try:
        monitor = Listener(world)
        drive.attach(world)
        world.settle()  # the boot-up is on the wire
        net.connect()
        node = canopen.BaseNode402(NODE_ID, str(EDS_PATH))
        net.add_node(node)
        node.sdo.RESPONSE_TIMEOUT = 0.5
        yield Bench(world, drive, net, node, monitor)
    finally:
        drive.close()
        net.disconnect()
        world.close()


@pytest.fixture
def b() -> Iterator[Bench]:
    with bench() as b:
        yield b


def wait_for(world: World, predicate: Callable[[], bool], timeout_s: float = 5.0) -> None:
    deadline = world.clock.now() + timeout_s
    while not predicate():
        if world.clock.now() > deadline:
            raise TimeoutError("condition not reached")
        world.clock.sleep(0.001)


def sdo_raw(node: canopen.RemoteNode, index: int, sub: int = 0) -> object:
    var = (
        node.sdo[index]
        if sub == 0
        and not isinstance(node.object_dictionary[index], canopen.objectdictionary.ODRecord)
        else node.sdo[index][sub]
    )
    return var.raw


def set_raw(node: canopen.RemoteNode, index: int, sub: int, value: object) -> None:
    obj = node.object_dictionary[index]
    var = (
        node.sdo[index]
        if isinstance(obj, canopen.objectdictionary.ODVariable)
        else node.sdo[index][sub]
    )
    var.raw = value


def enable(node: canopen.BaseNode402) -> None:
    node.state = "OPERATION ENABLED"
    assert node.state == "OPERATION ENABLED"


def smooth_move(counts: float, n: int, rest: int = 100) -> np.ndarray:
    """A cosine ramp of ``counts`` over ``n`` samples with ``rest`` still samples each end."""
    x = np.linspace(0.0, 1.0, n)
    ramp = counts * (1 - np.cos(np.pi * x)) / 2
    table = np.concatenate([np.zeros(rest), ramp, np.full(rest, counts)])
    return np.round(table * LSB).astype("<i4")


def download_table(node: canopen.RemoteNode, table: np.ndarray) -> None:
    data = table.astype("<i4").tobytes()
    with node.sdo.open(0x2010, 0, "wb", block_transfer=True, size=len(data)) as f:
        f.write(data)


def run_program(
    b: Bench, table: np.ndarray, channels: int = 0x1F, length: int | None = None
) -> np.ndarray:
    """Load, arm, enable, start, poll until done, upload: the recording (count, n_channels)."""
    node = b.node
    download_table(node, table)
    set_raw(node, 0x2020, 1, channels)
    set_raw(node, 0x2020, 2, length or len(table))
    set_raw(node, 0x2020, 3, 1)
    set_raw(node, 0x2020, 4, 1)
    assert sdo_raw(node, 0x2020, 5) == 1  # armed
    enable(node)
    set_raw(node, 0x2011, 1, 1)
    b.wait_for(lambda: sdo_raw(node, 0x2011, 2) != 1)
    assert sdo_raw(node, 0x2011, 2) == 2  # done
    assert sdo_raw(node, 0x2020, 5) == 3
    count = sdo_raw(node, 0x2020, 6)
    with node.sdo.open(0x2021, 0, "rb", block_transfer=True) as f:
        raw = f.read()
    return np.frombuffer(raw, dtype="<f4").reshape(count, bin(channels).count("1"))


# ------------------------------------------------------------------ identity, gains
def test_identity_and_device_objects(b: Bench) -> None:
    node = b.node
    assert sdo_raw(node, 0x1000) == 0x00020192
    assert sdo_raw(node, 0x1008) == "canfftune sim feed drive"
    identity = [sdo_raw(node, 0x1018, s) for s in (1, 2, 3, 4)]
    assert identity == [CONFIG.vendor_id, CONFIG.product_code, CONFIG.revision, CONFIG.serial]
    assert identity[:3] == [0x00000CAF, 0x00FEED01, 0x00010000]


def test_boot_up_sent_on_attach() -> None:
    with bench() as b:
        boot_ups = [m for m in b.frames() if m.arbitration_id == 0x700 + NODE_ID]
        assert [bytes(m.data) for m in boot_ups] == [b"\x00"]
        b.drive.power_cycle()
        boot_ups = [m for m in b.frames() if m.arbitration_id == 0x700 + NODE_ID]
        assert [bytes(m.data) for m in boot_ups] == [b"\x00"]


GAINS = [
    ((0x2000, 1), "kp", 1.25),
    ((0x2000, 2), "ki", 30.5),
    ((0x2000, 3), "kd", 0.5),
    ((0x2001, 1), "kaff", 1265.625),
    ((0x2001, 2), "kb", -39.5),
    ((0x2001, 3), "kfff", 1030.0),
    ((0x2001, 4), "kc", 2006.5),
    ((0x2001, 5), "ff_lead_cycles", 1.5),
    ((0x2002, 1), "current_limit_counts", 25000.0),
]


def test_gain_defaults_come_from_the_profile(b: Bench) -> None:
    assert_allclose(sdo_raw(b.node, 0x2000, 1), CONFIG.kp, rtol=1e-6)
    assert_allclose(sdo_raw(b.node, 0x2000, 2), CONFIG.ki_per_s, rtol=1e-6)
    assert_allclose(sdo_raw(b.node, 0x2000, 3), CONFIG.kd_s, rtol=1e-6)
    assert sdo_raw(b.node, 0x6065) == CONFIG.following_error_counts
    assert_allclose(
        sdo_raw(b.node, 0x2002, 1), CONFIG.current_limit_a * CONFIG.current_counts_per_a
    )


@pytest.mark.parametrize(("obj", "attr", "value"), GAINS, ids=[g[1] for g in GAINS])
def test_gain_write_reaches_the_axis_and_reads_back(
    b: Bench, obj: tuple[int, int], attr: str, value: float
) -> None:
    set_raw(b.node, *obj, value)
    assert getattr(b.drive.axis, attr) == value
    assert sdo_raw(b.node, *obj) == value


def test_following_error_window(b: Bench) -> None:
    set_raw(b.node, 0x6065, 0, 1234)
    assert b.drive.axis.following_error_counts == 1234
    assert sdo_raw(b.node, 0x6065) == 1234


def test_current_limit_range_is_the_simulated_hardware() -> None:
    config = dataclasses.replace(CONFIG, current_limit_a=10.0)
    with bench(config=config) as b:
        set_raw(b.node, 0x2002, 1, 10_000.0)
        with pytest.raises(SdoAbortedError) as err:
            set_raw(b.node, 0x2002, 1, 10_001.0)
        assert err.value.code == 0x06090031


def test_read_only_objects_refuse_writes(b: Bench) -> None:
    for index, sub, data in [(0x6041, 0, b"\0\0"), (0x2011, 2, b"\0"), (0x6064, 0, bytes(4))]:
        with pytest.raises(SdoAbortedError) as err:
            b.node.sdo.download(index, sub, data)
        assert err.value.code == 0x06010002


def test_modes_of_operation(b: Bench) -> None:
    assert sdo_raw(b.node, 0x6061) == -1
    set_raw(b.node, 0x6060, 0, -1)
    with pytest.raises(SdoAbortedError) as err:
        set_raw(b.node, 0x6060, 0, 8)
    assert err.value.code == 0x06090030
    assert sdo_raw(b.node, 0x6061) == -1


# ------------------------------------------------------------------ CiA 402
def test_state_machine_with_base_node_402(b: Bench) -> None:
    node = b.node
    assert node.state == "SWITCH ON DISABLED"
    enable(node)
    assert b.drive.axis.enabled
    assert node.statusword & 0x0610 == 0x0610  # remote, target reached, voltage enabled
    node.state = "SWITCHED ON"
    assert not b.drive.axis.enabled
    node.state = "READY TO SWITCH ON"
    node.state = "SWITCH ON DISABLED"
    assert node.statusword == 0x0240


@pytest.mark.parametrize(
    ("state", "controlword"),
    [
        (State.SWITCH_ON_DISABLED, 0x07),  # switch on needs Ready To Switch On
        (State.SWITCH_ON_DISABLED, 0x0F),
        (State.SWITCH_ON_DISABLED, 0x02),
        (State.READY_TO_SWITCH_ON, 0x80),  # fault reset outside Fault
        (State.QUICK_STOP_ACTIVE, 0x06),
        (State.QUICK_STOP_ACTIVE, 0x07),
        (State.FAULT, 0x0F),
        (State.FAULT, 0x06),
    ],
)
def test_transitions_not_allowed_are_ignored(state: State, controlword: int) -> None:
    assert next_state(state, controlword, 0) is state


def test_controlword_sequence_ignores_invalid_commands(b: Bench) -> None:
    node = b.node
    set_raw(node, 0x6040, 0, 0x0F)  # enable from Switch On Disabled: ignored
    assert node.state == "SWITCH ON DISABLED"
    for cw, state in [
        (0x06, "READY TO SWITCH ON"),
        (0x07, "SWITCHED ON"),
        (0x0F, "OPERATION ENABLED"),
        (0x07, "SWITCHED ON"),
        (0x0F, "OPERATION ENABLED"),
        (0x06, "READY TO SWITCH ON"),
        (0x00, "SWITCH ON DISABLED"),
    ]:
        set_raw(node, 0x6040, 0, cw)
        assert node.state == state, hex(cw)
    assert sdo_raw(node, 0x6040) == 0x00


def test_quick_stop(b: Bench) -> None:
    node = b.node
    enable(node)
    set_raw(node, 0x6040, 0, 0x02)
    assert node.state == "QUICK STOP ACTIVE"
    assert node.statusword & 0x20 == 0
    assert b.drive.axis.enabled  # holds position
    set_raw(node, 0x6040, 0, 0x0F)  # transition 16
    assert node.state == "OPERATION ENABLED"
    set_raw(node, 0x6040, 0, 0x02)
    set_raw(node, 0x6040, 0, 0x00)  # transition 12
    assert node.state == "SWITCH ON DISABLED"
    # quick stop from Switched On goes to Switch On Disabled (transition 10)
    node.state = "SWITCHED ON"
    set_raw(node, 0x6040, 0, 0x02)
    assert node.state == "SWITCH ON DISABLED"


def test_quick_stop_aborts_a_running_program() -> None:
    with bench() as b:
        node = b.node
        download_table(node, smooth_move(1000, 2500))
        enable(node)
        set_raw(node, 0x2011, 1, 1)
        assert sdo_raw(node, 0x2011, 2) == 1
        set_raw(node, 0x6040, 0, 0x02)
        assert sdo_raw(node, 0x2011, 2) == 3
        assert node.state == "QUICK STOP ACTIVE"


def test_following_error_fault_emcy_and_fault_reset(b: Bench) -> None:
    node = b.node
    set_raw(node, 0x6065, 0, 10)  # 10-count window
    download_table(node, np.full(50, 1000 * LSB, dtype="<i4"))  # a 1000-count step
    enable(node)
    set_raw(node, 0x6040, 0, 0x8F)  # fault reset bit outside Fault: ignored, still enabled
    assert node.state == "OPERATION ENABLED"
    set_raw(node, 0x2011, 1, 1)
    b.wait_for(lambda: sdo_raw(node, 0x2011, 2) == 3)
    b.wait_for(lambda: len(node.emcy.log) > 0)
    assert [(e.code, e.register) for e in node.emcy.log] == [(0x8611, 0x01)]
    assert node.state == "FAULT"
    assert node.statusword & 0x2008 == 0x2008  # fault, following error
    assert sdo_raw(node, 0x603F) == 0x8611
    assert sdo_raw(node, 0x1001) & 0x01
    assert not b.drive.axis.enabled
    # no rising edge on bit 7 (it was already set): stays in Fault, as do other commands
    set_raw(node, 0x6040, 0, 0x80)
    set_raw(node, 0x6040, 0, 0x0F)
    assert node.state == "FAULT"
    with pytest.raises(SdoAbortedError) as err:
        set_raw(node, 0x2011, 1, 1)
    assert err.value.code == 0x08000022
    set_raw(node, 0x6040, 0, 0x80)  # rising edge: fault reset
    assert node.state == "SWITCH ON DISABLED"
    assert sdo_raw(node, 0x603F) == 0
    assert b.drive.axis.fault_code == 0
    b.wait_for(lambda: len(node.emcy.log) == 2)
    assert node.emcy.log[-1].code == 0x0000  # EMCY "error reset"
    assert node.emcy.active == []
    set_raw(node, 0x6065, 0, 100_000)
    enable(node)


# ------------------------------------------------------------------ program + recorder
def test_program_needs_operation_enabled_and_a_table(b: Bench) -> None:
    node = b.node
    with pytest.raises(SdoAbortedError) as err:
        set_raw(node, 0x2011, 1, 1)
    assert err.value.code == 0x08000022
    enable(node)
    with pytest.raises(SdoAbortedError) as err:
        set_raw(node, 0x2011, 1, 1)  # no table
    assert err.value.code == 0x08000022


def test_program_table_too_long_is_refused_before_data() -> None:
    config = dataclasses.replace(CONFIG, program_max_samples=100)
    with bench(config=config) as b:
        download_table(b.node, np.zeros(100, dtype="<i4"))
        assert sdo_raw(b.node, 0x2011, 3) == 100
        b.frames()
        with pytest.raises(SdoAbortedError) as err:
            download_table(b.node, np.zeros(101, dtype="<i4"))
        assert err.value.code == 0x05040005
        assert [m.data[0] for m in b.frames()] == [0xC6, 0x80]
        with pytest.raises(SdoAbortedError) as err:
            b.node.sdo.download(0x2010, 0, bytes(401))  # segmented, no block
        assert err.value.code == 0x05040005
        with pytest.raises(SdoAbortedError) as err:
            b.node.sdo.download(0x2010, 0, bytes(9))  # not whole int32 entries
        assert err.value.code == 0x06070010


# the paper axis' feedforward in this sim's units (counts/sample^2, counts/sample, current counts)
PAPER_FF = {(0x2001, 1): 7853.98, (0x2001, 2): 62.83, (0x2001, 3): 1000.0, (0x2001, 4): 2000.0}


def test_program_run_end_to_end(b: Bench) -> None:
    node = b.node
    for obj, value in PAPER_FF.items():
        set_raw(node, *obj, value)
    table = smooth_move(2000.0, 1000)
    start = sdo_raw(node, 0x6064)
    rec = run_program(b, table)
    n = len(table)
    assert rec.shape == (n, 5) and rec.dtype == np.float32
    assert sdo_raw(node, 0x2011, 3) == n
    assert sdo_raw(node, 0x2011, 4) == n
    demand, actual, velocity, command, current = rec.T
    assert_allclose(demand, start + table / LSB, atol=1e-3)
    # position actual follows the demand: with matching feedforward within a few counts
    assert np.max(np.abs(actual - demand)) < 5.0
    assert_allclose(velocity[1:], np.diff(actual) * CONFIG.fs_hz, rtol=1e-4, atol=1.0)
    assert np.max(np.abs(command)) <= CONFIG.current_limit_a * CONFIG.current_counts_per_a
    assert np.all(np.isfinite(current))
    # the demand holds the last entry, the drive reports standing there
    assert abs(sdo_raw(node, 0x6064) - (start + 2000)) < 5
    assert node.statusword & 0x0400  # target reached


def test_position_follows_with_pid_only(b: Bench) -> None:
    table = smooth_move(2000.0, 1000)
    demand, actual = run_program(b, table, channels=0b00011).T
    assert np.corrcoef(demand, actual)[0, 1] > 0.9
    assert actual[-1] - actual[0] > 0.5 * 2000


def test_recording_subset_of_channels_and_shorter_length(b: Bench) -> None:
    table = smooth_move(500.0, 400)
    rec = run_program(b, table, channels=0b00110, length=150)
    assert rec.shape == (150, 2)  # position actual, velocity actual
    assert sdo_raw(b.node, 0x2011, 4) == len(table)  # the program ran to its end


def test_recording_does_not_depend_on_how_the_host_polls() -> None:
    """The host's requests come at other times (every ms or every 40 ms of world time): the
    loop computes the same ticks, so the recording is the same to the byte."""
    table = smooth_move(3000.0, 1500)
    recordings = []
    for poll_s in (0.001, 0.04):

        def poll(
            world: World, predicate: Callable[[], bool], timeout_s: float, dt_s: float = poll_s
        ) -> None:
            deadline = world.clock.now() + timeout_s
            while not predicate() and world.clock.now() < deadline:
                world.clock.sleep(dt_s)

        recordings.append(_play_with(table, poll))
    assert recordings[0] == recordings[1]


def _play_with(table: np.ndarray, poll: Callable[..., None]) -> bytes:
    with bench() as b:
        node = b.node
        download_table(node, table)
        for sub, value in ((1, 0x1F), (2, len(table)), (3, 1), (4, 1)):
            set_raw(node, 0x2020, sub, value)
        enable(node)
        set_raw(node, 0x2011, 1, 1)
        poll(b.world, lambda: sdo_raw(node, 0x2011, 2) != 1, 10.0)
        assert sdo_raw(node, 0x2011, 2) == 2
        with node.sdo.open(0x2021, 0, "rb", block_transfer=True) as f:
            return f.read()


def test_a_program_plays_in_world_time(b: Bench) -> None:
    """Its speed is a benchmark (bench/sim_world_speed.py); here: it finishes in world time."""
    table = smooth_move(20_000.0, 12_300)  # 5 s of world time
    download_table(b.node, table)
    enable(b.node)
    set_raw(b.node, 0x2011, 1, 1)
    b.world.clock.sleep(len(table) / CONFIG.fs_hz + 0.001)
    assert sdo_raw(b.node, 0x2011, 2) == 2


def test_realtime_world_runs_programs_at_the_wall_clock() -> None:
    with bench("realtime") as b:
        node = b.node
        table = smooth_move(100.0, 300)  # 0.2 s
        download_table(node, table)
        enable(node)
        t0 = time.perf_counter()
        set_raw(node, 0x2011, 1, 1)
        assert sdo_raw(node, 0x2011, 2) == 1
        assert sdo_raw(node, 0x2011, 1) == 1
        assert not node.statusword & 0x0400  # moving: target not reached
        b.wait_for(lambda: sdo_raw(node, 0x2011, 2) == 2)
        assert time.perf_counter() - t0 >= 0.95 * len(table) / CONFIG.fs_hz
        # stop: status 3
        set_raw(node, 0x2011, 1, 1)
        set_raw(node, 0x2011, 1, 0)
        assert sdo_raw(node, 0x2011, 2) == 3
        assert sdo_raw(node, 0x2011, 4) < len(table)


def test_recorder_disarm_clears(b: Bench) -> None:
    run_program(b, smooth_move(100.0, 50))
    assert sdo_raw(b.node, 0x2020, 6) == 250
    set_raw(b.node, 0x2020, 4, 0)
    assert sdo_raw(b.node, 0x2020, 5) == 0
    assert sdo_raw(b.node, 0x2020, 6) == 0
    with pytest.raises(SdoAbortedError) as err:
        b.node.sdo.upload(0x2021, 0)
    assert err.value.code == 0x08000024  # no data


# ------------------------------------------------------------------ store, power cycle
def test_store_survives_power_cycle() -> None:
    with bench(options=DriveOptions(store_time_s=0.0)) as b:  # canopen's client waits really
        _store_survives_power_cycle(b)


def _store_survives_power_cycle(b: Bench) -> None:
    node = b.node
    set_raw(node, 0x2000, 1, 1.5)
    set_raw(node, 0x2001, 1, 1234.0)
    with pytest.raises(SdoAbortedError) as err:
        set_raw(node, 0x1010, 1, 0x12345678)
    assert err.value.code == 0x08000020
    set_raw(node, 0x1010, 1, SAVE_SIGNATURE)
    assert sdo_raw(node, 0x1010, 1) == 1
    set_raw(node, 0x2000, 1, 2.0)  # not stored
    set_raw(node, 0x2020, 2, 1234)  # not a stored parameter
    download_table(node, np.zeros(10, dtype="<i4"))
    enable(node)
    b.frames()
    b.drive.power_cycle()
    assert [bytes(m.data) for m in b.frames()] == [b"\x00"]  # boot-up (0x701)
    assert sdo_raw(node, 0x2000, 1) == 1.5
    assert sdo_raw(node, 0x2001, 1) == 1234.0
    assert sdo_raw(node, 0x2020, 2) == CONFIG.recorder_max_samples
    assert sdo_raw(node, 0x2011, 3) == 0
    assert node.state == "SWITCH ON DISABLED"


def test_nmt_reset_node_is_a_power_cycle(b: Bench) -> None:
    node = b.node
    set_raw(node, 0x2001, 4, 55.0)  # not stored
    node.nmt.state = "OPERATIONAL"
    b.frames()
    node.nmt.send_command(0x81)
    assert [bytes(m.data) for m in b.frames() if m.arbitration_id == 0x701] == [b"\x00"]
    assert sdo_raw(node, 0x2001, 4) == 0.0


def test_close_takes_the_drive_off_the_world() -> None:
    with bench() as b:
        download_table(b.node, smooth_move(100.0, 5_000))
        enable(b.node)
        set_raw(b.node, 0x2011, 1, 1)
        drive = b.drive
        drive.close()
        assert drive.world is None and not drive.node.has_network()
        cycles = drive.axis.cycle
        b.world.clock.sleep(0.1)  # the world goes on without it
        assert drive.axis.cycle == cycles
        with pytest.raises(canopen.SdoCommunicationError):
            b.node.sdo.RESPONSE_TIMEOUT = 0.05
            sdo_raw(b.node, 0x2011, 2)


def test_context_manager_and_from_profile() -> None:
    with SimDrive.from_profile(PROFILE, seed=3) as drive:
        assert drive.node.id == NODE_ID
        assert drive.axis.kp == CONFIG.kp
    assert struct.calcsize("<f") == 4
