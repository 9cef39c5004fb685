"""The free-running CSP drive, checked from outside: SYNC and RPDO frames sent at known world
times, what comes back on the wire (and the drive's own loop ticks) compared with the model.

Defaults: PLL, SYNC a quarter cycle after the sampling tick, TPDOs 50-150 us after the SYNC,
setpoints at the next SYNC, linear interpolation, hold on a late SYNC, fault after 5 lost SYNC
periods (``sim/README.md``).
"""

from __future__ import annotations

import itertools
import math

import can
import numpy as np
import pytest
from canopen.sdo import SdoAbortedError

from canfftune_sim.canbus import frame_bits
from canfftune_sim.hosttiming import HostTiming, Latency
from canfftune_sim.options import DriveOptions

from .csp_bench import CONFIG, TPDO1, CspBench, Tick, csp_bench

T = 1.0 / CONFIG.fs_hz  # loop cycle, 0.4 ms
P = 0.002  # SYNC period (0x60C2 = 2 ms: 5 loop cycles)
R = 5
#: wire time of an empty SYNC frame at 1 Mbit/s
SYNC_WIRE_S = frame_bits(can.Message(arbitration_id=0x80, data=b"", is_extended_id=False)) / 1e6


def _stream(b: CspBench, targets: list[int], t0: float | None = None) -> float:
    """One target per SYNC period, the first SYNC at ``t0`` (default: 10 ms from now)."""
    t0 = b.world.now + 0.01 if t0 is None else t0
    for k, target in enumerate(targets):
        b.cycle(t0 + k * P, target)
    b.clock.sleep(P)
    return t0


def _last_tick_before(ticks: list[Tick], t: float) -> int:
    return max(i for i, tk in enumerate(ticks) if tk.t <= t + 1e-9)


# --------------------------------------------------------------------------- sampling, timing
@pytest.mark.parametrize("age", [0, 1, 2])
def test_tpdo_carries_the_last_tick_at_or_before_the_sync(age: int) -> None:
    with csp_bench(DriveOptions(tpdo_age_cycles=age)) as b:
        p0 = b.enable()
        _stream(b, [p0 + 20 * k for k in range(60)])  # a ramp: every tick's position differs
        syncs, tpdos = b.syncs(), b.tpdo()
        assert len(tpdos) == len(syncs) == 60
        for ts, (pos, demand) in tpdos[10:]:
            sync = max(s for s in syncs if s < ts)
            i = _last_tick_before(b.ticks, sync) - age
            assert (pos, demand) == (b.ticks[i].position, round(b.ticks[i].demand))
        # locked: the sampling tick is a quarter cycle before the SYNC's arrival
        for sync in syncs[5:]:
            tick = b.ticks[_last_tick_before(b.ticks, sync)]
            assert sync - tick.t == pytest.approx(0.25 * T, abs=1e-6)


def test_tpdos_leave_50_to_150_us_after_the_sync_in_order() -> None:
    with csp_bench(tpdos=((0x6064,), (0x6041, 0x6062))) as b:
        p0 = b.enable()
        _stream(b, [p0] * 200)
        syncs = b.syncs()
        first, second = b.tpdo(1), b.tpdo(2)
        delays = [
            m.timestamp - frame_bits(m) / 1e6 - max(s for s in syncs if s < m.timestamp)
            for m in b.wire.frames(TPDO1)
        ]
        assert 50e-6 <= min(delays) and max(delays) <= 150e-6 + 1e-9
        assert np.std(delays) > 20e-6  # drawn per SYNC (seeded), not fixed
        assert all(t2 > t1 for (t1, _), (t2, _) in zip(first, second, strict=True))


def test_fixed_processing_delay_option() -> None:
    with csp_bench(DriveOptions(tpdo_delay_s=(100e-6, 100e-6))) as b:
        p0 = b.enable()
        _stream(b, [p0] * 20)
        for m, sync in zip(b.wire.frames(TPDO1), b.syncs(), strict=True):
            assert m.timestamp - sync == pytest.approx(100e-6 + frame_bits(m) / 1e6, abs=1e-9)


def test_transmission_type_n_is_every_nth_sync() -> None:
    with csp_bench() as b:
        b.node.nmt.state = "PRE-OPERATIONAL"
        b.dl(0x1800, 1, "I", 0x80000000 | TPDO1)
        b.dl(0x1800, 2, "B", 3)
        b.dl(0x1800, 1, "I", TPDO1)
        b.node.nmt.state = "OPERATIONAL"
        _stream(b, [0] * 30)
        assert len(b.tpdo()) == 10


