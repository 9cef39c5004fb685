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


@pytest.mark.parametrize(
    "profile,tol,cut",
    [("profiles/paper-axis.toml", 0.005, 50), ("profiles/cia402-csp.toml", 0.04, 20)],
    ids=["table", "cia402-csp"],
)
def test_tune_over_remote_against_sim_in_another_process(tmp_path, profile, tol, cut):
    """The simulated drive serves a real-time world in its own process (its own clock, the
    bit-timed wire behind a gateway); the tool reaches it as any remote bus, with the host's
    real timing."""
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
        assert p.returncode == 0, p.stderr[-2000:]
        doc = json.loads(p.stdout)
        assert doc["parameters"]["J_kgm2"] == pytest.approx(0.001, rel=tol)
        assert doc["tracking"]["ratio"] >= cut
    finally:
        sim.terminate()
        try:
            sim.wait(timeout=10)
        except subprocess.TimeoutExpired:
            sim.kill()
            sim.wait()
        if sim.stdout:
            sim.stdout.close()
