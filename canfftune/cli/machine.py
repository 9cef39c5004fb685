"""`canfftune tune --machine FILE`: tune every axis of a machine file, one summary, one report.

:func:`tune_machine` is what the tune command calls when ``--machine`` is given;
:func:`simulated_machine` puts the simulated drives of all axes on one in-process virtual bus
(for ``--sim``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import uuid
from collections.abc import Callable, Iterator
from datetime import datetime
from pathlib import Path
from typing import Any

import click
from rich.markup import escape
from rich.table import Table

from .. import interrupts
from ..bus import NOTIFIER_CYCLE_S, BusConfig, network
from ..errors import CanfftuneError
from ..machine import (
    FAILED,
    UNTOUCHED,
    AxisOutcome,
    Machine,
    MachineAxis,
    load_machine,
    run_machine,
)
from ..motion import Reporter
from ..trace import new_run_dir
from ..tune import TuneOptions, write_json
from .console import console
from .options import ask, check_run_options
from .report import RichReporter


class MachineFailed(CanfftuneError):
    """One or more axes failed; the message says which, and what became of the others."""

    def __init__(self, message: str, exit_code: int) -> None:
        super().__init__(message)
        self.exit_code = exit_code


@contextlib.contextmanager
def simulated_machine(machine: Machine, seed: int | None = None) -> Iterator[BusConfig]:
    """The simulated drive of every axis (its profile's [sim] table, the machine's node id) on
    one fresh in-process virtual bus; CSP-capable, so any profile works."""
    import can
    import canopen

    try:
        from canfftune_sim.config import load_sim_config
        from canfftune_sim.csp import SimCspDrive
    except ImportError as err:  # pragma: no cover - installed with the distribution
        raise CanfftuneError(f"the simulated drive is not installed ({err})") from err
    channel = f"canfftune-sim-{uuid.uuid4().hex[:12]}"
    sims: list[Any] = []
    net = canopen.Network(can.Bus(interface="virtual", channel=channel))
    net.NOTIFIER_CYCLE = NOTIFIER_CYCLE_S
    net.connect()
    try:
        for axis in machine.axes:
            try:
                cfg = dataclasses.replace(load_sim_config(axis.profile_path), node_id=axis.node_id)
                sim = SimCspDrive(cfg, seed=seed)
            except (ValueError, OSError) as err:
                raise CanfftuneError(f"{axis.profile_path}: [sim]: {err}") from err
            sims.append(sim)
            sim.attach(net)
        yield BusConfig("virtual", channel, None)
    finally:
        for sim in sims:
            sim.close()
        net.disconnect()


class _AxisReporter:
    """Step lines prefixed with the axis; progress bars only while the axis moves alone."""

    def __init__(self, axis: MachineAxis, alone: bool) -> None:
        self.prefix = escape(f"[{axis.name}] ")
        self.inner = RichReporter()
        self.alone = alone

    def step(self, text: str) -> None:
        self.inner.step(self.prefix + text)

    def progress(self, label: str, total: float, unit: str) -> Callable[[float, float], None]:
        if not self.alone:
            return lambda done, total: None
        return self.inner.progress(self.prefix + label, total, unit)

    def end_progress(self) -> None:
        self.inner.end_progress()


def _reporter(axis: MachineAxis, alone: bool) -> Reporter:
    return _AxisReporter(axis, alone)


def axis_json(o: AxisOutcome) -> dict[str, Any]:
    """One axis in the format of a single `tune --json`, plus which axis and what happened."""
    from .tune import result_json  # here: the tune command imports this module

    doc: dict[str, Any] = (
        result_json(o.result)
        if o.result is not None
        else {
            "parameters": None,
            "gains": None,
            "tracking": None,
            "written": {},
            "stored": False,
            "drive_state": None,
            "files": {"trace": o.files.get("trace"), "backup": o.files.get("backup")},
        }
    )
    doc.update(
        {
            "axis": o.axis.name,
            "node_id": o.axis.node_id,
            "profile": str(o.axis.profile_path),
            "motion": o.axis.profile.drive.motion,
            "status": o.status,
            "error": o.error,
        }
    )
    if o.csp:
        doc["csp"] = [s.as_dict() for s in o.csp]
    return doc


def machine_json(machine: Machine, outcomes: tuple[AxisOutcome, ...]) -> dict[str, Any]:
    return {
        "machine": machine.name,
        "file": machine.path,
        "ok": all(o.status not in (FAILED, UNTOUCHED) for o in outcomes),
        "axes": [axis_json(o) for o in outcomes],
        "files": {},
    }


def _summary(doc: dict[str, Any]) -> Table:
    t = Table(
        title=f"Machine {doc['machine']}",
        title_justify="left",
        caption="J kg·m², B N·m·s/rad, Mf and Ma N·m; cut: peak tracking error without / "
        "with feedforward",
        caption_justify="left",
    )
    for col in ("axis", "node", "profile", "status", "J", "B", "Mf", "Ma", "cut"):
        t.add_column(col, justify="left" if col in ("axis", "profile", "status") else "right")
    for a in doc["axes"]:
        p = a.get("parameters") or {}
        tr = a.get("tracking") or {}
        vals = [
            f"{p[k]:.4g}" if k in p else "" for k in ("J_kgm2", "B_nms_per_rad", "Mf_nm", "Ma_nm")
        ]
        t.add_row(
            a["axis"],
            str(a["node_id"]),
            Path(a["profile"]).stem,
            a["status"],
            *vals,
            f"{tr['ratio']:.3g}x" if tr else "",
        )
    return t


def _failure(outcomes: tuple[AxisOutcome, ...]) -> MachineFailed | None:
    failed = [o for o in outcomes if o.status == FAILED]
    if not failed:
        return None
    others = [f"{o.axis.name} {o.status}" for o in outcomes if o.status != FAILED]
    text = "; ".join(
        f"axis {o.axis.name} (node {o.axis.node_id}) failed: {o.error}" for o in failed
    )
    code = max((o.exit_code for o in failed if o.exit_code > 128), default=1)
    return MachineFailed(text + (f"; {', '.join(others)}" if others else ""), code)


def tune_machine(
    machine_path: Path,
    bus: BusConfig | None = None,
    sim: bool = False,
    seed: int | None = None,
    as_json: bool = False,
    out_dir: Path | None = None,
    yes: bool = False,
    dry_run: bool = False,
    store: bool = False,
    confirm: Callable[[str], bool] | None = None,
) -> dict[str, Any]:
    """Tune every axis of the machine file on one bus (``bus``, or with ``sim`` the simulated
    drives); print a summary (or with ``as_json`` one JSON object with an ``axes`` list), write
    one ``report.json`` into RUN, each axis'
    trace and backup into ``RUN/AXIS``, where RUN is a new run folder ``MACHINE-TIME`` inside
    ``out_dir`` (default ``canfftune-runs``). ``confirm`` asks before an axis moves (on a real bus
    without ``yes``; default: click's prompt). Returns the document; raises MachineFailed (exit
    1, or 130 after Ctrl-C) after printing if an axis failed."""
    bus = bus or BusConfig()
    check_run_options(sim, bus, seed, dry_run, store)
    machine = load_machine(machine_path)
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S-%f")
    out = new_run_dir(out_dir or Path("canfftune-runs"), machine.name.replace(" ", "-"), stamp)
    opts = TuneOptions(out_dir=out, store=store, dry_run=dry_run)
    prompt = None if (sim or yes) else (confirm or ask)
    with contextlib.ExitStack() as stack:
        cfg = stack.enter_context(simulated_machine(machine, seed)) if sim else bus
        net = stack.enter_context(network(cfg))
        try:
            outcomes = run_machine(machine, net, opts, _reporter, prompt)
        finally:
            interrupts.settle()  # what is left is reporting: print it whole
    doc = machine_json(machine, outcomes)
    doc["files"]["report"] = str(out / "report.json")
    for entry in doc["axes"]:
        if entry["status"] != UNTOUCHED:
            entry["files"]["report"] = doc["files"]["report"]
    write_json(out / "report.json", doc)
    if as_json:
        click.echo(json.dumps(doc))
    else:
        console.print(_summary(doc))
        console.print(f"report {doc['files']['report']}")
    failure = _failure(outcomes)
    if failure is not None:
        raise failure
    return doc
