"""Ctrl-C (twice, 20 ms apart), SIGTERM and SIGHUP sent to a real `canfftune tune --sim` process
at many moments of the run: it ends with one error line that says the drive is disabled with the
backup's gains back (or untouched), the ``--json`` error object says the same, and no traceback.

The simulated drive lives in the child, so the child reports the final state: the rollback
reads the state back and verifies the gains before it says so. Each signal is sent right after
the child printed the line of the moment (no timing is asserted)."""

from __future__ import annotations

import json
import queue
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

PROFILE = "profiles/paper-axis.toml"
DISABLED = ("READY TO SWITCH ON", "SWITCH ON DISABLED")
#: the steps in the order a run goes through them (the signal may land a step later)
ORDER = (
    "connect",
    "check",
    "backup",
    "probe",
    "excite",
    "capture",
    "identify",
    "validate",
    "write",
)
#: (moment, the stderr line that marks it, the step the run stops at; None: before any step)
MOMENTS = [
    ("importing numpy", r"\|\s+numpy$", None),
    ("importing the simulated drive (bus set-up)", r"\|\s+canfftune_sim\.csp$", None),
    ("connecting", r"connecting to node 1", "connect"),
    ("backing up", r"backing up the gains", "backup"),
    ("zeroing the gains", r"zeroing the feedforward gains", "probe"),
    ("downloading the program", r"test program: downloading", "excite"),
    ("the program runs", r"download test program .*100%", "excite"),
    ("saving the trace", r"saving the trace", "capture"),
    ("identifying", r"identifying the axis", "identify"),
    ("first validation move", r"validation move without feedforward", "validate"),
    ("writing the gains", r"writing the gains and reading them back", "write"),
    ("last validation move", r"validation move with the new feedforward", "validate"),
]


class Child:
    """``canfftune tune --sim --json`` in a subprocess, its stderr read line by line."""

    def __init__(self, out: Path, *, importtime: bool) -> None:
        argv = [sys.executable, *(["-X", "importtime"] if importtime else []), "-m", "canfftune"]
        argv += ["tune", "--sim", "--profile", PROFILE, "--json", "--out", str(out)]
        self.p = subprocess.Popen(
            argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, bufsize=1
        )
        self.lines: queue.Queue[str | None] = queue.Queue()
        self.stderr: list[str] = []
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self) -> None:
        assert self.p.stderr is not None
        for line in self.p.stderr:
            self.stderr.append(line.rstrip("\n"))
            self.lines.put(line.rstrip("\n"))
        self.lines.put(None)

    def wait_for(self, pattern: str, timeout_s: float = 120.0) -> None:
        """Block until a stderr line matches ``pattern`` (fails if the child ends first)."""
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout_s
        while True:
            line = self.lines.get(timeout=max(0.01, deadline - time.monotonic()))
            assert line is not None, f"the child ended before {pattern!r}:\n" + "\n".join(
                self.stderr[-20:]
            )
            if rx.search(line):
                return

    def finish(self) -> tuple[int, dict, list[str]]:
        """Exit code, the JSON document on stdout, the stderr lines (import lines left out)."""
        assert self.p.stdout is not None
        out = self.p.stdout.read()  # stderr is the reader thread's
        self.p.wait(timeout=120)
        self.reader.join(timeout=10)
        self.p.stdout.close()
        lines = [ln for ln in self.stderr if not ln.startswith("import time:") and ln.strip()]
        return self.p.returncode, json.loads(out) if out.strip() else {}, lines


def _check(code: int, doc: dict, lines: list[str], step: str | None, signum: int) -> None:
    assert not any("Traceback" in ln for ln in lines), "\n".join(lines)
    last = lines[-1]
    assert code == 128 + signum, (code, last)
    assert last.startswith("error: ") and "interrupted" in last, last
    if signum != signal.SIGINT:
        assert signal.Signals(signum).name in last, last
    err = doc["error"]
    assert err["exit_code"] == code
    if step is None:  # stopped before the run began: nothing was opened on the drive
        assert err["step"] is None and err["drive_state"] == "untouched", err
        return
    got = err["step"]
    # the gains are written, then validated (and written again for a refinement): a signal
    # after "writing the gains" may land in the validation behind it
    later = ("validate",) if step == "write" else ()
    assert got in ORDER and (ORDER.index(got) >= ORDER.index(step) or got in later), (got, step)
    assert last.startswith(f"error: {got} failed: interrupted"), last
    if err["drive_state"] == "untouched":
        # stopped before the first write (probe: before the gains were zeroed)
        assert got in ("connect", "check", "backup", "probe") and "untouched" in last, last
        assert err["gains_restored"] is None
        return
    assert err["drive_state"] in DISABLED, err
    assert err["gains_restored"] is True, err
    assert last.endswith(f"drive left {err['drive_state']}, old gains restored"), last


@pytest.mark.parametrize("moment,pattern,step", MOMENTS, ids=[m[0] for m in MOMENTS])
def test_ctrl_c_twice_leaves_the_drive_safe_and_says_so(tmp_path, moment, pattern, step):
    child = Child(tmp_path, importtime=pattern.startswith(r"\|"))
    try:
        child.wait_for(pattern)
        child.p.send_signal(signal.SIGINT)
        time.sleep(0.02)  # the second press, 20 ms later (an action, not an assertion)
        child.p.send_signal(signal.SIGINT)
    finally:
        code, doc, lines = child.finish()
    _check(code, doc, lines, step, signal.SIGINT)
    if step not in (None, "connect", "check", "backup"):  # the backup was taken and stays
        backups = list(tmp_path.glob("*/backup.json"))
        assert len(backups) == 1 and json.loads(backups[0].read_text())["objects"]


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP], ids=["SIGTERM", "SIGHUP"])
def test_sigterm_and_sighup_are_handled_like_ctrl_c(tmp_path, signum):
    child = Child(tmp_path, importtime=False)
    try:
        child.wait_for(r"test program: downloading")
        child.p.send_signal(signum)
    finally:
        code, doc, lines = child.finish()
    _check(code, doc, lines, "excite", signum)
