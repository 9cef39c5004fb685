"""Speed of the simulated drive (SimAxis) on the paper's identification program.

The program (docs/method.md): 3 segments, each out and back, 20 ms jerk phases, 50 ms dwell after
each move, 0.1 s rest at the ends: 5 rev at 50 rad/s and 1000 rad/s²; 15 rev at 120 rad/s and
2000 rad/s²; 30 rev at 200 rad/s and 1000 rad/s² (about 6 s, 15 000 cycles at 2500 Hz). Built
here with ruckig (the test extra), never with canfftune's code.

Prints cycles/s and the factor faster than real time (target >= 50x; the CANopen node adds its
own overhead on top), for the clean and the noisy paper profile, with feedforward on, in one
call and in 10 ms chunks (as a paced node would call it). Best of 5.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
from ruckig import InputParameter, Result, Ruckig, Trajectory

from canfftune_sim import SimAxis, load_sim_config

PROFILES = Path(__file__).resolve().parents[1] / "profiles"
SEGMENTS = [  # distance [rev], velocity [rad/s], acceleration [rad/s²], jerk [rad/s³]
    (5.0, 50.0, 1000.0, 50000.0),
    (15.0, 120.0, 2000.0, 100000.0),
    (30.0, 200.0, 1000.0, 50000.0),
]


def move(distance_rad: float, v: float, a: float, j: float, fs: float) -> np.ndarray:
    """Rest-to-rest jerk-limited move sampled at fs, starting at 0 [rad] (first sample 0)."""
    inp = InputParameter(1)
    inp.current_position, inp.current_velocity, inp.current_acceleration = [0.0], [0.0], [0.0]
    inp.target_position, inp.target_velocity, inp.target_acceleration = [distance_rad], [0], [0]
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [v], [a], [j]
    traj = Trajectory(1)
    if Ruckig(1).calculate(inp, traj) != Result.Working:
        raise RuntimeError("ruckig could not plan the move")
    n = math.ceil(traj.duration * fs)
    return np.array([traj.at_time(min(k / fs, traj.duration))[0][0] for k in range(1, n + 1)])


def identification_program(fs: float, counts_per_rev: int) -> np.ndarray:
    """The position demand [counts] of the whole program, one entry per cycle."""
    rest, dwell = int(0.1 * fs), int(0.05 * fs)
    parts = [np.zeros(rest)]
    for rev, v, a, j in SEGMENTS:
        out = move(rev * 2 * math.pi, v, a, j, fs)
        for p in (out, out[-1] - out):  # out and back
            parts += [p, np.full(dwell, p[-1])]
    parts.append(np.zeros(rest))
    return np.concatenate(parts) * counts_per_rev / (2 * math.pi)


def run(profile: str, table: np.ndarray, chunk: int | None) -> float:
    """Seconds to play the table once (enabled, feedforward on, all channels recorded)."""
    cfg = load_sim_config(PROFILES / profile)
    axis = SimAxis(cfg)
    axis.enabled = True
    kdt, kt, kdp, fs = (
        cfg.current_counts_per_a,
        cfg.kt_nm_per_a,
        cfg.position_counts_per_rev,
        cfg.fs_hz,
    )
    axis.kaff = 2 * math.pi * cfg.j_kgm2 * kdt * fs**2 / (kt * kdp)  # docs/method.md
    axis.kb = 2 * math.pi * cfg.b_nms_per_rad * kdt * fs / (kt * kdp)
    axis.kfff, axis.kc = cfg.mf_nm * kdt / kt, cfg.ma_nm * kdt / kt
    t0 = time.perf_counter()
    axis.start_program(table, 0b11111, table.size)
    if chunk is None:
        axis.advance(table.size)
    else:
        while axis.advance(chunk):
            pass
    axis.recording()
    elapsed = time.perf_counter() - t0
    assert axis.program_status == 2 and axis.recording_count == table.size
    return elapsed


def main() -> None:
    cfg = load_sim_config(PROFILES / "paper-axis.toml")
    p = identification_program(cfg.fs_hz, cfg.position_counts_per_rev)
    table = np.round(p * cfg.program_lsb_per_count).astype(np.int32)
    real_s = table.size / cfg.fs_hz
    print(f"identification program: {table.size} cycles = {real_s:.2f} s of drive time")
    print(f"{'profile':<24} {'advance':>10} {'best [ms]':>10} {'cycles/s':>10} {'x real time':>12}")
    for profile in ("paper-axis.toml", "paper-axis-noisy.toml"):
        for chunk in (None, int(0.01 * cfg.fs_hz)):
            best = min(run(profile, table, chunk) for _ in range(5))
            label = "one call" if chunk is None else f"{chunk} cyc"
            print(
                f"{profile:<24} {label:>10} {best * 1e3:>10.1f} {table.size / best:>10.3g}"
                f" {real_s / best:>11.0f}x"
            )


if __name__ == "__main__":
    main()
