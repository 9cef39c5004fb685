"""Accuracy study: identification error and tracking-error cut over axes x noise x encoders x
methods x seeds, on the simulated drive's axis (sim/, driven directly: no bus, same physics).

Methods:
- ``paper``: as published: the current *command* (no current-loop model), filtered with the
  same zero-phase filter, no low-speed exclusion, raw sign column; gains without lead;
- ``ours``: measured current, exclusion with guard band, filtered sign column, and the
  feedforward lead from the identified current loop.

Prints Markdown tables (mean and standard deviation over seeds of each parameter's relative
error in %, and the tracking-error ratio); ``python bench/accuracy.py > docs/accuracy-run.md``.
``--quick`` runs a smaller matrix.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from canfftune.config.profile import Profile, load_profile
from canfftune.drive.recording import Recording
from canfftune.drive.recording import to_trace as recording_to_trace
from canfftune.drive.units import DriveUnits
from canfftune.identify.current_loop import identify_current_loop
from canfftune.identify.fit import FitSettings
from canfftune.identify.gains import feedforward_gains
from canfftune.planning.trajectory import Trajectory, concatenate
from canfftune.workflow.analysis import fit_settings, identify_trace
from canfftune.workflow.checks import plan_programs
from canfftune.workflow.tracking import tracking_of
from canfftune_sim.axis import SimAxis
from canfftune_sim.config import SimConfig, load_sim_config

ROOT = Path(__file__).resolve().parent.parent
CHANNELS = (
    "position_demand",
    "position_actual",
    "velocity_actual",
    "current_command",
    "current_actual",
)
NOISE_FRACTIONS = (0.0, 0.005, 0.02, 0.05)  # of 10 A
ENCODERS = (10_000, 2**17)
PARAMS = ("J_kgm2", "B_nms_per_rad", "Mf_nm", "Ma_nm")


def axes() -> dict[str, tuple[Profile, SimConfig]]:
    """The axes of the study: shipped profiles plus a light Stribeck axis and a belt axis."""
    paper = load_profile(ROOT / "profiles/paper-axis.toml")
    vertical = load_profile(ROOT / "profiles/vertical-axis.toml")
    pc = load_sim_config(ROOT / "profiles/paper-axis.toml")
    vc = load_sim_config(ROOT / "profiles/vertical-axis.toml")
    light = dataclasses.replace(
        pc,
        j_kgm2=0.0005,
        b_nms_per_rad=0.01,
        mf_nm=0.3,
        ms_nm=0.45,
        stribeck_speed_rad_s=5.0,
        ma_nm=0.2,
        kp=0.375,
        ki_per_s=13.0,
        kd_s=0.2165,
    )
    belt = dataclasses.replace(
        pc,
        j_kgm2=0.002,
        b_nms_per_rad=0.06,
        mf_nm=0.8,
        mf_neg_nm=0.8,
        ma_nm=-0.3,
        kp=1.5,
        ki_per_s=52.0,
        kd_s=0.866,
    )
    return {
        "paper": (paper, pc),
        "vertical": (vertical, vc),
        "light-stribeck": (paper, light),
        "belt": (paper, belt),
    }


def with_encoder(
    profile: Profile, cfg: SimConfig, counts: int, noise_a: float
) -> tuple[Profile, SimConfig]:
    """The same axis with another encoder (PID scaled to keep the loop) and current noise."""
    k = 10_000 / counts
    lsb = 16 if counts > 10_000 else 256
    cfg = dataclasses.replace(
        cfg,
        position_counts_per_rev=counts,
        quantise_encoder=True,
        current_noise_a=noise_a,
        kp=cfg.kp * k,
        ki_per_s=cfg.ki_per_s * k,
        kd_s=cfg.kd_s * k,
        program_lsb_per_count=lsb,
    )
    sc = dataclasses.replace(
        profile.scaling, position_counts_per_rev=float(counts), program_lsb_per_count=float(lsb)
    )
    return dataclasses.replace(profile, scaling=sc), cfg


def play(
    cfg: SimConfig,
    seed: int,
    traj: Trajectory,
    profile: Profile,
    gains: dict[str, float] | None = None,
) -> Recording:
    """Run a trajectory on a freshly enabled simulated axis; the recording in drive units."""
    ax = SimAxis(cfg, seed=seed)
    for name, value in (gains or {}).items():
        setattr(ax, "ff_lead_cycles" if name == "ff_lead" else name, value)
    ax.enabled = True
    rad_to_lsb = cfg.position_counts_per_rev / (2 * math.pi) * cfg.program_lsb_per_count
    table = np.rint((traj.position_rad - traj.position_rad[0]) * rad_to_lsb).astype(np.int32)
    ax.start_program(table, 0x1F, table.size)
    while ax.advance(1000):
        pass
    rec = ax.recording().astype(np.float64)
    return Recording(profile.scaling.fs_hz, {c: rec[:, k] for k, c in enumerate(CHANNELS)})


def to_trace(profile: Profile, rec: Recording) -> Any:
    """The tool's own scaling of a recording to an SI trace (as the drive does, without a bus)."""
    return recording_to_trace(rec, DriveUnits.from_profile(profile), {})


PAPER_METHOD = FitSettings(
    min_speed_rad_s=0.0, guard_s=0.0, current="command", current_loop_tau_s=0.0, filter_sign=False
)


