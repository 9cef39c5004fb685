"""What a whole `tune --sim` costs on the bit-timed bus, per shipped table profile, before and
after issue 16 (send only what is needed).

    python bench/tune_e2e.py                  # this tree
    python bench/tune_e2e.py --before e20ae3b # also that commit (git archive, a subprocess)
    python bench/tune_e2e.py --cli 5          # also the median wall time of the command line

Per profile and bit rate (500 kbit/s, 1 Mbit/s) one in-process run (virtual time, default seed)
of the table path: frames, payload bytes and wire time as the simulated wire counts them
(``session.bus_stats()``: every frame, boot-up excluded), the motion time (the programs the drive
played: test program + validation move twice), the wall time of the run, and the figures the
tool reports (identification and tracking, to the digits it prints). ``--before REV`` runs the
same measurement on the tool *and* simulated drive of commit REV and prints both tables and the
reported figures that differ. ``--breakdown PROFILE`` (default paper-axis; ``none``: no table)
prints where that profile's bus use at 500 kbit/s goes: per transfer (each download, upload and
program run as the run's progress bars name them) and, for the frames between them, per kind
of frame (SDO, NMT, SYNC, PDO, EMCY, heartbeat), from the simulated wire's frame log.
"""

from __future__ import annotations

import argparse
import bisect
import contextlib
import json
import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PROFILES = ("paper-axis", "paper-axis-designed", "paper-axis-noisy", "vertical-axis")
RATES = (500_000, 1_000_000)


def reported(doc: dict[str, Any]) -> list[str]:
    """The figures the command line prints, formatted as it prints them (cli/render.py)."""
    p, ci = doc["parameters"], doc["ci95"]
    out = [f"{k} {p[k]:.6g} ±{ci[k][1] - p[k]:.2g}" for k in p]
    out += [f"{k} {g['value']:.6g}" for k, g in doc["gains"].items()]
    f = doc["fit"]
    out.append(
        f"R² {f['r2']:.6f}, rms {f['rms_nm']:.4g} N·m, cond {f['cond']:.3g}, samples "
        f"{f['samples']}/{f['samples_excluded']}"
    )
    t = doc["tracking"]
    out.append(
        f"peak {t['peak_before_counts']:.4g} -> {t['peak_after_counts']:.4g} "
        f"({t['ratio']:.3g}x), rms {t['rms_before_counts']:.4g} -> "
        f"{t['rms_after_counts']:.4g}"
    )
    return out


#: the frames outside a transfer, by their COB-ID: (first id, last id, kind)
KINDS = (
    (0x000, 0x000, "NMT"),
    (0x080, 0x080, "SYNC"),
    (0x081, 0x0FF, "EMCY"),
    (0x180, 0x57F, "PDO"),
    (0x580, 0x67F, "SDO"),
    (0x700, 0x77F, "heartbeat / boot-up"),
)
#: the transfers a breakdown names (the run's progress bars); the frames between them are
#: booked by kind
TRANSFERS = ("download ", "upload ", "run ")


def frame_kind(cob_id: int) -> str:
    """The kind of a frame outside a transfer, by its COB-ID."""
    for lo, hi, kind in KINDS:
        if lo <= cob_id <= hi:
            return f"between transfers: {kind}"
    return "between transfers: other"


class PhaseMarks:
    """A quiet reporter that notes the simulated time at which each progress bar starts and
    ends (a transfer: its label), to book the wire's frame log to them afterwards."""

    def __init__(self, now: Any) -> None:
        self.now = now
        self.marks: list[tuple[float, str | None]] = []

    def step(self, text: str) -> None:
        """Say nothing."""

    def progress(self, label: str, total: float, unit: str) -> Any:
        """Mark the start of ``label``."""
        self.marks.append((self.now(), label))
        return lambda done, total: None

    def end_progress(self) -> None:
        """Mark the end of the transfer."""
        self.marks.append((self.now(), None))


def book(frames: list[Any], marks: list[tuple[float, str | None]]) -> list[list[Any]]:
    """Per transfer, then per kind of frame between them: [name, frames, payload bytes, bits]
    of the wire's frame log (start time, sender, message), the transfers in the order they
    first ran. A frame belongs to the last mark before its start (every frame before a mark
    ended by then: the virtual wire runs until quiet)."""
    from canfftune_sim.canbus import frame_bits

    out: dict[str, list[Any]] = {}
    times = [t for t, _ in marks]
    for t, _, msg in frames:
        i = bisect.bisect_right(times, t) - 1
        label = marks[i][1] if i >= 0 else None
        if label is None or not label.startswith(TRANSFERS):
            label = frame_kind(msg.arbitration_id)
        row = out.setdefault(label, [label, 0, 0, 0])
        row[1] += 1
        row[2] += 0 if msg.is_remote_frame else len(msg.data)
        row[3] += frame_bits(msg)
    return sorted(out.values(), key=lambda r: r[0].startswith("between"))