def test_no_sync_counter_echo_on_a_standard_drive() -> None:
    with csp_bench() as b:
        with pytest.raises(SdoAbortedError) as err:
            b.up(0x2030, 0, "B")
        assert err.value.code == 0x06020000
        with pytest.raises(SdoAbortedError) as err:
            b.up(0x2FF0, 0, "B")  # the lockstep declaration: only on the lockstep simulator
        assert err.value.code == 0x06020000
    with csp_bench(DriveOptions(sync_echo=True), tpdos=((0x6064, 0x2030),)) as b:
        b.enable()
        for k in range(5):
            b.clock.sleep_until(b.world.now + P)
            b.send(0x80, bytes([k + 1]))
        b.clock.sleep(P)
        assert [v[1] for _, v in b.tpdo()] == [1, 2, 3, 4, 5]


# --------------------------------------------------------------------------- setpoints
@pytest.mark.parametrize("extra", [0, 1, 2])
def test_a_setpoint_takes_effect_at_the_next_sync(extra: int) -> None:
    """RPDO k (before SYNC k) is the demand the TPDO after SYNC k + 1 (+ extra) shows."""
    with csp_bench(DriveOptions(rpdo_delay_syncs=extra)) as b:
        p0 = b.enable()
        targets = [p0] * 10 + [p0 + 100] + [p0 + 100] * 10
        _stream(b, targets)
        demands = [v[1] for _, v in b.tpdo()]
        step = 10
        assert demands[step + extra] == p0 and demands[step + 1 + extra] == p0 + 100


def test_linear_interpolation_is_a_staircase_of_velocity() -> None:
    with csp_bench() as b:
        p0 = b.enable()
        targets = [p0 + 2 * k * k for k in range(40)]  # constant acceleration
        t0 = _stream(b, targets)
        moving = [tk for tk in b.ticks if t0 + 5 * P < tk.t < t0 + 35 * P]
        # within a segment of 5 ticks the demand moves by equal steps, the velocity holds
        steps = np.diff([tk.demand for tk in moving])
        vels = [tk.vel for tk in moving]
        segments = [vels[i : i + R] for i in range(0, len(vels) - R, R)]
        assert all(max(s) - min(s) < 1e-9 for s in segments if len(set(s)) <= 2)
        # the velocity steps by a*P once per SYNC period: 4 counts per period = 0.8 per tick
        levels = sorted(set(round(v, 9) for v in vels))
        assert np.allclose(np.diff(levels), 4.0 / R, atol=1e-9)
        assert np.all(steps > 0)


def test_parabola_option_is_smooth() -> None:
    with csp_bench(DriveOptions(interpolation="parabola")) as b:
        p0 = b.enable()
        t0 = _stream(b, [p0 + 2 * k * k for k in range(40)])
        moving = [tk for tk in b.ticks if t0 + 5 * P < tk.t < t0 + 35 * P]
        second = np.diff([tk.demand for tk in moving], 2)
        assert np.allclose(second, 4.0 / R**2, atol=1e-6)  # constant acceleration per tick²


def test_torque_offset_is_held_over_the_sync_period() -> None:
    with csp_bench(rpdo=(0x607A, 0x60B2)) as b:
        p0 = b.enable()
        t0 = b.world.now + 0.01
        for k in range(20):
            b.cycle(t0 + k * P, p0, offset=10 * k)
        b.clock.sleep(P)
        moving = [tk for tk in b.ticks if t0 + 2 * P < tk.t < t0 + 19 * P]
        offsets = [tk.offset for tk in moving]
        runs = [len(list(g)) for _, g in itertools.groupby(offsets)]
        assert set(runs[1:-1]) == {R} and offsets == sorted(offsets)


# --------------------------------------------------------------------------- the clock
def _sync_jitter(median_s: float, seed: int) -> HostTiming:
    return HostTiming(seed, send=Latency(median_s, 0.6))


def test_pll_locks_to_the_average_sync_under_host_jitter() -> None:
    """SYNC sent with host jitter of ~0.2 ms (std; 1.8 ms peak to peak between SYNCs): the
    loop's phase moves by a few us only."""
    with csp_bench(timing=_sync_jitter(200e-6, seed=4), tpdos=((0x6064,),)) as b:
        p0 = b.enable()
        _stream(b, [p0] * 1500)  # 3 s
        syncs = np.array(b.syncs())
        ticks = np.array([tk.t for tk in b.ticks])
        late = ticks[ticks > syncs[1000]]  # the last second
        deviation = np.mod(late - late[0] + T / 2, T) - T / 2
        assert np.ptp(np.diff(syncs)) > 1e-3  # the SYNC itself jitters by more than 1 ms
        assert np.ptp(deviation) < 40e-6  # the loop grid stays within 40 us
        assert abs(b.drive.pll.drift) < 1e-4  # its frequency wanders by < 100 ppm


