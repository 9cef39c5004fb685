"""Ctrl-C (KeyboardInterrupt) anywhere in a run: the rollback stops the axis at once (the quick
stop is the next command the drive gets, before any further poll), also if Ctrl-C is pressed
again during the rollback; the CLI says so in one line and exits 130."""

from __future__ import annotations

import pytest
from click.testing import CliRunner

from canfftune.bus.clock import Clock
from canfftune.cli import main
from canfftune.drive.cia402 import Controlword
from canfftune.drive.drive import Drive
from canfftune.drive.table import ProgramTable
from canfftune_sim.faults import Abort, FaultPlan
from canfftune_sim.session import SimSession
from tests.helpers import run_dir

from .harness import check_guarantees, run


def _interrupt_on_call(obj: object, name: str, nth: int) -> None:
    """Make ``obj.name`` raise KeyboardInterrupt on its ``nth`` call (instead of the SDO)."""
    real = getattr(obj, name)
    calls = [0]

    def wrapped(*a, **kw):
        calls[0] += 1
        if calls[0] == nth:
            raise KeyboardInterrupt
        return real(*a, **kw)

    setattr(obj, name, wrapped)


def _after_last(requests, op, index, sub):
    """The drive's requests after the last ``op`` of ``index:sub``."""
    reqs = list(requests)
    last = max(i for i, r in enumerate(reqs) if r[:3] == (op, index, sub))
    return reqs[last + 1 :]


def test_ctrl_c_in_a_status_poll_quick_stops_before_the_next_poll(tmp_path):
    out = run(
        None, tmp_path, patch=lambda d, r: _interrupt_on_call(r.path.table, "program_status", 2)
    )
    check_guarantees(out, "Ctrl-C during the motion (in a poll, between polls, twice)")
    # the first program polled is the probe move's
    assert out.exit_code == 130 and "probe failed: interrupted" in out.line, out.line
    after = _after_last(out.sim.requests, "read", 0x2011, 2)  # the last poll that got through
    values = [r for r in after if r[0] == "value"]
    assert values[0][1:] == (0x6040, 0, Controlword.QUICK_STOP), (
        after
    )  # the first command: quick stop
    assert ("read", 0x2011, 2, None) not in after  # no poll in between


class _InterruptingClock:
    """The simulation's clock, but the second wait between polls is a Ctrl-C."""

    def __init__(self) -> None:
        self.waits = 0
        self.inner: Clock | None = None

    def wrap(self, inner: Clock) -> _InterruptingClock:
        self.inner = inner
        return self

    def now(self) -> float:
        if self.inner is None:
            raise RuntimeError("not wrapped")
        return self.inner.now()

    def sleep_until(self, t: float) -> None:
        self.waits += 1
        if self.waits == 2:
            raise KeyboardInterrupt
        if self.inner is None:
            raise RuntimeError("not wrapped")
        self.inner.sleep_until(t)


def test_ctrl_c_between_polls(tmp_path):
    clock = _InterruptingClock()
    out = run(None, tmp_path, clock=clock.wrap)
    check_guarantees(out, "Ctrl-C during the motion (in a poll, between polls, twice)")
    assert clock.waits == 2 and out.exit_code == 130, out.line
    assert "failed: interrupted" in out.line, out.line


def test_ctrl_c_again_during_the_rollback(tmp_path):
    def patch(d: Drive, r) -> None:  # noqa: ANN001
        _interrupt_on_call(r.path.table, "program_status", 2)
        _interrupt_on_call(d, "quick_stop", 1)  # the second Ctrl-C hits the quick stop

    out = run(None, tmp_path, patch=patch)
    check_guarantees(out, "Ctrl-C during the motion (in a poll, between polls, twice)")
    assert (
        out.exit_code == 130 and "drive left READY TO SWITCH ON, old gains restored" in out.line
    ), out.line


class _InterruptingUI:
    """A reporter whose progress callback raises KeyboardInterrupt half-way through the
    ``label`` transfer."""

    def __init__(self, label: str) -> None:
        self.label = label

    def step(self, text: str) -> None: ...

    def progress(self, label, total, unit):  # noqa: ANN001
        def cb(done, total):  # noqa: ANN001
            if label.startswith(self.label) and done >= total / 2:
                raise KeyboardInterrupt

        return cb

    def end_progress(self) -> None: ...


