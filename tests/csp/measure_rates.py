"""How the capture rate changes the CSP path's accuracy (the table in docs/csp.md).

Not a test (pytest does not collect it): ``python -m tests.csp.measure_rates [--quick]``.
Tunes the paper axis through the CSP path on the simulated drive at several SYNC/capture rates,
clean and noisy (0.2 A current noise, quantised encoder, three seeds), velocity from position
actual or from the drive's 0x606C, with the drive's gains and with torque offsets, and prints
one markdown table row per run (about 10 minutes).
"""

from __future__ import annotations

import dataclasses
import sys
import tempfile
import time
import tomllib
from pathlib import Path

from canfftune.config.profile import profile_from_dict
from canfftune.workflow.run import Run, TuneOptions
from canfftune_sim.config import sim_config_from_dict

from .harness import CSP_PROFILE, OFFSETS_PROFILE, Quiet, bench

RATES = (2500.0, 1250.0, 1000.0, 625.0, 500.0, 250.0)
TRUTH = {"J_kgm2": 0.001, "B_nms_per_rad": 0.02, "Mf_nm": 0.5, "Ma_nm": 1.0}


VELOCITY_TPDOS = [
    {"number": 1, "objects": ["position_actual", "torque_actual", "sync_echo"]},
    {"number": 2, "objects": ["velocity_actual", "statusword", "sync_echo"]},
]


def run(path: Path, rate: float, noisy: bool, seed: int, velocity: str = "position") -> str:
    doc = tomllib.loads(path.read_text())
    doc["csp"]["cycle_hz"] = rate
    if velocity != "position":
        doc["csp"].update(velocity_source=velocity, tpdo=VELOCITY_TPDOS)
    prof = profile_from_dict(doc, str(path))
    if noisy:
        doc["sim"].update(current_noise_a=0.2, quantise_encoder=True)
    doc["sim"]["seed"] = seed
    sim_cfg = sim_config_from_dict(doc, path)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as out, bench(prof, doc) as b:
        assert dataclasses.asdict(b.sim.config) == dataclasses.asdict(sim_cfg)
        res = Run(b.drive, TuneOptions(out_dir=Path(out)), Quiet()).execute()
    wall = time.perf_counter() - t0
    assert res.outcome is not None and res.tracking is not None
    errs = [f"{(res.outcome.ident.values()[k] / v - 1) * 100:+.3f}" for k, v in TRUTH.items()]
    tr = res.tracking
    return (
        f"| {path.stem} | {'noisy' if noisy else 'clean'} | {velocity} | {seed} | {rate:g} | "
        f"{b.sim.cycles_per_sync:g} | {res.outcome.ident.samples_used} | "
        + " | ".join(errs)
        + f" | {tr.peak_before_counts:.0f} | {tr.peak_after_counts:.0f} "
        f"| {tr.ratio:.0f} | {wall:.1f} |"
    )


def main() -> None:
    quick = "--quick" in sys.argv
    seeds = (1,) if quick else (1, 2, 3)
    print(
        "| profile | data | velocity | seed | capture Hz | drive cycles/SYNC | samples used "
        "| J % | B % | Mf % | Ma % | peak before | peak after | cut | wall s |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    variants = [
        (CSP_PROFILE, False, "position", (1,)),
        (CSP_PROFILE, True, "position", seeds),
        (CSP_PROFILE, True, "velocity_actual", seeds),
        (OFFSETS_PROFILE, False, "position", (1,)),
        (OFFSETS_PROFILE, True, "position", (1,)),
    ]
    for path, noisy, velocity, run_seeds in variants:
        for seed in run_seeds:
            for rate in RATES:
                print(run(path, rate, noisy, seed, velocity), flush=True)


if __name__ == "__main__":
    main()
