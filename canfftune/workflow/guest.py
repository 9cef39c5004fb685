"""The tool as a guest on a machine's bus, for the runs on one network (README "On the bus").

:class:`GuestSession` (one per network, before any run):

1. listens ``[canopen] listen_s`` without sending anything (:class:`~canfftune.bus.watch.BusWatch`)
   and refuses, in one line naming what it heard, when the tool's node id is in use, another SDO
   client talks to a drive, or (for a path that sends SYNC and NMT: CSP) another NMT master is
   active or another SYNC producer is, unless ``--sync external`` says to pace on that SYNC
   (then that SYNC must be there). ``--sync external`` needs a CSP profile;
2. starts the tool's heartbeat (0x700 + tool id, ``heartbeat_ms``, a cyclic task of the adapter).

:class:`DriveGuard` (one per run, :meth:`GuestSession.guard`): reads the drive's supervision
objects for the backup (:func:`~canfftune.drive.supervision.plan_supervision`), sets them and arms
the alarms (the drive's heartbeat, the EMCY policy, another master) before the first motion,
disarms and writes them back after the last one or on the way out.

The call the CSP stream makes (the lead wires it): before its first NMT command or SYNC,
``net.external_sync`` of the drive's network (a :class:`~canfftune.bus.guest.GuestNetwork`) is
None to produce SYNC itself, or the :class:`~canfftune.bus.watch.ExternalSync` to pace on (do
not send SYNC); once per cycle ``drive.check_alarms()`` (no bus I/O) stops the stream on a lost
heartbeat, an EMCY that stops the run or another master.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from ..bus.clock import Clock
from ..bus.guest import GuestNetwork
from ..bus.watch import ExternalSync, Survey
from ..config.canopen import CanopenSettings, SyncMode
from ..drive.drive import Drive
from ..drive.emcy import EmcyWatch
from ..drive.supervision import SETTING_NAMES, Supervision, SupervisionPlan, plan_supervision
from ..errors import BusError
from ..motion.path import Reporter


@dataclass(frozen=True)
class GuestPolicy:
    """How the session behaves: the ``[canopen]`` settings, ``--sync``, and whether the runs
    send SYNC and NMT (CSP) or neither (the program table)."""

    settings: CanopenSettings
    sync: SyncMode = "own"
    sends_sync_and_nmt: bool = False


def refusal(survey: Survey, policy: GuestPolicy) -> str | None:
    """Why the tool must not start on this bus (module docstring), None if it may."""
    tool = policy.settings.tool_node_id
    if survey.tool_id_frames:
        cobs = ", ".join(f"0x{c:03X}" for c in survey.tool_id_frames)
        return (
            f"node id {tool}, the tool's, is in use on the bus (heard {cobs}); give the tool "
            "another ([canopen] tool_node_id or --tool-node-id)"
        )
    if survey.foreign_sdo:
        n = survey.foreign_sdo[0]
        return (
            f"another SDO client talks to node {n} (requests on 0x{0x600 + n:03X} the tool did "
            "not send): stop it (the PLC or another tool) before tuning"
        )
    return _master_refusal(survey, policy) if policy.sends_sync_and_nmt else None


def _master_refusal(survey: Survey, policy: GuestPolicy) -> str | None:
    """For runs that send SYNC and NMT: another NMT master or SYNC producer."""
    if survey.nmt_master is not None:
        return f"another NMT master is active ({survey.nmt_master}); stop it before tuning"
    if policy.sync == "external":
        if survey.syncs:
            return None
        return f"--sync external: no SYNC on the bus in {survey.listened_s:.2f} s of listening"
    if survey.syncs:
        return (
            f"another SYNC producer is active ({survey.syncs[0].describe()}); stop it, or "
            "pass --sync external to use its SYNC"
        )
    return None


class GuestSession:
    """The tool on ``net`` for one or more runs (module docstring), waiting with ``clock``."""

    def __init__(self, net: GuestNetwork, policy: GuestPolicy, clock: Clock) -> None:
        self.net, self.policy, self.clock = net, policy, clock
        self.survey: Survey | None = None

    @property
    def settings(self) -> CanopenSettings:
        """The ``[canopen]`` settings."""
        return self.policy.settings

    def open(self, ui: Reporter) -> None:
        """Listen, refuse (BusError, one line) or start the heartbeat."""
        cfg = self.settings
        ui.step(f"listening to the bus for {cfg.listen_s:g} s before sending anything")
        clock = self.clock
        self.survey = survey = self.net.watch.listen(clock.now, clock.sleep_until, cfg.listen_s)
        why = refusal(survey, self.policy)
        if why is not None:
            raise BusError(why)
        if self.policy.sync == "external" and survey.syncs:
            s = survey.syncs[0]
            self.net.external_sync = ExternalSync(s.cob_id, 1.0 / s.rate_hz if s.rate_hz else 0.0)
        self.net.start_heartbeat(cfg.heartbeat_s)
        ui.step(
            f"heartbeat of the tool (node {cfg.tool_node_id}) on 0x{0x700 + cfg.tool_node_id:03X}"
            f" every {cfg.heartbeat_ms} ms"
        )

    def notes(self) -> list[str]:
        """What the summary says about the bus (other nodes, masters, SYNC seen)."""
        s = self.survey
        if s is None:
            return []
        out = []
        log = self.net.log
        if log is not None and log.error is not None:
            out.append(f"the bus log {log.path} stopped early ({log.error})")
        if s.heartbeats:
            out.append(f"other nodes on the bus (heartbeat): {', '.join(map(str, s.heartbeats))}")
        if s.nmt_master is not None and not self.policy.sends_sync_and_nmt:
            out.append(f"another NMT master is active ({s.nmt_master}); this run sends no NMT")
        for sync in s.syncs:
            use = " (used: --sync external)" if self.net.external_sync is not None else ""
            out.append(f"SYNC of another producer: {sync.describe()}{use}")
        return out

    def as_dict(self) -> dict[str, Any]:
        """The session for the JSON report."""
        cfg = self.settings
        log = self.net.log
        return {
            "tool_node_id": cfg.tool_node_id,
            "heartbeat_ms": cfg.heartbeat_ms,
            "heartbeat_timeout_ms": cfg.heartbeat_timeout_ms,
            "survey": None if self.survey is None else self.survey.as_dict(),
            "external_sync": None
            if self.net.external_sync is None
            else {
                "cob_id": self.net.external_sync.cob_id,
                "period_s": self.net.external_sync.period_s,
            },
            "bus_log": None if log is None else str(log.path),
            "bus_log_error": None if log is None else log.error,
            "notes": self.notes(),
        }

    def guard(self, drive: Drive) -> DriveGuard:
        """The guard of one run on ``drive`` (no I/O yet)."""
        return DriveGuard(self, drive)


class DriveGuard:
    """Supervision, EMCY policy and the other-master alarm of one run (module docstring)."""

    def __init__(self, session: GuestSession, drive: Drive) -> None:
        self.session, self.drive = session, drive
        self.plan: SupervisionPlan | None = None
        self.supervision: Supervision | None = None
        self.emcy = EmcyWatch(drive, session.settings.emcy_warning_mask)
        self._watching = False

    def backup(self) -> list[Mapping[str, Any]]:
        """Read what the run will set (nothing is written): the backup's ``run_settings``."""
        self.plan = plan_supervision(self.drive, self.session.settings)
        ordered = sorted(self.plan.settings, key=lambda s: SETTING_NAMES.index(s.name))
        return [
            {"name": s.name, "index": s.ref.index, "subindex": s.ref.subindex, "type": s.ref.type,
             "value": s.old}
            for s in ordered  # in the order they are written back
        ]  # fmt: skip

    def start(self) -> None:
        """Before the first motion: set the supervision, arm every alarm."""
        if self.plan is None:
            self.backup()
        if self.plan is None:  # backup() sets it; says so to the type checker
            return
        sess = self.session
        self.supervision = Supervision(self.drive, self.plan, sess.settings, sess.clock)
        self.emcy.arm()
        self.drive.add_watch(sess.net.watch)
        self._watching = True
        sess.net.watch.arm(
            produces_sync=sess.policy.sends_sync_and_nmt and sess.net.external_sync is None,
            produces_nmt=sess.policy.sends_sync_and_nmt,
        )
        self.supervision.start()

    def disarm(self) -> None:
        """No more alarms (before a rollback, and after the last motion)."""
        self.emcy.disarm()
        if self._watching:
            self._watching = False
            self.session.net.watch.disarm()
        self.drive.remove_watch(self.session.net.watch)
        if self.supervision is not None:
            self.supervision.disarm()

    def finish(self) -> list[str]:
        """After the last motion or on the way out: disarm, write the run's settings back;
        the ones that could not be (empty: all are back)."""
        self.disarm()
        if self.supervision is None:
            return []
        return self.supervision.restore()

    def notes(self) -> list[str]:
        """For the summary: EMCY warnings, what the supervision found, the bus."""
        out = [f"warning: {w}" for w in self.emcy.warnings]
        if self.plan is not None:
            out += list(self.plan.notes)
        return out + self.session.notes()
