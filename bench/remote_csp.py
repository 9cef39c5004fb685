"""Cross-process CSP runs: `canfftune sim` serves the free-running CiA 402 drive behind a
python-can-remote hub in one process, `canfftune tune` reaches it in another, in real time with
the host's own timing (no injected jitter: whatever this machine does).

    python bench/remote_csp.py 10                  # 10 runs of profiles/cia402-csp.toml (500 Hz)
    python bench/remote_csp.py 10 --rt-priority 5  # the sim under SCHED_RR (needs the permission)
    python bench/remote_csp.py 10 --cycle-hz 1250  # the profile at another cycle rate

Per run: whether it completed and kept gains, or the one-line reason it stopped; late setpoints
and the largest SYNC period deviation on the wire over its CSP runs (the tool's own count, from
its frames' wire timestamps); the identified J against the simulated axis' 0.001 kg·m²; the
tracking improvement (peak error without / with feedforward); the load average before the run.
Real-time runs depend on the machine's load: note it with the figures.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import re
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
J_TRUE_KGM2 = 0.001


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _wait_for_hub(port: int, sim: subprocess.Popen[bytes], timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
            return
        except OSError:
            if sim.poll() is not None:
                raise RuntimeError("the sim exited before its hub answered") from None
            time.sleep(0.05)
    raise TimeoutError(f"no hub on 127.0.0.1:{port} within {timeout_s:g} s")


def one(profile: Path, rt_priority: int | None, out: Path) -> dict[str, Any]:
    """One served sim and one tune against it; the tune's figures."""
    port = _free_port()
    cmd = [sys.executable, "-m", "canfftune", "sim", "--profile", str(profile)]
    cmd += ["--interface", "remote", "--channel", f"127.0.0.1:{port}"]
    if rt_priority is not None:
        cmd += ["--rt-priority", str(rt_priority)]
    load = os.getloadavg()[0]
    with subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) as sim:
        try:
            _wait_for_hub(port, sim)
            tune = [sys.executable, "-m", "canfftune", "tune", "--profile", str(profile)]
            tune += ["--interface", "remote", "--channel", f"ws://127.0.0.1:{port}/"]
            tune += ["--yes", "--json", "--out", str(out)]
            p = subprocess.run(tune, capture_output=True, text=True, timeout=600, cwd=ROOT)
        finally:
            sim.send_signal(signal.SIGINT)  # serve() returns on Ctrl-C
            with contextlib.suppress(subprocess.TimeoutExpired):
                sim.wait(timeout=10)
            sim.kill()  # nothing once it has exited
    return summarise(p.returncode, p.stdout, p.stderr, load)


def summarise(code: int, stdout: str, stderr: str, load: float) -> dict[str, Any]:
    """The figures of one run from the tool's JSON (and its error line if it stopped)."""
    try:
        doc = json.loads(stdout)
    except json.JSONDecodeError:
        doc = {}
    row: dict[str, Any] = {"load": load, "kept": False, "late": None, "sync_dev_us": None}
    if code != 0 or "error" in doc:
        errors = [ln for ln in stderr.splitlines() if ln.startswith("error:")]
        row["stop"] = errors[-1][len("error: ") :] if errors else f"exit {code}"
        return row
    runs = doc.get("stream") or []
    row["late"] = sum(int(r["late_setpoints"]) for r in runs)
    row["sync_dev_us"] = max((float(r["sync_jitter_max_s"]) for r in runs), default=0.0) * 1e6
    row["j_err_pct"] = (doc["parameters"]["J_kgm2"] / J_TRUE_KGM2 - 1.0) * 100.0
    used = ((doc.get("validation") or {}).get("parameters") or {}).get("J_kgm2", {}).get("used")
    row["j_used_pct"] = math.nan if used is None else (used / J_TRUE_KGM2 - 1.0) * 100.0
    row["ratio"] = doc["tracking"]["ratio"] if doc.get("tracking") else None
    row["kept"] = bool(doc.get("written"))
    row["stop"] = None
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("runs", type=int, nargs="?", default=10, help="number of runs (10)")
    ap.add_argument("--profile", type=Path, default=ROOT / "profiles" / "cia402-csp.toml")
    ap.add_argument("--rt-priority", type=int, default=None, help="the sim's SCHED_RR priority")
    ap.add_argument("--cycle-hz", type=float, default=None, help="the profile's [csp] cycle_hz")
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        profile = args.profile
        if args.cycle_hz is not None:
            profile = Path(tmp) / args.profile.name
            text = args.profile.read_text(encoding="utf-8")
            text, n = re.subn(r"(?m)^cycle_hz = [0-9.]+", f"cycle_hz = {args.cycle_hz}", text)
            if n != 1:
                raise SystemExit(f"{args.profile}: no single cycle_hz line to change")
            profile.write_text(text, encoding="utf-8")
        for i in range(args.runs):
            row = one(profile, args.rt_priority, Path(tmp) / f"run{i}")
            rows.append(row)
            if row["stop"] is None:
                print(
                    f"run {i + 1:2d}: completed, {'kept gains' if row['kept'] else 'no gains kept'}"
                    f", late setpoints {row['late']}, SYNC period max dev "
                    f"{row['sync_dev_us']:.0f} us, J error {row['j_err_pct']:+.2f} % "
                    f"(used {row['j_used_pct']:+.2f} %), "
                    f"improvement {row['ratio']:.1f}x  (load {row['load']:.2f})",
                    flush=True,
                )
            else:
                print(
                    f"run {i + 1:2d}: stopped: {row['stop']}  (load {row['load']:.2f})", flush=True
                )
    done = [r for r in rows if r["stop"] is None]
    print(
        f"\n{args.profile.name}"
        f"{'' if args.cycle_hz is None else f' at {args.cycle_hz:g} Hz'}, "
        f"{args.runs} cross-process runs"
        f"{'' if args.rt_priority is None else f', sim at SCHED_RR {args.rt_priority}'}: "
        f"{len(done)} completed, {sum(r['kept'] for r in done)} kept gains; load average "
        f"{min(r['load'] for r in rows):.2f}-{max(r['load'] for r in rows):.2f}"
    )
    if done:
        late = [r["late"] for r in done]
        j = [r["j_err_pct"] for r in done]
        ju = [r["j_used_pct"] for r in done if r["kept"]]
        ratio = [r["ratio"] for r in done if r["ratio"] is not None]
        print(
            f"completed runs: late setpoints {min(late)}-{max(late)} (median "
            f"{statistics.median(late):g}), J error {min(j):+.2f} .. {max(j):+.2f} % "
            f"(used where kept {min(ju, default=math.nan):+.2f} .. "
            f"{max(ju, default=math.nan):+.2f} %), "
            f"improvement {min(ratio):.1f}-{max(ratio):.1f}x "
            f"(median {statistics.median(ratio):.1f}x)"
        )
    stops: dict[str, int] = {}
    for r in rows:
        if r["stop"] is not None:
            key = r["stop"].split(";")[0].split(":")[0]  # the step
            code = re.search(r"error code (0x[0-9A-Fa-f]{4})", r["stop"])
            why = re.search(r"not trusted: (\w+)", r["stop"])
            key += f", drive fault {code[1]}" if code else f", not trusted: {why[1]}" if why else ""
            stops[key] = stops.get(key, 0) + 1
    for reason, count in sorted(stops.items(), key=lambda kv: -kv[1]):
        print(f"stopped {count}x: {reason}")


if __name__ == "__main__":
    main()
