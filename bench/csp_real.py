"""The CSP path against the free-running simulated standard drive with the measured host timing.

Per capture rate and interpolation: how many runs keep gains, the tracking ratio as the drive
sees it (0x60F4), the SYNC period jitter on the wire, late setpoints and invalid samples, the
planned bus load, and the parameter errors. Prints a Markdown table (docs/csp.md has one).

    python bench/csp_real.py [--runs 5] [--rates 250,500,1250] [--interp linear,parabola]
"""

from __future__ import annotations

import argparse
import math
import statistics
import tempfile
import time
from pathlib import Path

from canfftune.bus.network import BusConfig, network
from canfftune.config.profile import profile_from_dict
from canfftune.config.tables import read_toml
from canfftune.drive.drive import Drive
from canfftune.errors import TuneFailed
from canfftune.motion.path import QuietReporter
from canfftune.workflow.run import Run, TuneOptions
from canfftune_sim.config import sim_config_from_dict
from canfftune_sim.options import DriveOptions
from canfftune_sim.session import INTERFACE, Axis, SimSession

PROFILE = Path(__file__).resolve().parents[1] / "profiles" / "cia402-csp.toml"
TRUTH = {"J_kgm2": 0.001, "B_nms_per_rad": 0.02, "Mf_nm": 0.5, "Ma_nm": 1.0}


def one(rate: float, interp: str, seed: int) -> dict[str, object]:
    doc = read_toml(PROFILE)
    doc["csp"]["cycle_hz"] = rate
    prof = profile_from_dict(doc, str(PROFILE))
    opts = DriveOptions(interpolation=interp)
    axis = Axis(sim_config_from_dict(doc, str(PROFILE)), csp=True)
    with SimSession([axis], timing="measured", seed=seed, options=opts) as s:
        cfg = BusConfig(INTERFACE, s.channel, receive_own_messages=True)
        with network(cfg) as net, tempfile.TemporaryDirectory() as out:
            drive = Drive(net, prof, clock=s.clock)
            run = Run(drive, TuneOptions(out_dir=Path(out), clock=s.clock), QuietReporter())
            t0 = time.perf_counter()
            try:
                res = run.execute()
            except TuneFailed as err:
                return {"kept": False, "error": str(err), "wall_s": time.perf_counter() - t0}
    assert res.outcome is not None and res.tracking is not None
    p = res.outcome.ident.values()
    streams = list(res.stream)
    proof = res.proof
    return {
        "kept": True,
        "ratio": res.tracking.ratio,
        "err": {k: 100 * (p[k] / v - 1) for k, v in TRUTH.items()},
        # the J whose gains stayed (identified, or refined from the tracking error) [%]
        "used_j": 100 * (proof.used.params[0] / TRUTH["J_kgm2"] - 1) if proof else math.nan,
        "iterations": len(proof.trials) - 1 if proof else 0,
        "jitter": max(float(st["sync_jitter_max_s"]) for st in streams),
        "jitter99": max(float(st["sync_jitter_p99_s"]) for st in streams),
        "late": sum(int(st["late_setpoints"]) for st in streams),
        "invalid": sum(int(st["invalid"]) for st in streams),
        "load": (res.budget or {}).get("load"),
        "wall_s": time.perf_counter() - t0,
    }


def _row(rate: float, interp: str, rows: list[dict[str, object]]) -> str:
    kept = [r for r in rows if r["kept"]]
    wall = statistics.median(float(r["wall_s"]) for r in rows)  # type: ignore[arg-type]
    head = f"| {rate:g} Hz | {interp} | {len(kept)}/{len(rows)} |"
    if not kept:
        return head + " - | - | - | - | - | - | - |" + f" {wall:.1f} |"

    def med(key: str) -> float:
        return statistics.median(float(r[key]) for r in kept)  # type: ignore[arg-type]

    errs = " / ".join(
        f"{statistics.median(float(r['err'][k]) for r in kept):+.2f}"  # type: ignore[index]
        for k in TRUTH
    )
    jitter = max(float(r["jitter"]) for r in kept)  # type: ignore[arg-type]
    late = sum(int(r["late"]) for r in kept)  # type: ignore[call-overload]
    invalid = sum(int(r["invalid"]) for r in kept)  # type: ignore[call-overload]
    load = 100 * float(kept[0]["load"])  # type: ignore[arg-type]
    return (
        f"{head} {med('ratio'):.0f}x | {1e6 * med('jitter99'):.0f} / {1e6 * jitter:.0f} | "
        f"{late} | {invalid} | {load:.0f} % | {errs} | {med('used_j'):+.2f} / "
        f"{max(int(r['iterations']) for r in kept)} | {wall:.1f} |"  # type: ignore[call-overload]
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--rates", default="250,500,1250")
    ap.add_argument("--interp", default="linear")
    a = ap.parse_args()
    print(
        "| rate | interpolation | kept gains | tracking ratio (median, drive-side) | SYNC period "
        "jitter p99 / max [µs] | late setpoints | invalid samples | bus load | J / B / Mf / Ma "
        "error [%] (median, identified) | J used [%] (median) / iterations (max) | wall [s] "
        "(median) |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    refused = []
    for rate in (float(r) for r in a.rates.split(",")):
        for interp in a.interp.split(","):
            rows = [one(rate, interp, seed) for seed in range(a.runs)]
            print(_row(rate, interp, rows), flush=True)
            refused += [f"{rate:g} Hz {interp}: {r['error']}" for r in rows if not r["kept"]]
    for line in refused:
        print(f"- refused: {line}")


if __name__ == "__main__":
    main()
