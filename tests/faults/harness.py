"""One tune run against a simulated drive with injected faults, and the guarantees it must keep.

:func:`run` builds a fast axis (the paper axis at 1 kHz with a quarter of the travel: a whole run
takes well under a second), presets "earlier" gains in the drive (stored, so a reset brings them
back), injects a :class:`~canfftune_sim.faults.FaultPlan`, runs
:class:`canfftune.workflow.run.Run` with small timeouts and returns what happened, read from the
tool *and* from the simulated drive's inside (its state and the gains in force, not what the bus
says). :func:`check_guarantees`
asserts the guarantees of README "Faults and guarantees"; every fault test calls it, and
:data:`SUMMARY` collects the outcomes for the table printed at the end of the session.
"""

from __future__ import annotations

import copy
import json
import threading
import tomllib
from collections import Counter
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import can
import canopen
import numpy as np
import pytest

from canfftune.bus.clock import Clock
from canfftune.bus.network import BusConfig, network
from canfftune.config.profile import Profile, profile_from_dict
from canfftune.drive.drive import Drive
from canfftune.drive.node import DriveNode
from canfftune.errors import TuneFailed
from canfftune.motion.path import QuietReporter
from canfftune.traces.trace import read_trace
from canfftune.workflow.backup import check_against, read_backup, restore_backup
from canfftune.workflow.run import Run, TuneOptions, TuneResult
from canfftune_sim.config import sim_config_from_dict
from canfftune_sim.faults import FaultPlan
from canfftune_sim.node import SimDrive
from canfftune_sim.session import INTERFACE, Axis, SimSession
from canfftune_sim.world import World

ROOT = Path(__file__).resolve().parents[2]
BASE = tomllib.loads((ROOT / "profiles" / "paper-axis.toml").read_text())
#: gains an earlier commissioning left in the drive (stored): the backup must hold these
PRESET = {"kaff": 40.0, "kb": 2.0, "kfff": 100.0, "kc": 500.0, "ff_lead": 1.0}
#: the tool's gain names -> the simulated axis' attributes
SIM_ATTR = {"kaff": "kaff", "kb": "kb", "kfff": "kfff", "kc": "kc", "ff_lead": "ff_lead_cycles"}
#: (table row, outcome) of every injected run of the session
SUMMARY: list[tuple[str, str]] = []


def fast_profile_dict(fs_hz: float = 1000.0, scale: float = 0.25) -> dict[str, Any]:
    d = copy.deepcopy(BASE)
    d["drive"]["name"] = "fast-axis"
    d["scaling"]["fs_hz"] = d["sim"]["fs_hz"] = fs_hz
    d["scaling"]["velocity_delay_s"] = 0.5 / fs_hz
    for seg in d["program"]["segment"]:
        seg["distance_rev"] *= scale
    d["program"]["validation"]["distance_rev"] *= scale
    d["program"]["rest_s"] = 0.05
    return d


FAST = fast_profile_dict()
FAST_PROFILE: Profile = profile_from_dict(FAST, "fast-axis.toml")


Quiet = QuietReporter


@dataclass
class Outcome:
    """What one injected run did: the tool's side and the drive's inside."""

    result: TuneResult | None
    error: TuneFailed | None
    #: the CLI's exit code and its one line for this outcome
    exit_code: int
    line: str
    #: the drive's CiA 402 state and gains (SimAxis names) when the run was over
    state: str
    gains: dict[str, float]
    injected: Counter[str]
    out_dir: Path
    #: True if the gains came back only through `canfftune restore` afterwards
    restored_by_command: bool = False
    sim: SimDrive | None = field(default=None, repr=False)

    @property
    def ok(self) -> bool:
        return self.error is None

    @property
    def step(self) -> str:
        return "-" if self.error is None else self.error.step

    def describe(self) -> str:
        if self.error is None:
            return "completed, new gains verified"
        if self.error.left.startswith("untouched"):
            return f"stopped at {self.step} (exit {self.exit_code}), drive untouched"
        left = "drive disabled" if self.state != "FAULT" else "drive in FAULT"
        gains = (
            "old gains back by `canfftune restore`"
            if self.restored_by_command
            else "old gains restored"
        )
        return f"stopped at {self.step} (exit {self.exit_code}), {left}, {gains}"


def _wait(session: SimSession, cond: Callable[[], bool], timeout_s: float) -> bool:
    """Wait in the simulation's time (the drives act only while simulated time passes)."""
    clock = session.clock
    deadline = clock.now() + timeout_s
    while not cond():
        if clock.now() > deadline:
            return False
        clock.sleep(0.01)
    return True


@contextmanager
def sim_on_bus(
    plan: FaultPlan | None,
    watchdog_s: float | None,
    preset: dict[str, float] | None = None,
) -> Iterator[SimSession]:
    """The fast axis' simulated drive (faults injected) alone on a simulated bus."""
    session = SimSession(
        [Axis(sim_config_from_dict(FAST, "fast-axis.toml"), csp=False)],
        faults=plan,
        watchdog_s=watchdog_s,
        timing="ideal",
    )
    try:
        session.drive.preset_gains(
            {SIM_ATTR[n]: v for n, v in (preset if preset is not None else PRESET).items()}
        )
        yield session
    finally:
        session.close()


@dataclass(frozen=True)
class Settings:
    """How :func:`run` sets up one run: the tool's timeouts [s], the drive's watchdog [s],
    TuneOptions overrides, the gains preset in the drive, a patch of the drive and run before
    it starts, a wrapper of the tool's bus, the profile."""

    sdo_timeout_s: float = 0.15
    state_timeout_s: float = 0.3
    watchdog_s: float | None = 0.5
    opts: dict[str, Any] | None = None
    preset: dict[str, float] | None = None
    patch: Callable[[Drive, Run], None] | None = None
    tool_bus: Callable[[can.BusABC], can.BusABC] | None = None
    profile: Profile = FAST_PROFILE
    #: the clock the run's motion path waits with, made from the simulation's clock
    clock: Callable[[Clock], Clock] | None = None


