"""CiA 402 / CiA 301 objects of the simulated drive beyond the state machine, checked against the
physics and the clock: current in per mille of 0x6075, the 0x6073 limit, following-error time out,
position and speed limits, heartbeat producer and consumer, the watchdog in world time, and the
table path being the same axis as before plus the cycles it holds before a program starts.
"""

from __future__ import annotations

import dataclasses
import struct

import can
import numpy as np
import pytest
from numpy.testing import assert_allclose

from canfftune_sim.axis import SimAxis
from canfftune_sim.options import DriveOptions

from .csp_bench import csp_bench
from .test_node import (
    CONFIG,
    LSB,
    Bench,
    bench,
    download_table,
    enable,
    sdo_raw,
    set_raw,
    smooth_move,
)

KT, KDT = CONFIG.kt_nm_per_a, CONFIG.current_counts_per_a
P = 0.002


def _settle(b: Bench, s: float = 2.0) -> None:
    b.world.clock.sleep(s)


NO_FRICTION = dataclasses.replace(CONFIG, mf_nm=0.0)


def test_current_and_torque_actual_are_per_mille_of_the_rated_values() -> None:
    """Holding against Ma = 1 N·m: 2 A = 200 per mille of 10 A; 1 N·m = 200 per mille of 5."""
    with bench(config=NO_FRICTION) as b:
        assert sdo_raw(b.node, 0x6075) == 10_000 and sdo_raw(b.node, 0x6076) == 5000
        enable(b.node)
        _settle(b, 10.0)  # the integrator takes over the load
        i_counts = b.drive.axis.current_counts
        assert_allclose(i_counts / KDT, CONFIG.ma_nm / KT, rtol=1e-3)  # the axis holds
        assert sdo_raw(b.node, 0x6078) == round(i_counts / KDT / 10.0 * 1000)
        assert sdo_raw(b.node, 0x6078) == 200
        assert sdo_raw(b.node, 0x6077) == 200
        set_raw(b.node, 0x6075, 0, 4000)  # 4 A rated: 2 A is 500 per mille
        assert sdo_raw(b.node, 0x6078) == 500


def test_recorder_current_stays_in_current_counts() -> None:
    with bench(config=NO_FRICTION) as b:
        table = np.zeros(200, dtype="<i4")
        download_table(b.node, table)
        for sub, value in ((1, 0x10), (2, 200), (3, 1), (4, 1)):
            set_raw(b.node, 0x2020, sub, value)
        enable(b.node)
        _settle(b, 10.0)
        set_raw(b.node, 0x2011, 1, 1)
        _settle(b, 0.1)
        with b.node.sdo.open(0x2021, 0, "rb", block_transfer=True) as f:
            current = np.frombuffer(f.read(), dtype="<f4")
        assert_allclose(current, CONFIG.ma_nm / KT * KDT, rtol=2e-3)  # 2000 counts, not 200


def test_max_current_limits_the_command() -> None:
    with bench() as b:
        set_raw(b.node, 0x6073, 0, 500)  # 500 per mille of 10 A = 5 A
        assert b.drive.axis.current_limit_counts == 5000
        assert sdo_raw(b.node, 0x2002, 1) == 30_000  # the manufacturer limit is unchanged
        table = np.full(500, 2000 * LSB, dtype="<i4")  # a 2000-count step
        download_table(b.node, table)
        for sub, value in ((1, 0x08), (2, 500), (3, 1), (4, 1)):
            set_raw(b.node, 0x2020, sub, value)
        enable(b.node)
        set_raw(b.node, 0x2011, 1, 1)
        b.world.clock.sleep(0.3)
        with b.node.sdo.open(0x2021, 0, "rb", block_transfer=True) as f:
            command = np.frombuffer(f.read(), dtype="<f4")
        assert np.max(np.abs(command)) == 5000  # saturated at the 0x6073 limit
        set_raw(b.node, 0x2002, 1, 3000.0)  # the lower of the two limits
        assert b.drive.axis.current_limit_counts == 3000


