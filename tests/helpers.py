"""Test data generators (seeded, SI units)."""

from __future__ import annotations

import contextlib
import itertools
import math
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from canfftune.planning.program import Segment, build_program
from canfftune.planning.scurve import MoveLimits

PAPER = {"j": 0.001, "b": 0.02, "mf": 0.5, "ma": 1.0, "kt": 0.5}
FS = 2500.0


def paper_program(fs_hz: float = FS):
    """docs/method.md's identification program (3 out-and-back segments)."""
    segs = [
        Segment(5 * 2 * math.pi, MoveLimits(50.0, 1000.0, 50000.0)),
        Segment(15 * 2 * math.pi, MoveLimits(120.0, 2000.0, 100000.0)),
        Segment(30 * 2 * math.pi, MoveLimits(200.0, 1000.0, 50000.0)),
    ]
    return build_program(segs, fs_hz, dwell_s=0.05, rest_s=0.1)


def model_current(traj, j, b, mf, ma, kt):
    """Current [A] that satisfies the model equation exactly on the trajectory."""
    w, a = traj.velocity_rad_s, traj.acceleration_rad_s2
    return (j * a + b * w + mf * np.sign(w) + ma) / kt


def smooth_velocity(fs_hz: float = FS, seed: int = 0):
    """A smooth (C^3) velocity profile [rad/s] with plateaus at several speeds and reversals,
    and its exact derivative [rad/s²]: septic smoothstep ramps between random plateau speeds."""
    rng = np.random.default_rng(seed)
    levels = [0.0]
    for _ in range(6):
        levels += [rng.uniform(20, 200), 0.0, -rng.uniform(20, 200), 0.0]
    ramp_s, hold_s = 0.12, 0.25
    n_ramp, n_hold = int(ramp_s * fs_hz), int(hold_s * fs_hz)
    w_parts, a_parts = [np.zeros(n_hold)], [np.zeros(n_hold)]
    for v0, v1 in zip(levels[:-1], levels[1:], strict=True):
        x = np.arange(n_ramp) / n_ramp
        s = x**4 * (35 - 84 * x + 70 * x**2 - 20 * x**3)
        ds = 140 * x**3 * (1 - x) ** 3 / ramp_s
        w_parts += [v0 + (v1 - v0) * s, np.full(n_hold, v1)]
        a_parts += [(v1 - v0) * ds, np.zeros(n_hold)]
    return np.concatenate(w_parts), np.concatenate(a_parts)


def run_dir(parent) -> Path:
    """The one run folder a command made in ``parent`` (each run makes its own)."""
    runs = [p for p in Path(parent).iterdir() if p.is_dir()]
    assert len(runs) == 1, runs
    return runs[0]


def sim_truth(profile_path) -> dict[str, float]:
    """The simulated axis' true J, B, Mf, Ma (the profile's [sim] table), JSON key names."""
    from canfftune_sim.config import load_sim_config

    c = load_sim_config(profile_path)
    return {
        "J_kgm2": c.j_kgm2,
        "B_nms_per_rad": c.b_nms_per_rad,
        "Mf_nm": c.mf_nm,
        "Ma_nm": c.ma_nm,
    }


@contextlib.contextmanager
def drive_on_bus(profile: Path, gains: dict[str, float]) -> Iterator[tuple[Any, str]]:
    """The profile's simulated drive with ``gains`` stored (the sim's names), running in real
    time behind a python-can virtual bus of its own, as a real drive on a real bus: (the drive,
    the channel) for the command line's ``--interface virtual --channel``."""
    import can

    from canfftune_sim.session import SimSession

    channel = f"cli-test-{uuid.uuid4().hex[:10]}"
    with SimSession.from_profile(profile, mode="realtime", timing="ideal") as session:
        session.drive.preset_gains(gains)
        bus = can.Bus(interface="virtual", channel=channel)
        try:
            session.world.gateway(bus)
            yield session.drive, channel
        finally:
            session.close()
            bus.shutdown()


class PreemptedClocks:
    """Clocks whose thread loses the CPU for 5 ms right after its first read of either clock;
    the wall clock is 1000 s ahead of the monotonic one."""

    def __init__(self) -> None:
        self.t = 10.0
        self.reads = itertools.count()

    def _read(self) -> float:
        self.t += 1e-7
        if next(self.reads) == 1:
            self.t += 5e-3  # the preemption after the first read
        return self.t

    def monotonic(self) -> float:
        return self._read()

    def time(self) -> float:
        return self._read() + 1000.0