@contextlib.contextmanager
def exact_error(axis: Any) -> Iterator[None]:
    """While active, a recording whose position error the recorder packed into an integer
    format is decoded with the error as REAL32 would have carried it (the simulated axis' own
    samples in float32) instead: the same run, bus and timing, without the format's
    quantisation (``--exact-error``)."""
    import canfftune.motion.table as table_path
    from canfftune.drive.recording import Recording

    real = table_path.decode_recording

    def decode(layout: Any, fs_hz: float, data: bytes) -> Recording:
        rec = real(layout, fs_hz, data)
        kinds = dict(zip(layout.channels, (f.kind for f in layout.formats), strict=True))
        if kinds.get("position_error", "real32") == "real32":
            return rec
        col = list(layout.channels).index("position_error")  # bit order, as the axis keeps them
        exact = axis.samples()[:, col].astype(np.float32).astype(np.float64)
        return Recording(rec.fs_hz, {**rec.channels, "position_error": exact}, rec.valid)

    table_path.decode_recording = decode  # type: ignore[assignment]
    try:
        yield
    finally:
        table_path.decode_recording = real


def measure(root: Path, profile: str, bitrate: int, exact: bool = False) -> dict[str, Any]:
    """One in-process run of ``root/profiles/<profile>.toml`` at ``bitrate``: bus use, motion
    and wall time, and the result document (only APIs that the commit before issue 16 has
    too); ``exact``: with :func:`exact_error`."""
    from canfftune.bus.network import network
    from canfftune.bus.simulated import simulated_bus
    from canfftune.config.profile import load_profile
    from canfftune.drive.drive import Drive
    from canfftune.workflow.checks import plan_programs
    from canfftune.workflow.documents import result_json
    from canfftune.workflow.run import Run, TuneOptions

    path = root / "profiles" / f"{profile}.toml"
    prof = load_profile(path)
    opts_base = TuneOptions(out_dir=Path("."))
    ident, val = plan_programs(prof, opts_base.settle_s, opts_base.repeat)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        with simulated_bus([(path, None)], bitrate=bitrate) as sim:
            start = sim.bus_stats()
            wire = sim.session.world.wire
            logs = hasattr(wire, "start_frames")  # a simulated wire before 31e94d1 keeps none
            if logs:
                wire.start_frames()
            ui = PhaseMarks(sim.clock.now)
            patch = exact_error(sim.session.drives[0].axis) if exact else contextlib.nullcontext()
            with patch, network(sim.config) as net:
                drive = Drive(net, prof, clock=sim.clock)
                opts = TuneOptions(out_dir=Path(tmp), clock=sim.clock)
                res = Run(drive, opts, ui).execute()
            stats = sim.bus_stats()
            phases = book(wire.take_frames(), ui.marks) if logs else []
        wall = time.perf_counter() - t0
    return {
        "frames": stats["frames"] - start["frames"],
        "payload_bytes": stats["payload_bytes"] - start["payload_bytes"],
        "wire_time_s": stats["wire_time_s"] - start["wire_time_s"],
        "motion_s": ident.duration_s + 2 * val.duration_s,
        "wall_s": wall,
        "result": result_json(res),
        "phases": phases,
    }


def measure_all(root: Path, profiles: list[str], exact: bool = False) -> dict[str, dict[str, Any]]:
    """:func:`measure` of each profile at each rate."""
    return {p: {str(r): measure(root, p, r, exact) for r in RATES} for p in profiles}


def cli_median(profile: str, runs: int) -> float:
    """Median wall time [s] of ``canfftune tune --sim`` (a new process each time)."""
    times = []
    for _ in range(runs):
        with tempfile.TemporaryDirectory() as tmp:
            cmd = [
                sys.executable,
                "-m",
                "canfftune",
                "tune",
                "--sim",
                "--profile",
                str(ROOT / "profiles" / f"{profile}.toml"),
                "--out",
                tmp,
                "--json",
            ]
            t0 = time.perf_counter()
            subprocess.run(cmd, check=True, capture_output=True)
            times.append(time.perf_counter() - t0)
    return statistics.median(times)


def measure_commit(rev: str, profiles: list[str]) -> dict[str, dict[str, Any]]:
    """:func:`measure_all` on the tool and simulated drive of commit ``rev`` (git archive into
    a temporary folder, run there in a subprocess)."""
    with tempfile.TemporaryDirectory() as tmp:
        tar = Path(tmp) / "src.tar"
        subprocess.run(["git", "-C", str(ROOT), "archive", "-o", str(tar), rev], check=True)
        src = Path(tmp) / "src"
        with tarfile.open(tar) as t:
            t.extractall(src, filter="data")
        (src / "canfftune_sim").symlink_to(src / "sim", target_is_directory=True)
        env = {**os.environ, "PYTHONPATH": str(src)}
        cmd = [sys.executable, str(Path(__file__).resolve()), "--measure", str(src), *profiles]
        out = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env, cwd=src)
    return dict(json.loads(out.stdout.splitlines()[-1]))