@pytest.mark.parametrize("timeout_ms", [0, 10])
def test_following_error_time_out(timeout_ms: int) -> None:
    """|e| beyond 0x6065 for longer than 0x6066: fault 0x8611 + EMCY, not before."""
    with bench() as b:
        set_raw(b.node, 0x6065, 0, 20)
        set_raw(b.node, 0x6066, 0, timeout_ms)
        download_table(b.node, np.full(200, 200 * LSB, dtype="<i4"))  # below 0x607F
        enable(b.node)
        b.monitor.take()
        set_raw(b.node, 0x2011, 1, 1)
        b.wait_for(lambda: sdo_raw(b.node, 0x6041) & 0x08 != 0, timeout_s=1.0)
        frames = b.monitor.take()
        start = next(m.timestamp for m in frames if bytes(m.data[:5]) == b"\x2f\x11\x20\x01\x01")
        emcy = [m for m in frames if m.arbitration_id == 0x81]
        assert [struct.unpack_from("<H", m.data)[0] for m in emcy] == [0x8611]
        # the step exceeds the window at the first cycle of the program
        delay = emcy[0].timestamp - start
        cycles = timeout_ms * 1e-3 * CONFIG.fs_hz
        assert cycles / CONFIG.fs_hz <= delay < (cycles + 2) / CONFIG.fs_hz


def test_software_position_limits_stop_the_axis() -> None:
    for reaction, state, code in (("fault", 0x08, 0x8612), ("quick_stop", 0x07, 0)):
        with csp_bench(DriveOptions(limit_reaction=reaction)) as b:
            p0 = b.enable()
            b.dl(0x607D, 2, "i", p0 + 300)
            t0 = b.world.now + 0.01
            for k in range(60):
                b.cycle(t0 + k * P, p0 + 10 * k)  # crosses the limit at k = 30
            b.clock.sleep(0.01)
            assert b.state() == state and b.up(0x603F, 0, "H") == code
            demand = b.up(0x6062, 0, "i")
            assert p0 + 300 < demand <= p0 + 310  # stopped at the first demand past it
            if reaction == "quick_stop":
                assert b.up(0x6041, 0, "H") & 0x0800  # internal limit active


def test_max_profile_velocity_and_max_motor_speed() -> None:
    with csp_bench() as b:
        p0 = b.enable()
        b.dl(0x607F, 0, "I", 20_000)  # counts/s: 40 counts per 2 ms
        t0 = b.world.now + 0.01
        for k in range(20):
            b.cycle(t0 + k * P, p0 + 50 * k)  # 25 000 counts/s
        b.clock.sleep(0.01)
        assert b.up(0x603F, 0, "H") == 0x8400
    with csp_bench() as b:
        assert b.up(0x6080, 0, "I") == 4000 and b.up(0x607F, 0, "I") == 666_667
        p0 = b.enable()
        b.dl(0x6080, 0, "I", 60)  # 60 rpm = 10 000 counts/s of velocity actual
        t0 = b.world.now + 0.01
        for k in range(100):
            b.cycle(t0 + k * P, p0 + round(0.5 * k * k))  # accelerates through 10 000/s
        b.clock.sleep(0.01)
        assert b.up(0x603F, 0, "H") == 0x8400
        assert abs(b.drive.axis.velocity_counts_s) == 0  # the brake holds it


def test_heartbeat_is_produced_in_world_time() -> None:
    with bench() as b:
        set_raw(b.node, 0x1017, 0, 10)
        b.monitor.take()
        t0 = b.world.now
        b.world.clock.sleep(0.1)
        beats = [m for m in b.monitor.take() if m.arbitration_id == 0x701]
        assert len(beats) == 10 and {bytes(m.data) for m in beats} == {b"\x7f"}
        gaps = np.diff([t0] + [m.timestamp for m in beats])
        wire = gaps[1:] - 0.010
        assert np.all(np.abs(wire) < 1e-9)  # exactly 10 ms apart
        b.node.nmt.state = "OPERATIONAL"
        b.world.clock.sleep(0.02)
        assert {bytes(m.data) for m in b.monitor.take() if m.arbitration_id == 0x701} == {b"\x05"}