def test_pll_follows_a_drive_crystal_100_ppm_off() -> None:
    with csp_bench(DriveOptions(clock_ppm=100.0)) as b:
        p0 = b.enable()
        _stream(b, [p0] * 1500)  # 3 s: 300 us of drift without the PLL
        syncs = b.syncs()
        for sync in syncs[-200:]:
            tick = b.ticks[_last_tick_before(b.ticks, sync)]
            assert sync - tick.t == pytest.approx(0.25 * T, abs=5e-6)


def test_without_pll_the_phase_drifts_and_each_sync_restarts_the_segment() -> None:
    with csp_bench(DriveOptions(pll=False, clock_ppm=200.0)) as b:
        p0 = b.enable()
        _stream(b, [p0 + 10 * k for k in range(1500)])
        syncs = b.syncs()
        phases = [sync - b.ticks[_last_tick_before(b.ticks, sync)].t for sync in syncs]
        assert max(phases) - min(phases) > 0.8 * T  # slides through a whole cycle in 3 s
        # still one SYNC of setpoint latency: the demand reaches each target
        demands = [v[1] for _, v in b.tpdo()]
        assert demands[-1] == p0 + 10 * 1498


def test_a_late_sync_does_not_stop_time_the_drive_holds() -> None:
    with csp_bench() as b:
        p0 = b.enable()
        t0 = b.world.now + 0.01
        for k in range(30):
            if k != 15:  # SYNC 15 is 1.5 periods late: it comes with SYNC 16
                b.cycle(t0 + k * P, p0 + 50 * k)
        b.clock.sleep(P)
        gap = [tk for tk in b.ticks if t0 + 15 * P + 0.5 * T < tk.t < t0 + 16 * P]
        held = {round(tk.demand, 9) for tk in gap}
        assert len(held) == 1 and held.pop() == p0 + 50 * 14  # held at the last target
        assert all(tk.vel == 0.0 for tk in gap)
        assert b.drive.interp.missed >= 1 and b.state() == 0x27  # still Operation Enabled


def test_extrapolate_option_keeps_the_velocity_over_a_late_sync() -> None:
    with csp_bench(DriveOptions(late_sync="extrapolate")) as b:
        p0 = b.enable()
        t0 = b.world.now + 0.01
        for k in range(30):
            if k != 15:
                b.cycle(t0 + k * P, p0 + 50 * k)
        b.clock.sleep(P)
        gap = [tk for tk in b.ticks if t0 + 15 * P + 0.5 * T < tk.t < t0 + 16 * P]
        assert all(tk.vel == pytest.approx(50 / R) for tk in gap)


def test_sync_loss_faults_after_five_periods() -> None:
    with csp_bench() as b:
        p0 = b.enable()
        t0 = _stream(b, [p0] * 20)
        b.clock.sleep(0.05)
        last_sync = b.syncs()[-1]
        emcy = b.emcy()
        assert [code for _, code in emcy] == [0x8700]
        assert emcy[0][0] - last_sync == pytest.approx(5 * P, abs=T + 2e-4)
        assert b.state() == 0x08 and b.up(0x603F, 0, "H") == 0x8700
        assert t0 > 0


def test_no_sync_monitoring_while_disabled() -> None:
    with csp_bench() as b:
        _stream(b, [0] * 20)
        b.clock.sleep(0.1)
        assert b.emcy() == [] and b.state() == 0x40


def test_a_period_of_no_whole_loop_cycles_is_refused_at_enable() -> None:
    with csp_bench(period=(1, -3)) as b:  # 1 ms = 2.5 loop cycles
        b.dl(0x6060, 0, "b", 8)
        b.clock.sleep(0.005)
        b.dl(0x6040, 0, "H", 0x06)
        b.dl(0x6040, 0, "H", 0x07)
        with pytest.raises(SdoAbortedError) as err:
            b.dl(0x6040, 0, "H", 0x0F)
        assert err.value.code == 0x08000022


# --------------------------------------------------------------------------- objects
def test_position_demand_and_following_error_are_mappable() -> None:
    with csp_bench(tpdos=((0x6064, 0x6062), (0x60F4,))) as b:
        p0 = b.enable()
        _stream(b, [p0 + 30 * k for k in range(30)])
        for (_, (pos, demand)), (_, (fe,)) in zip(b.tpdo(1), b.tpdo(2), strict=True):
            assert fe == demand - pos


def test_modes_display_follows_after_the_delay() -> None:
    with csp_bench(DriveOptions(mode_switch_delay_s=0.004)) as b:
        t0 = b.world.now
        b.dl(0x6060, 0, "b", 8)
        assert b.up(0x6060, 0, "b") == 8 and b.up(0x6061, 0, "b") == -1
        b.clock.sleep_until(t0 + 0.0035)
        assert b.up(0x6061, 0, "b") == -1
        b.clock.sleep_until(t0 + 0.0045)
        assert b.up(0x6061, 0, "b") == 8


