"""`canfftune tune --machine FILE`: tune every axis of a machine file, one summary, one report.

:func:`tune_machine` is what the tune command calls when ``--machine`` is given.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from datetime import datetime
from pathlib import Path
from typing import Any

import click
from rich.table import Table

from ..bus.network import BusConfig
from ..config.machine import Machine, MachineAxis, load_machine
from ..traces.files import new_run_dir, write_json
from ..workflow import interrupts
from ..workflow.documents import machine_json
from ..workflow.machine import AxisOutcome, AxisStatus, MachineResult, run_machine
from ..workflow.run import TuneOptions
from ..workflow.tracking import ratio_text
from .console import console
from .guest import GuestFlags, open_run_bus
from .options import RunFlags, check_run_options, confirmation
from .progress import RichReporter
from .render import add_row


class _AxisReporter:
    """Step lines prefixed with the axis; progress bars only while the axis moves alone."""

    def __init__(self, axis: MachineAxis, alone: bool) -> None:
        self.prefix = f"[{axis.name}] "  # plain text: the reporter escapes it
        self.inner = RichReporter()
        self.alone = alone

    def step(self, text: str) -> None:
        """The step, prefixed with the axis."""
        self.inner.step(self.prefix + text)

    def progress(self, label: str, total: float, unit: str) -> Callable[[float, float], None]:
        """A bar while the axis moves alone, else nothing."""
        if not self.alone:
            return lambda done, total: None
        return self.inner.progress(self.prefix + label, total, unit)

    def end_progress(self) -> None:
        """End the bar."""
        self.inner.end_progress()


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
        add_row(
            t,
            a["axis"],
            str(a["node_id"]),
            Path(a["profile"]).stem,
            a["status"],
            *vals,
            ratio_text(tr["ratio"]) if tr else "",
        )
    return t


def tune_machine(
    machine_path: Path,
    bus: BusConfig | None = None,
    flags: RunFlags | None = None,
    out_dir: Path | None = None,
    confirm: Callable[[str], bool] | None = None,
    guest: GuestFlags | None = None,
) -> dict[str, Any]:
    """Tune every axis of the machine file on one bus (``bus``, or with ``flags.sim`` the
    simulated drives); print a summary (or with ``as_json`` one JSON object with an ``axes``
    list), write
    one ``report.json`` into RUN, each axis' trace and backup into ``RUN/AXIS``, where RUN is a
    new run folder ``MACHINE-TIME`` inside ``out_dir`` (default ``canfftune-runs``).
    ``confirm`` asks before an axis moves (on a real bus without ``yes``; default: click's
    prompt). Returns the document; raises MachineFailed (exit 1, or 128 + the signal after an
    interrupt) after printing if an axis failed. ``guest``: the tool on the bus (its node id,
    ``--sync``, the store group, the bus log, by default ``bus.blf`` in RUN)."""
    bus, flags, guest = bus or BusConfig(), flags or RunFlags(), guest or GuestFlags()
    check_run_options(bus, flags)
    prompt = confirmation(flags, confirm)
    machine = load_machine(machine_path)
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S-%f")
    out = new_run_dir(out_dir or Path("canfftune-runs"), machine.name.replace(" ", "-"), stamp)
    outcomes, bus_doc = _run(machine, bus, flags, guest, out, prompt)
    result = MachineResult(machine, outcomes)
    doc = machine_json(result)
    doc["bus"] = bus_doc
    doc["files"]["report"] = str(out / "report.json")
    for entry in doc["axes"]:
        if entry["status"] != AxisStatus.UNTOUCHED:
            entry["files"]["report"] = doc["files"]["report"]
    write_json(out / "report.json", doc)
    if flags.as_json:
        click.echo(json.dumps(doc))
    else:
        console.print(_summary(doc))
        console.print(f"report {doc['files']['report']}")
    failure = result.failure()
    if failure is not None:
        raise failure
    return doc


def _run(
    machine: Machine,
    bus: BusConfig,
    flags: RunFlags,
    guest: GuestFlags,
    out: Path,
    prompt: Callable[[str], bool] | None,
) -> tuple[tuple[AxisOutcome, ...], dict[str, Any]]:
    """Every axis on the bus (or the simulated one) as a guest: the outcomes and the bus' part
    of the report."""
    drives = [(a.profile, a.profile_path, a.node_id) for a in machine.axes]
    log = guest.log_path(out)
    with open_run_bus(bus, flags, drives, guest, log) as (net, session, clock, bitrate):
        opts = TuneOptions(
            out_dir=out,
            store=flags.store,
            dry_run=flags.dry_run,
            probe=flags.probe,
            clock=clock,
            guest=session,
            store_subindex=guest.store_subindex,
            bitrate_bit_s=bitrate,
            refine=flags.refine,
        )
        try:
            session.open(RichReporter())
            outcomes = run_machine(machine, net, opts, _AxisReporter, prompt)
        finally:
            interrupts.settle()  # what is left is reporting: print it whole
        return tuple(outcomes), session.as_dict()