@pytest.mark.parametrize(("option", "state"), [(3, 0x07), (1, 0x08), (2, 0x40), (0, 0x27)])
def test_heartbeat_consumer_acts_when_the_master_goes_silent(option: int, state: int) -> None:
    """0x1016:1 watches node 0x7F every 20 ms; the master stops: EMCY 0x8130 and 0x6007's
    action within the heartbeat time."""
    with bench() as b:
        set_raw(b.node, 0x1016, 1, 0x7F << 16 | 20)
        set_raw(b.node, 0x6007, 0, option)
        enable(b.node)
        bus = b.net.bus
        for _ in range(10):
            bus.send(can.Message(arbitration_id=0x77F, data=b"\x05", is_extended_id=False))
            b.world.clock.sleep(0.01)
        last = b.world.now - 0.01
        assert sdo_raw(b.node, 0x6041) & 0x6F == 0x27  # alive while beating
        b.monitor.take()
        b.world.clock.sleep(0.05)
        emcy = [m for m in b.monitor.take() if m.arbitration_id == 0x81]
        assert struct.unpack_from("<H", emcy[0].data)[0] == 0x8130
        assert emcy[0].timestamp - last == pytest.approx(0.02, abs=2e-4)
        assert sdo_raw(b.node, 0x6041) & 0x6F == state


def test_abort_connection_default_is_fault() -> None:
    with bench() as b:
        assert sdo_raw(b.node, 0x6007) == 1
        assert sdo_raw(b.node, 0x1016, 1) == 0


def test_watchdog_runs_in_world_time() -> None:
    with bench(watchdog_s=0.05) as b:
        enable(b.node)
        t0 = b.world.now
        b.world.clock.sleep(0.2)  # no request for 0.2 s of world time
        assert sdo_raw(b.node, 0x603F) == 0x8130
        faulted = [m for m in b.monitor.take() if m.arbitration_id == 0x81]
        assert faulted[0].timestamp - t0 == pytest.approx(0.05, abs=2e-4)


def test_store_keeps_the_application_parameters() -> None:
    with bench(options=DriveOptions(store_time_s=0.0)) as b:
        set_raw(b.node, 0x6066, 0, 7)
        set_raw(b.node, 0x6073, 0, 1200)
        set_raw(b.node, 0x1010, 1, 0x65766173)
        set_raw(b.node, 0x6073, 0, 900)  # not stored
        b.drive.power_cycle()
        assert sdo_raw(b.node, 0x6066) == 7 and sdo_raw(b.node, 0x6073) == 1200


def test_the_table_path_is_the_old_axis_plus_the_cycles_held_before_the_start() -> None:
    """Same plant, controller and recorder: SimAxis on its own, enabled, holding for as many
    cycles as the drive held between enable and program start, gives the same recording."""
    table = smooth_move(3000.0, 1500)
    with bench() as b:
        drive = b.drive
        drive.preset_gains({"kaff": 7854.0, "kc": 2000.0})
        download_table(b.node, table)
        for sub, value in ((1, 0x1F), (2, len(table)), (3, 1), (4, 1)):
            set_raw(b.node, 0x2020, sub, value)
        marks: dict[str, int] = {}
        real_set_state, real_start = drive.set_state, drive.program.start

        def set_state(state):  # noqa: ANN001, ANN202
            real_set_state(state)
            if drive.axis.enabled:
                marks.setdefault("enabled", drive.axis.cycle)

        def start():  # noqa: ANN202
            marks["start"] = drive.axis.cycle
            real_start()

        drive.set_state, drive.program.start = set_state, start  # type: ignore[method-assign]
        enable(b.node)
        b.world.clock.sleep(0.0123)
        set_raw(b.node, 0x2011, 1, 1)
        b.wait_for(lambda: sdo_raw(b.node, 0x2011, 2) == 2)
        with b.node.sdo.open(0x2021, 0, "rb", block_transfer=True) as f:
            drive_rec = f.read()
    held = marks["start"] - marks["enabled"]
    assert 30 < held < 60  # 12.3 ms and the SDO exchanges in between
    axis = SimAxis(CONFIG)
    axis.kaff, axis.kc = 7854.0, 2000.0
    axis.enabled = True
    axis.advance(held)
    axis.start_program(table, 0x1F, len(table))
    axis.advance(len(table))
    assert axis.recording().tobytes() == drive_rec
