"""Refinement from the tracking error: iterations vs tracking ratio and parameter error.

Part 1 drives the simulated axis directly (sim/, no bus: same plant, controller and recorder
timing as ``tune --sim``) through the tool's own identification, loop response, prediction and
correction (canfftune/workflow/validation.py, canfftune/identify/refine.py), starting from the
identified parameters scaled by a bias (what a biased capture would leave), and applies every
correction step for three iterations regardless of the stop rules, so the convergence shows.
Part 2 runs the real ``canfftune tune --sim`` (default ``--refine``: only while it pays) on the
shipped profiles, with and without an injected bias, and reports what it kept and its wall time.

Part 3 counts false alarms of the checks on the identification over 50 seeded clean noisy
recordings of the shipped test program. ``python bench/refine.py`` prints Markdown tables
(``docs/accuracy.md``); ``--quick`` runs part 1 only.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from accuracy import play, to_trace  # noqa: E402  (the sibling bench's helpers)

from canfftune.config.profile import Profile, load_profile  # noqa: E402
from canfftune.drive.units import DriveUnits  # noqa: E402
from canfftune.identify.refine import correction, predict_error  # noqa: E402
from canfftune.motion.path import trajectory_basis  # noqa: E402
from canfftune.motion.table import table_basis  # noqa: E402
from canfftune.planning.trajectory import Trajectory  # noqa: E402
from canfftune.workflow.analysis import fit_settings, gains_of, identify_trace  # noqa: E402
from canfftune.workflow.checks import plan_programs  # noqa: E402
from canfftune.workflow.validation import GUARD_S, fit_loop, linear_rows  # noqa: E402
from canfftune_sim.config import SimConfig, load_sim_config  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
NAMES = ("J", "B", "Mf", "Ma")


def _lsb(traj: Trajectory, units: DriveUnits) -> np.ndarray:
    return np.rint(units.program_lsb(traj.position_rad - traj.position_rad[0]))


def converge(
    profile: Profile, cfg: SimConfig, bias: tuple[float, ...], seed: int = 1, steps: int = 3
) -> list[dict[str, Any]]:
    """Identify, bias, then validate and correct ``steps`` times: one row per validation."""
    units = DriveUnits.from_profile(profile)
    ident, val = plan_programs(profile, 0.5)
    trace = to_trace(profile, play(cfg, seed, ident, profile))
    out = identify_trace(trace, units.kt_nm_per_a, fit_settings(profile), units, with_lead=True)
    cl = out.current_loop
    assert cl is not None
    params = tuple(e.value * b for e, b in zip(out.ident.estimates, bias, strict=True))
    nominal = trajectory_basis(ident, 0.0, cl)
    loop = fit_loop(trace, nominal, out, units.kt_nm_per_a, params)  # type: ignore[arg-type]
    basis = table_basis(_lsb(val, units), units, cl.lead_s, cl)
    before = play(cfg, seed, val, profile, {})
    e0 = before.channels["position_demand"] - before.channels["position_actual"]
    truth = np.array([cfg.j_kgm2, cfg.b_nms_per_rad, cfg.mf_nm, cfg.ma_nm])
    rows_out = []
    guard = max(1, int(round(GUARD_S * units.fs_hz)))
    for k in range(steps + 1):
        gains = gains_of(params, units, cl, True).values()  # type: ignore[arg-type]
        rec = play(cfg, seed, val, profile, dict(gains))
        err = rec.channels["position_demand"] - rec.channels["position_actual"]
        e = units.position_rad(err)
        pred = predict_error(basis, params, loop.response)  # type: ignore[arg-type]
        c = correction(
            e,
            basis,
            params,  # type: ignore[arg-type]
            loop.response,
            linear_rows(units.position_rad(rec.channels["position_actual"]), basis.moving(), guard),
        )
        rows_out.append(
            {
                "iteration": k,
                "ratio": float(np.max(np.abs(e0)) / np.max(np.abs(err))),
                "peak_counts": float(np.max(np.abs(err))),
                "predicted_counts": float(
                    (np.max(np.abs(pred)) + loop.floor_peak_rad) * units.counts_per_rad
                ),
                "err": (np.array(params) / truth - 1) * 100,
                "significant": c.significant(),
            }
        )
        if k < steps:
            params = tuple(p + d for p, d in zip(params, c.step(), strict=True))
            loop = fit_loop(trace, nominal, out, units.kt_nm_per_a, params)  # type: ignore[arg-type]
    return rows_out


def _case(name: str, **sim: Any) -> tuple[Profile, SimConfig]:
    profile = load_profile(ROOT / "profiles" / f"{name}.toml")
    return profile, dataclasses.replace(load_sim_config(ROOT / "profiles" / f"{name}.toml"), **sim)


CASES = [
    ("paper, noise-free", "paper-axis", {}, (1.0, 1.0, 1.0, 1.0)),
    ("paper, noise-free, J x0.9", "paper-axis", {}, (0.9, 1.0, 1.0, 1.0)),
    ("paper, noise-free, J x0.67", "paper-axis", {}, (0.67, 1.0, 1.0, 1.0)),
    ("paper, noise-free, J x1.1 B x0.95", "paper-axis", {}, (1.1, 0.95, 1.0, 1.0)),
    ("paper, 2 % noise + encoder, J x0.9", "paper-axis-noisy", {}, (0.9, 1.0, 1.0, 1.0)),
    ("vertical, 2 % noise + encoder, J x0.9", "vertical-axis", {}, (0.9, 1.0, 1.0, 1.0)),
]


def part1() -> None:
    print("## Convergence: every correction applied (part 1)\n")
    print("| case | iteration | tracking ratio | peak [counts] | predicted peak [counts] |", end="")
    print(" J err % | B err % | Mf err % | Ma err % | correction beyond 4 σ |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for label, name, sim, bias in CASES:
        profile, cfg = _case(name, **sim)
        for r in converge(profile, cfg, bias):
            errs = " | ".join(f"{v:+.4f}" for v in r["err"])
            print(
                f"| {label} | {r['iteration']} | {r['ratio']:.0f}x | {r['peak_counts']:.3g} | "
                f"{r['predicted_counts']:.3g} | {errs} | {'yes' if r['significant'] else 'no'} |"
            )
    print()


def _tune(name: str, bias: tuple[float, ...] | None, *args: str) -> tuple[dict[str, Any], float]:
    """One in-process ``tune --sim`` (the identification biased by ``bias``), its JSON and
    wall time [s]."""
    import tempfile

    from click.testing import CliRunner

    import canfftune.workflow.run as run_module
    from canfftune.cli import main
    from canfftune.identify.fit import Estimate

    real = run_module.identify_trace

    def biased(*a: Any, **kw: Any) -> Any:
        out = real(*a, **kw)
        if bias is None:
            return out
        ests = [
            Estimate(e.value * s, e.stderr) for e, s in zip(out.ident.estimates, bias, strict=True)
        ]
        ident = dataclasses.replace(
            out.ident, j_kgm2=ests[0], b_nms_per_rad=ests[1], mf_nm=ests[2], ma_nm=ests[3]
        )
        values = tuple(e.value for e in ests)
        return dataclasses.replace(
            out,
            ident=ident,
            gains=gains_of(values, a[3], out.current_loop, out.lead_applied),  # type: ignore[arg-type]
        )

    run_module.identify_trace = biased  # type: ignore[assignment]
    try:
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            r = CliRunner().invoke(
                main,
                [
                    "tune",
                    "--sim",
                    "--profile",
                    f"profiles/{name}.toml",
                    "--out",
                    tmp,
                    "--json",
                    *args,
                ],
            )
            dt = time.perf_counter() - t0
    finally:
        run_module.identify_trace = real
    return json.loads(r.stdout.splitlines()[-1]), dt


def part2() -> None:
    print("## `tune --sim` with the default refinement (part 2)\n")
    print("| profile | injected | iterations | stopped | tracking ratio | predicted |", end="")
    print(" share | J err % | B err % | kept | wall [s] |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for name, bias in [
        ("paper-axis", None),
        ("paper-axis", (0.9, 1.0, 1.0, 1.0)),
        ("paper-axis-noisy", None),
        ("paper-axis-noisy", (0.9, 1.0, 1.0, 1.0)),
        ("vertical-axis", None),
        ("vertical-axis", (0.9, 1.0, 1.0, 1.0)),
    ]:
        doc, dt = _tune(name, bias)
        cfg = load_sim_config(ROOT / "profiles" / f"{name}.toml")
        v = doc.get("validation")
        if v is None:
            print(
                f"| {name} | {bias} | - | {doc['error']['cause']} | | | | | | refused | {dt:.1f} |"
            )
            continue
        used = v["parameters"]
        je = (used["J_kgm2"]["used"] / cfg.j_kgm2 - 1) * 100
        be = (used["B_nms_per_rad"]["used"] / cfg.b_nms_per_rad - 1) * 100
        print(
            f"| {name} | {'J x0.9' if bias else 'none'} | {v['refine']['iterations']} | "
            f"{v['refine']['stopped']} | {v['measured_ratio']:.0f}x | {v['predicted_ratio']:.0f}x "
            f"| {v['share']:.2f} | {je:+.4f} | {be:+.4f} | {'yes' if v['passed'] else 'no'} | "
            f"{dt:.1f} |"
        )
    print()


def part3(runs: int = 50) -> None:
    """False alarms of the checks on the identification: clean recordings of the shipped test
    program, seeded, with current noise and a quantised encoder."""
    print(f"## Checks on clean recordings: {runs} seeds per case (part 3)\n")
    print("| case | false alarms | largest use of a limit (check) |")
    print("|---|---|---|")
    for label, name, sim in [
        ("paper, 2 % noise, 10 000 c/rev", "paper-axis-noisy", {}),
        ("paper, 5 % noise, 10 000 c/rev", "paper-axis-noisy", {"current_noise_a": 0.5}),
        ("vertical, 2 % noise, 10 000 c/rev", "vertical-axis", {}),
    ]:
        profile, cfg = _case(name, **sim)
        units = DriveUnits.from_profile(profile)
        ident, _ = plan_programs(profile, 0.5)
        alarms, worst = 0, (0.0, "")
        for seed in range(runs):
            trace = to_trace(profile, play(cfg, seed, ident, profile))
            out = identify_trace(trace, units.kt_nm_per_a, fit_settings(profile), units)
            alarms += not out.trusted
            for c in out.checks:
                use = c.value / c.limit if c.kind == "max" else c.limit / c.value
                worst = max(worst, (use, c.name))
        print(f"| {label} | {alarms} / {runs} | {worst[0]:.2f} ({worst[1]}) |")
    print()


def main() -> None:
    t0 = time.perf_counter()
    part1()
    if "--quick" not in sys.argv:
        part2()
        part3()
    print(f"(computed in {time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