def table(title: str, data: dict[str, dict[str, Any]]) -> None:
    """One line per profile: bus use at both rates, motion and wall time."""
    print(f"\n{title}")
    print(
        f"{'profile':22} {'frames':>7} {'payload B':>10} {'wire 500k':>10} {'wire 1M':>8} "
        f"{'motion':>7} {'wall 500k':>9} {'wall 1M':>8}"
    )
    for p, by_rate in data.items():
        lo, hi = by_rate[str(RATES[0])], by_rate[str(RATES[1])]
        print(
            f"{p:22} {lo['frames']:>7} {lo['payload_bytes']:>10} {lo['wire_time_s']:>9.2f}s "
            f"{hi['wire_time_s']:>7.2f}s {lo['motion_s']:>6.2f}s {lo['wall_s']:>8.2f}s "
            f"{hi['wall_s']:>7.2f}s"
        )


def breakdown(title: str, phases: list[list[Any]]) -> None:
    """Where one run's bus use goes (:func:`book`), with its wire time at both rates."""
    print(f"\n{title}")
    if not phases:
        print("    (that tree's simulated wire keeps no frame log)")
        return
    print(f"{'':48} {'frames':>7} {'payload B':>10} {'wire 500k':>10} {'wire 1M':>8}")
    for name, frames, payload, bits in phases:
        print(
            f"{name:48} {frames:>7} {payload:>10} {bits / RATES[0]:>9.3f}s {bits / RATES[1]:>7.3f}s"
        )
    f, b, n = (sum(r[i] for r in phases) for i in (1, 2, 3))
    print(f"{'total':48} {f:>7} {b:>10} {n / RATES[0]:>9.3f}s {n / RATES[1]:>7.3f}s")


def differing(before: dict[str, dict[str, Any]], after: dict[str, dict[str, Any]]) -> None:
    """The reported figures that differ between two measurements of the same profiles."""
    for p in after:
        for rate in (str(r) for r in RATES):
            b, a = (reported(x[p][rate]["result"]) for x in (before, after))
            pairs = zip(b, a, strict=True)
            diff = [f"{x}  ->  {y}" for x, y in pairs if x != y]
            print(f"{p:22} at {int(rate) // 1000} kbit/s: " + ("; ".join(diff) or "no difference"))


def compare(before: dict[str, dict[str, Any]], after: dict[str, dict[str, Any]]) -> None:
    """Wire time before -> after, and the reported figures that differ (1 Mbit/s runs)."""
    print("\nbefore -> after")
    for p in after:
        if p not in before:
            continue
        b, a = before[p], after[p]
        lo, hi = str(RATES[0]), str(RATES[1])
        print(
            f"{p:22} frames {b[lo]['frames']} -> {a[lo]['frames']}, wire at 500 kbit/s "
            f"{b[lo]['wire_time_s']:.2f} -> {a[lo]['wire_time_s']:.2f} s "
            f"({a[lo]['wire_time_s'] / b[lo]['wire_time_s']:.0%}), wall "
            f"{b[hi]['wall_s']:.2f} -> {a[hi]['wall_s']:.2f} s"
        )
        for rate in (hi, lo):
            for x, y in zip(reported(b[rate]["result"]), reported(a[rate]["result"]), strict=True):
                if x != y:
                    print(f"    at {int(rate) // 1000} kbit/s: {x}  ->  {y}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("profiles", nargs="*", default=list(PROFILES))
    ap.add_argument("--before", metavar="REV", help="also measure commit REV")
    ap.add_argument(
        "--cli",
        type=int,
        default=0,
        metavar="N",
        help="median wall time of N command-line runs of the paper axis",
    )
    ap.add_argument(
        "--breakdown",
        default="paper-axis",
        metavar="PROFILE",
        help="where that profile's bus use goes (none: no table)",
    )
    ap.add_argument(
        "--exact-error",
        action="store_true",
        help="also run this tree with the packed position error decoded as REAL32 would carry "
        "it (same bus and timing): the reported figures the narrow format alone changes",
    )
    ap.add_argument("--measure", metavar="ROOT", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.measure:  # the subprocess of --before: one JSON line
        print(json.dumps(measure_all(Path(args.measure), args.profiles)))
        return
    after = measure_all(ROOT, args.profiles)
    if args.before:
        before = measure_commit(args.before, args.profiles)
        table(f"before ({args.before})", before)
    table("after (this tree)", after)
    if args.before:
        compare(before, after)
    lo = str(RATES[0])
    if args.before and args.breakdown in before:
        breakdown(f"{args.breakdown} before ({args.before})", before[args.breakdown][lo]["phases"])
    if args.breakdown in after:
        breakdown(f"{args.breakdown} after (this tree)", after[args.breakdown][lo]["phases"])
    if args.exact_error:
        print("\nnarrow position error -> the error as REAL32 (same run and timing):")
        differing(after, measure_all(ROOT, args.profiles, exact=True))
    for p, by_rate in after.items():
        print(f"\n{p} (1 Mbit/s) reports:")
        for line in reported(by_rate[str(RATES[1])]["result"]):
            print(f"    {line}")
    if args.cli:
        print(
            f"\ntune --sim paper-axis: median wall {cli_median('paper-axis', args.cli):.2f} s "
            f"of {args.cli} runs"
        )


if __name__ == "__main__":
    main()