def run(plan: FaultPlan | None, tmp_path: Path, **settings: Any) -> Outcome:
    """One tune run with ``plan`` injected (``settings``: the fields of :class:`Settings`);
    see the module docstring."""
    st = Settings(**settings)
    sdo_timeout_s, state_timeout_s, watchdog_s = st.sdo_timeout_s, st.state_timeout_s, st.watchdog_s
    opts, preset, patch, tool_bus, profile = st.opts, st.preset, st.patch, st.tool_bus, st.profile
    out_dir = tmp_path / "run"
    with sim_on_bus(plan, watchdog_s, preset) as session:
        sim = session.drive
        channel = session.channel
        result: TuneResult | None = None
        error: TuneFailed | None = None
        cfg = BusConfig(INTERFACE, channel)
        with _tool_network(cfg, tool_bus) as net:
            drive = Drive(
                net,
                profile,
                sdo_timeout_s=sdo_timeout_s,
                retries=2,
                state_timeout_s=state_timeout_s,
                recorder_timeout_s=0.3,
                clock=session.clock,
            )
            clock = session.clock if st.clock is None else st.clock(session.clock)
            tune_opts = TuneOptions(out_dir=out_dir, clock=clock, **(opts or {}))
            tune = Run(drive, tune_opts, Quiet())
            if patch is not None:
                patch(drive, tune)
            try:
                result = tune.execute()
            except TuneFailed as err:
                error = err
        if error is not None and "unknown state" in error.left:
            # the tool could not reach the drive (silent node, lost bus): the drive's own
            # watchdog must remove the torque
            _wait(
                session,
                lambda: sim.state.name not in ("OPERATION_ENABLED", "QUICK_STOP_ACTIVE"),
                10 * (watchdog_s or 0.5),
            )
        restored = False
        if error is not None and "canfftune restore" in error.left:
            # the tool said so: once the node answers again, `canfftune restore` brings the old
            # gains back (that is the guarantee for a node that went away mid-run)
            sim.faults.speak_again()
            _restore(cfg, out_dir / "backup.json", profile, session.clock)
            restored = True
        state = sim.state.name
        now = sim.gains()
        gains = {n: now[attr] for n, attr in SIM_ATTR.items()}
        injected = Counter(sim.faults.injected)
    with pytest.raises(KeyError):  # the simulated bus and everything on it is closed
        World.lookup(channel)
    exit_code = 0 if error is None else error.exit_code
    line = "ok" if error is None else f"error: {error}"
    return Outcome(result, error, exit_code, line, state, gains, injected, out_dir, restored, sim)


@contextmanager
def _tool_network(
    cfg: BusConfig, wrap: Callable[[can.BusABC], can.BusABC] | None
) -> Iterator[canopen.Network]:
    if wrap is None:
        with network(cfg) as metered:
            yield metered
        return
    bus = wrap(can.Bus(interface=INTERFACE, channel=cfg.channel))
    net = canopen.Network(bus)
    net.NOTIFIER_CYCLE = 0.02
    net.connect()
    try:
        yield net
    finally:
        net.disconnect()


def _restore(cfg: BusConfig, backup: Path, profile: Profile, clock: Clock) -> None:
    b = read_backup(backup)
    check_against(b, profile)
    with network(cfg) as net:
        restore_backup(DriveNode(net, b.node_id, sdo_timeout_s=0.2, clock=clock), b)


def check_guarantees(out: Outcome, row: str | None = None) -> None:
    """The guarantees after every injected run (README "Faults and guarantees"):

    - the drive is not in Operation Enabled (nor Quick Stop Active: no torque);
    - its gains are the backup (the preset) or, after a completed run, the verified new set;
    - backup and traces on disk are complete and readable, no temporary file is left;
    - a failed run says, in one line, which step failed and what the drive was left in, and
      exits 1 (130 after Ctrl-C);
    - no simulator thread is left running (the tests' conftest checks the others) and no bus.
    """
    assert out.state not in ("OPERATION_ENABLED", "QUICK_STOP_ACTIVE"), out.line
    preset = {n: float(np.float32(v)) for n, v in PRESET.items()}
    if out.ok:
        assert out.result is not None
        assert out.gains == {n: float(v) for n, v in out.result.written.items()}, out.gains
        assert out.gains != preset
    else:
        assert out.gains == preset, (out.gains, out.line)
    backup = out.out_dir / "backup.json"
    if backup.exists():
        doc = json.loads(backup.read_text())
        assert doc["canfftune_backup"] == 2
        assert {o["name"]: o["value"] for o in doc["objects"]} == preset
    elif out.error is not None:
        assert out.error.step in ("connect", "check", "backup"), out.line
    for csv in out.out_dir.glob("*.csv"):
        assert len(read_trace(csv)) > 0
    assert not list(out.out_dir.glob(".*.tmp")), "a temporary file was left"
    if out.error is not None:
        line = out.line
        assert line.startswith("error: ") and "\n" not in line, line
        assert f"{out.error.step} failed: " in line and "; drive left " in line, line
        assert out.exit_code in (1, 130), out.exit_code
        if not out.error.left.startswith("untouched"):
            assert "old gains restored" in line or out.restored_by_command, line
    alive = [
        t.name for t in threading.enumerate() if t.name.startswith("SimDrive-") and t.is_alive()
    ]
    assert not alive, alive
    if row is not None:
        SUMMARY.append((row, out.describe()))


def plan(**kw: Any) -> FaultPlan:
    return replace(FaultPlan(), **kw)
