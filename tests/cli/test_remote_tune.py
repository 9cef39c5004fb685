"""Cross-process: `canfftune sim --interface remote` in one process, `canfftune tune
--interface remote` in another (python-can-remote hub on 127.0.0.1)."""

import json
import socket
import subprocess
import sys
import time

import pytest


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


#: what may stop a CSP run whose setpoints travel through Python threads of two processes on a
#: loaded host (no real-time adapter): the drive's speed or following error after setpoints that
#: missed their SYNC or arrived together, or an identification / gains the glitches keep from
#: proving themselves. Never SYNC loss (0x8700): the served world times the SYNC the tool asks
#: for (send_periodic) on its own clock, as an adapter's broadcast manager does. Measured on this
#: shared 2-core machine (bench/remote_csp.py 10): before, 8 of 10 runs stopped by SYNC loss
#: (load 2.8-4.7); now none in 50 runs: at load 1.8-2.8, 5 overspeed 0x8400 (setpoints the loopback
#: delivered together) and 5 refused identifications; with the sim under SCHED_RR at load
#: 0.8-1.9, 1 completed and kept gains, 9 refused by the trust checks, no drive fault; with the
#: demand guard leaving room for a late setpoint (load 0.2-1.6): 3 of 8 kept gains, 2 refused by
#: the proof, 2 by the loop response, 1 by 0x8400. With both CI workers busy, the probe itself
#: came back with 11-18 % of its samples invalid after its three attempts (6 of 6 runs with two
#: busy loops beside them): that stops the run at the probe, naming the share
REALTIME_STOPS = (
    "of its samples are invalid",
    "EMCY 0x8400",
    "EMCY 0x8611",
    "the prediction",
    "not trusted",
)


@pytest.mark.parametrize(
    "profile,tol,cut,realtime",
    [
        ("profiles/paper-axis.toml", 0.005, 50, False),
        # a CSP run that completes keeps what its own proof accepts: with the host's late
        # setpoints in the validations 4.7-50.7x as the drive saw it (bench/remote_csp.py 6)
        ("profiles/cia402-csp.toml", 0.04, 5, True),
    ],
    ids=["table", "cia402-csp"],
)
def test_tune_over_remote_against_sim_in_another_process(tmp_path, profile, tol, cut, realtime):
    """The simulated drive serves a real-time world in its own process (its own clock, the
    bit-timed wire behind a gateway); the tool reaches it as any remote bus, with the host's
    real timing. The table path must complete. The CSP stream needs the host in time every
    SYNC period: it completes with the SYNC on exact deadlines (the world's periodic task: only
    arbitration moves it), or the setpoints' timing stops it and the tool says why in one line
    with the old gains restored (never SYNC loss, never a traceback, never a half-written
    drive)."""
    pytest.importorskip("can_remote")
    port = _free_port()
    sim = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "canfftune",
            "sim",
            "--profile",
            profile,
            "--interface",
            "remote",
            "--channel",
            f"127.0.0.1:{port}",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:  # wait for the hub to accept connections
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
                break
            except OSError:
                assert sim.poll() is None, sim.stdout.read()
                time.sleep(0.05)
        p = subprocess.run(
            [
                sys.executable,
                "-m",
                "canfftune",
                "tune",
                "--profile",
                profile,
                "--interface",
                "remote",
                "--channel",
                f"ws://127.0.0.1:{port}/",
                "--yes",
                "--json",
                "--out",
                str(tmp_path),
            ],
            capture_output=True,
            text=True,
            timeout=180,
        )
        if realtime and p.returncode == 1:
            errors = [ln for ln in p.stderr.splitlines() if ln.startswith("error:")]
            assert len(errors) == 1 and "Traceback" not in p.stderr, p.stderr[-2000:]
            assert any(s in errors[0] for s in REALTIME_STOPS), errors[0]
            assert "old gains restored" in errors[0], errors[0]
            return
        assert p.returncode == 0, p.stderr[-2000:]
        doc = json.loads(p.stdout)
        assert doc["parameters"]["J_kgm2"] == pytest.approx(0.001, rel=tol)
        proof = doc.get("validation") or {}
        if proof.get("judged") == "gains_left":
            # every attempt had a setpoint late while the axis moved: at 200 rad/s one held
            # period is 0.4 rad (637 counts), a spike the drive sees whatever the gains
            # (measured here: 726 counts after 2875 before, 3.96x, with one late setpoint;
            # 541.6x on what the gains left). The proof judged the latter: hold it to that
            assert proof["passed"] and proof["measured_ratio"] >= cut, proof
        else:
            assert doc["tracking"]["ratio"] >= cut
        for run in doc.get("stream", []):  # one 8-byte frame at 1 Mbit/s: ~130 us
            assert run["sync_jitter_max_s"] < 150e-6, run
    finally:
        sim.terminate()
        try:
            sim.wait(timeout=10)
        except subprocess.TimeoutExpired:
            sim.kill()
            sim.wait()
        if sim.stdout:
            sim.stdout.close()