def test_strict_drive_refuses_rpdo_cob_id_bit_30() -> None:
    with csp_bench(operational=False) as b:
        b.dl(0x1400, 1, "I", 0x80000201)
        with pytest.raises(SdoAbortedError) as err:
            b.dl(0x1400, 1, "I", 0x40000201)
        assert err.value.code == 0x06090030
        b.dl(0x1800, 1, "I", 0xC0000181)  # a TPDO's bit 30 is "no RTR": fine
    with csp_bench(DriveOptions(strict=False), operational=False) as b:
        b.dl(0x1400, 1, "I", 0x80000201)
        b.dl(0x1400, 1, "I", 0x40000201)
        assert b.up(0x1400, 1, "I") == 0x00000201


def test_a_drive_without_mode_8() -> None:
    with csp_bench(DriveOptions(supports_csp=False), rpdo=(), tpdos=()) as b:
        assert not b.up(0x6502, 0, "I") & 0x80
        with pytest.raises(SdoAbortedError) as err:
            b.dl(0x6060, 0, "b", 8)
        assert err.value.code == 0x06090030
    with csp_bench(rpdo=(), tpdos=()) as b:
        assert b.up(0x6502, 0, "I") & 0x80


def test_sync_window_drops_late_tpdos() -> None:
    with csp_bench(DriveOptions(tpdo_delay_s=(80e-6, 80e-6))) as b:
        b.dl(0x1007, 0, "I", 60)  # 60 us: the TPDO would leave 80 us after the SYNC
        p0 = b.enable()
        _stream(b, [p0] * 10)
        assert b.tpdo() == [] and b.drive.tpdos.stats["window"] == 10
        b.dl(0x1007, 0, "I", 100)
        _stream(b, [p0] * 10)
        assert len(b.tpdo()) == 10


def test_tpdo_transmit_loss_is_seeded() -> None:
    lost = []
    for _ in range(2):
        with csp_bench(DriveOptions(tpdo_loss=0.1)) as b:
            p0 = b.enable()
            t0 = _stream(b, [p0] * 300)
            got = {round((ts - t0) / P) for ts, _ in b.tpdo()}
            lost.append(sorted(set(range(300)) - got))
    assert lost[0] == lost[1] and 15 < len(lost[0]) < 50


def test_lockstep_declares_itself() -> None:
    with csp_bench(DriveOptions.lockstep_preset(), rpdo=(), tpdos=()) as b:
        assert b.up(0x2FF0, 0, "B") == 1
        assert b.up(0x2030, 0, "B") == 0


def test_lockstep_advances_one_period_per_sync_only() -> None:
    with csp_bench(DriveOptions.lockstep_preset()) as b:
        p0 = b.enable()
        cycles = b.drive.axis.cycle
        b.clock.sleep(0.1)  # no SYNC: no time for the axis
        assert b.drive.axis.cycle == cycles
        for _ in range(4):
            b.cycle(b.world.now + P, p0 + 10)
        b.clock.sleep(0.001)
        assert b.drive.axis.cycle - cycles == 4 * R
        assert math.isfinite(b.tpdo()[-1][0])


def test_communication_cycle_period_0x1006_is_the_period_too() -> None:
    with csp_bench(period=(1, -3)) as b:  # 0x60C2 = 1 ms (2.5 cycles) is overridden ...
        b.dl(0x1006, 0, "I", 2000)  # ... by 0x1006 = 2000 us
        assert b.drive.whole_cycles_per_sync() == R
        p0 = b.enable()
        _stream(b, [p0] * 20)
        b.clock.sleep(0.05)
        emcy = b.emcy()
        assert emcy and emcy[0][1] == 0x8700  # SYNC monitoring uses the same period
        assert emcy[0][0] - b.syncs()[-1] == pytest.approx(5 * P, abs=T + 2e-4)


def test_torque_actual_filtered_option() -> None:
    """A current step seen through 0x6077: instantaneous by default, first-order filtered
    (5 ms) as an option."""
    out = {}
    for tau in (None, 0.005):
        with csp_bench(DriveOptions(torque_filter_s=tau), tpdos=((0x6077,),)) as b:
            p0 = b.enable()
            _stream(b, [p0] * 20 + [p0 + 200] * 30)
            out[tau] = [v[0] for _, v in b.tpdo()]
    raw, filtered = np.array(out[None]), np.array(out[0.005])
    assert np.max(np.abs(raw[10:20] - filtered[10:20])) <= 2  # settled: the same value
    assert np.max(np.abs(np.diff(filtered[20:]))) < np.max(np.abs(np.diff(raw[20:])))