@pytest.mark.parametrize("label", ["download test program", "upload test program"])
def test_ctrl_c_in_a_block_transfer(tmp_path, label):
    out = run(None, tmp_path, patch=lambda d, r: setattr(r, "ui", _InterruptingUI(label)))
    check_guarantees(out, "Ctrl-C in a block transfer (download, upload)")
    assert out.exit_code == 130 and "excite failed: interrupted" in out.line, out.line
    assert "old gains restored" in out.line  # the drive dropped the half transfer


def _cli_with(monkeypatch, plan: FaultPlan, *args: str):
    """`canfftune tune --sim` on the paper axis with ``plan`` injected into its drive."""
    made: list[SimSession] = []
    real = SimSession.__init__

    def init(self, axes, **kwargs):  # noqa: ANN001, ANN003
        real(self, axes, **{**kwargs, "faults": plan})
        made.append(self)

    monkeypatch.setattr(SimSession, "__init__", init)
    r = CliRunner().invoke(main, ["tune", "--sim", "--profile", "profiles/paper-axis.toml", *args])
    return r, made[0].drive


def test_cli_one_line_exit_1_and_the_drive_left_safe(tmp_path, monkeypatch):
    r, sim = _cli_with(
        monkeypatch, FaultPlan(aborts=(Abort(0x2021, 0, "read"),)), "--out", str(tmp_path)
    )
    assert r.exit_code == 1 and "Traceback" not in r.stderr
    errors = [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1, r.stderr
    assert errors[0].startswith("error: probe failed: SDO abort 0x06060000")  # its upload
    # quick stop from Operation Enabled, then disable voltage: Switch On Disabled
    assert (
        "recorder_data (0x2021:0); drive left SWITCH ON DISABLED, old gains restored" in errors[0]
    )
    assert sim.state.name == "SWITCH_ON_DISABLED" and (run_dir(tmp_path) / "backup.json").exists()


def test_cli_ctrl_c_exits_130(tmp_path, monkeypatch):
    real = ProgramTable.program_status
    calls = [0]

    def poll(self):  # noqa: ANN001
        calls[0] += 1
        if calls[0] == 2:
            raise KeyboardInterrupt
        return real(self)

    monkeypatch.setattr(ProgramTable, "program_status", poll)
    r, sim = _cli_with(monkeypatch, FaultPlan(), "--out", str(tmp_path))
    assert r.exit_code == 130, r.stderr
    errors = [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]
    assert errors == [
        "error: probe failed: interrupted; drive left SWITCH ON DISABLED, old gains restored"
    ], r.stderr
    assert sim.state.name == "SWITCH_ON_DISABLED"


def test_a_third_ctrl_c_stops_the_rollback_and_says_what_to_run(tmp_path, monkeypatch):
    from canfftune.workflow import interrupts

    monkeypatch.setattr(interrupts, "abandoned", lambda: True)
    monkeypatch.setattr(interrupts, "presses", lambda: 3)
    out = run(
        None, tmp_path, patch=lambda d, r: _interrupt_on_call(r.path.table, "program_status", 2)
    )
    assert out.exit_code == 130 and out.error is not None
    assert out.error.drive_state == "unknown" and out.error.gains_restored is False
    assert "rollback stopped before 'disable' after 3 Ctrl-C; done: stop" in out.line, out.line
    assert "run canfftune restore" in out.line and "backup.json" in out.line
    assert out.state != "OPERATION_ENABLED"  # the quick stop and the program stop went out


def test_a_second_ctrl_c_while_making_safe_is_only_counted(tmp_path):
    from canfftune.workflow import interrupts

    def patch(d: Drive, r) -> None:  # noqa: ANN001
        real = d.quick_stop

        def quick_stop() -> None:  # the handler fires again: it must not raise now
            interrupts._handler(2, None)
            real()

        _interrupt_on_call(r.path.table, "program_status", 2)
        d.quick_stop = quick_stop  # type: ignore[method-assign]

    with interrupts.handling():
        out = run(None, tmp_path, patch=patch)
    check_guarantees(out)
    assert out.exit_code == 130 and out.line.endswith("old gains restored"), out.line