def ours(profile: Profile) -> FitSettings:
    """The tool's own settings for the profile, fitting the measured current."""
    return fit_settings(profile, current="measured")


def one(
    profile: Profile,
    cfg: SimConfig,
    seed: int,
    method: str,
    repeats: int = 1,
    validate: bool = True,
    settings: FitSettings | None = None,
) -> dict[str, float]:
    """Identify one axis once; relative errors [%] and, if ``validate``, the tracking ratio."""
    ident_prog, val_prog = plan_programs(profile, 0.5)
    if repeats > 1:
        ident_prog = concatenate([ident_prog] * repeats)
    trace = to_trace(profile, play(cfg, seed, ident_prog, profile))
    fs = settings or (PAPER_METHOD if method == "paper" else ours(profile))
    out = identify_trace(trace, profile.scaling.kt_nm_per_a, fs)
    truth = {
        "J_kgm2": cfg.j_kgm2,
        "B_nms_per_rad": cfg.b_nms_per_rad,
        "Mf_nm": 0.5 * (cfg.mf_nm + (cfg.mf_neg_nm if cfg.mf_neg_nm is not None else cfg.mf_nm)),
        "Ma_nm": cfg.ma_nm
        + 0.5 * (cfg.mf_nm - (cfg.mf_neg_nm if cfg.mf_neg_nm is not None else cfg.mf_nm)),
    }
    vals = out.ident.values()
    res = {k: 100.0 * (vals[k] / truth[k] - 1.0) if truth[k] else 100.0 * vals[k] for k in PARAMS}
    if validate:
        lead = None
        if method == "ours":
            cl = identify_current_loop(
                trace.columns["current_cmd_a"], trace.columns["current_a"], trace.fs_hz
            )
            lead = cl.lead_s
        units = DriveUnits.from_profile(profile)
        si = feedforward_gains(
            vals["J_kgm2"],
            vals["B_nms_per_rad"],
            vals["Mf_nm"],
            vals["Ma_nm"],
            units.kt_nm_per_a,
            lead_s=lead,
        )
        g = units.drive_gains(si).values()
        before, _ = tracking_of(play(cfg, seed, val_prog, profile))
        after, _ = tracking_of(play(cfg, seed, val_prog, profile, g))
        res["ratio"] = before / after
    return res


def table(rows: list[tuple[str, list[dict[str, float]]]], keys: tuple[str, ...]) -> str:
    head = (
        "| case | "
        + " | ".join(
            f"{k} err % (mean ± sd)" if k != "ratio" else "tracking cut (mean, min)" for k in keys
        )
        + " |"
    )
    lines = [head, "|" + "---|" * (len(keys) + 1)]
    for name, runs in rows:
        cells = []
        for k in keys:
            v = np.array([r[k] for r in runs])
            cells.append(
                f"{v.mean():.0f}x, {v.min():.0f}x"
                if k == "ratio"
                else f"{v.mean():+.3f} ± {v.std(ddof=1) if v.size > 1 else 0:.3f}"
            )
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(quick: bool = False) -> None:
    t0 = time.perf_counter()
    seeds = range(3) if quick else range(8)
    keys = (*PARAMS, "ratio")
    print(
        "## Matrix: axis x current noise x encoder x method "
        f"({len(seeds)} seeds each; errors in %)\n"
    )
    rows = []
    for axis_name, (prof, cfg) in axes().items():
        for enc in ENCODERS[:1] if quick else ENCODERS:
            for noise in NOISE_FRACTIONS[::2] if quick else NOISE_FRACTIONS:
                p, c = with_encoder(prof, cfg, enc, noise * 10.0)
                for method in ("paper", "ours"):
                    runs = [one(p, c, s, method) for s in seeds]
                    rows.append(
                        (f"{axis_name}, {enc} c/rev, noise {noise * 100:g} %, {method}", runs)
                    )
    print(table(rows, keys))

    print("\n## Which step buys what (paper axis, 10 000 c/rev, 2 % noise)\n")
    p, c = with_encoder(*axes()["paper"], 10_000, 0.2)
    base = ours(p)
    variants = {
        "ours": base,
        "command current through the loop model": dataclasses.replace(base, current="command"),
        "raw command current (no loop model)": dataclasses.replace(
            base, current="command", current_loop_tau_s=0.0
        ),
        "no low-speed exclusion": dataclasses.replace(base, min_speed_rad_s=0.0, guard_s=0.0),
        "raw sign column": dataclasses.replace(base, filter_sign=False),
        "cutoff 40 Hz": dataclasses.replace(base, cutoff_hz=40.0),
        "cutoff 200 Hz": dataclasses.replace(base, cutoff_hz=200.0),
        "paper method": PAPER_METHOD,
    }
    rows = [
        (name, [one(p, c, s, "ours", validate=False, settings=st) for s in seeds])
        for name, st in variants.items()
    ]
    print(table(rows, PARAMS))

    print(
        "\n## Program length: repeats of the test program in one recording "
        "(paper axis, 10 000 c/rev, 2 % noise)\n"
    )
    rows = [
        (f"{n} x program", [one(p, c, s, "ours", repeats=n, validate=False) for s in seeds])
        for n in ((1, 2) if quick else (1, 2, 4))
    ]
    print(table(rows, PARAMS))
    print(f"\n(computed in {time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main(quick="--quick" in sys.argv)
