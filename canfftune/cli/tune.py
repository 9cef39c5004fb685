"""`canfftune tune`: commission one axis (identify, compute, write and validate its gains), or
with ``--machine`` every axis of a machine (:mod:`.tune_machine`)."""

from __future__ import annotations

import contextlib
import json
from collections.abc import Callable
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from ..bus.network import BusConfig, resolve
from ..errors import CanfftuneError
from ..workflow import interrupts
from ..workflow.defaults import MAX_REFINE
from .console import console, err_console
from .guest import GuestFlags, guest_options, open_run_bus
from .options import RunFlags, bus_options, check_run_options, confirmation, file_option

if TYPE_CHECKING:  # the run (numpy, scipy, canopen, rich) loads when it starts, not for --help
    from ..config.profile import Profile
    from ..drive.units import DriveUnits
    from ..workflow.run import TuneResult

Decorator = Callable[[Callable[..., Any]], Callable[..., Any]]


def _folder(flag: str, dest: str, help: str) -> Decorator:
    """An option naming a folder (a file is a usage error)."""
    return click.option(flag, dest, type=click.Path(file_okay=False, path_type=Path), help=help)


def _run_options(f: Callable[..., Any]) -> Callable[..., Any]:
    """--repeat, --sim, --seed, --yes, --dry-run, --store, --out, --report, --json, --refine."""
    options: list[Decorator] = [
        click.option(
            "--repeat",
            type=click.IntRange(1, 16),
            default=1,
            show_default=True,
            help="Run the test program this many times in one recording (averages noise).",
        ),
        click.option(
            "--sim",
            is_flag=True,
            help="Tune the simulated drive of the profile's [sim] table on an in-process "
            "simulated bus (bit-timed: --bitrate, default 1 Mbit/s).",
        ),
        click.option("--seed", type=int, default=None, help="With --sim: noise seed."),
        click.option(
            "--realtime",
            is_flag=True,
            help="With --sim: the simulated drive and bus run at wall-clock speed, as a real "
            "drive does (default: faster than real time).",
        ),
        click.option("--yes", is_flag=True, help="Do not ask before moving the axis."),
        click.option(
            "--dry-run", is_flag=True, help="Everything before the first motion, then stop."
        ),
        click.option("--probe", is_flag=True, help="With --dry-run: run the probe move only."),
        click.option(
            "--store",
            is_flag=True,
            help="Save to non-volatile memory (0x1010) after a successful validation.",
        ),
        _folder(
            "--out",
            "out_dir",
            "Folder in which each run makes its own run folder NAME-TIME for trace, backup "
            "and report (default canfftune-runs).",
        ),
        _folder(
            "--report",
            "report_dir",
            "Like --out, and (with the plot extra) PNG figures and a summary in the run folder.",
        ),
        click.option("--json", "as_json", is_flag=True, help="Print one JSON object."),
        click.option(
            "--refine",
            type=click.IntRange(0, MAX_REFINE),
            default=None,
            help="Refine the gains from the validation's tracking error at most N times "
            f"(default: up to {MAX_REFINE}, each only while the error says it pays; 0: never).",
        ),
    ]
    for opt in reversed(options):
        f = opt(f)
    return f


@click.command()
@file_option("--profile", "profile_path", "Drive profile (TOML) of the axis to tune.")
@file_option(
    "--machine", "machine_path", "Machine file (TOML): tune every axis it lists, one after another."
)
@bus_options
@_run_options
@guest_options
def tune(
    profile_path: Path | None,
    machine_path: Path | None,
    interface: str | None,
    channel: str | None,
    bitrate: int | None,
    **run: Any,
) -> None:
    """Commission one axis: identify it, write tuned feedforward gains, validate them.

    On any error or Ctrl-C the drive is stopped and disabled and the old gains are written back;
    trace and backup stay on disk.
    """
    bus = BusConfig(interface, channel, bitrate)
    out_dir, report_dir = run.pop("out_dir"), run.pop("report_dir")
    guest = GuestFlags.pop_from(run)
    flags = RunFlags(**run)
    check_run_options(bus, flags)
    if out_dir is not None and report_dir is not None and out_dir != report_dir:
        raise click.UsageError(
            "--report writes the trace and backup into its folder too: give "
            "--out or --report, not both"
        )
    if (profile_path is None) == (machine_path is None):
        raise click.UsageError(
            "give --profile (one axis) or --machine (several axes), not both"
            if profile_path
            else "missing --profile (one axis) or --machine (several axes)"
        )
    confirmation(flags)  # nobody to confirm (no terminal, no --yes): refused before anything opens
    if not flags.sim:
        resolve(bus)  # no usable interface or channel: said now, before any file is read
    parent = report_dir or out_dir
    if machine_path is not None:
        if flags.repeat != 1:
            raise click.UsageError("--repeat applies to one axis (--profile)")
        from .tune_machine import tune_machine

        tune_machine(machine_path, bus, flags, out_dir=parent, guest=guest)
        return
    if profile_path is None:  # checked above; says so to the type checker
        raise click.UsageError("missing --profile")
    try:
        res, doc, units = _tune_one(profile_path, bus, flags, guest, parent, report_dir is not None)
    except (CanfftuneError, KeyboardInterrupt) as err:
        if flags.as_json:
            from ..workflow.documents import error_json

            click.echo(json.dumps({"error": error_json(err)}))
        raise
    _print_result(res, doc, flags.as_json, units)


def _tune_one(
    profile_path: Path,
    bus: BusConfig,
    flags: RunFlags,
    guest: GuestFlags,
    parent: Path | None,
    with_plots: bool,
) -> tuple[TuneResult, dict[str, Any], DriveUnits]:
    """One axis: the run in a new run folder inside ``parent``; its result, JSON document and
    the drive's units (for the tables)."""
    from ..config.profile import load_profile
    from ..drive.units import DriveUnits
    from ..traces.files import new_run_dir, write_json
    from ..workflow.documents import result_json

    profile = load_profile(profile_path)
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S-%f")
    out = new_run_dir(parent or Path("canfftune-runs"), profile.drive.name, stamp)
    try:
        res, bus_doc = _run_axis(profile_path, profile, bus, flags, guest, out)
    finally:
        with contextlib.suppress(OSError):
            out.rmdir()  # only if the run wrote nothing (e.g. the bus did not open)
    doc = result_json(res)
    doc["bus"] = bus_doc
    units = DriveUnits.from_profile(profile)
    if res.outcome is not None:
        doc["files"]["report"] = str(write_json(out / "report.json", doc))
        if with_plots:
            doc["files"]["plots"] = _plots(out, res, units)
            write_json(out / "report.json", doc)
    return res, doc, units


def _run_axis(
    profile_path: Path,
    profile: Profile,
    bus: BusConfig,
    flags: RunFlags,
    guest: GuestFlags,
    out: Path,
) -> tuple[TuneResult, dict[str, Any]]:
    """The run on the bus (or the simulated one) as a guest: its result and the bus' part of
    the report (the guest session and the run's bus use: frames, payload, wire time)."""
    from ..drive.drive import Drive
    from ..workflow.run import Run, TuneOptions
    from .progress import RichReporter

    confirm = confirmation(flags)
    drives, log = [(profile, profile_path, None)], guest.log_path(out)
    with open_run_bus(bus, flags, drives, guest, log) as (net, session, clock, bitrate):
        opts = TuneOptions(
            out_dir=out,
            store=flags.store,
            dry_run=flags.dry_run,
            probe=flags.probe,
            repeat=flags.repeat,
            bus=None if flags.sim else bus.kwargs(),
            clock=clock,
            guest=session,
            store_subindex=guest.store_subindex,
            bitrate_bit_s=bitrate,
            refine=flags.refine,
        )
        try:
            ui = RichReporter()
            session.open(ui)
            res = Run(Drive(net, profile, clock=clock), opts, ui, confirm).execute()
            use = net.meter.use(bitrate)  # every frame of the run, at its bit rate
        finally:
            interrupts.settle()  # what is left is reporting: print it whole
        return res, session.as_dict() | use.as_dict()


def _print_result(res: TuneResult, doc: dict[str, Any], as_json: bool, units: DriveUnits) -> None:
    from . import render

    if as_json:
        click.echo(json.dumps(doc))
        return
    if res.outcome is None:
        for note in res.notes:
            console.print(note, highlight=False, markup=False)
        moved = (
            "only the probe moved, gains and settings written back"
            if "probe" in res.files
            else "nothing moved"
        )
        console.print(
            f"dry run: {moved}; backup at {res.files.get('backup')}; drive {res.final_state}",
            markup=False,
        )
        return
    console.print(render.parameter_table(res.outcome.ident))
    if res.outcome.gains is not None:
        console.print(render.gains_table(res.outcome.gains))
    console.print(render.fit_table(res.outcome.ident))
    console.print(render.checks_table(res.outcome.checks))
    if res.tracking is not None:
        console.print(render.tracking_table(res.tracking, units.counts_per_rad, units.mm_per_rad))
    if res.settling is not None:
        console.print(res.settling, highlight=False, markup=False)
    if res.proof is not None:
        console.print(render.trials_table(res.proof))
        console.print(render.refinement_table(res.proof))
    for note in res.notes:
        console.print(note, highlight=False, markup=False)
    log = doc.get("bus", {}).get("bus_log")
    if log:
        console.print(f"bus log {log}", highlight=False, markup=False)
    console.print(
        f"trace {res.files.get('trace')}, backup {res.files.get('backup')}, report "
        f"{doc['files']['report']}; stored: {'yes' if res.stored else 'no'}; drive "
        f"{res.final_state}",
        markup=False,
    )


def _plots(report_dir: Path, res: TuneResult, units: DriveUnits) -> list[str]:
    try:
        from ..workflow.report import write_plots
    except ImportError:
        err_console.print("plots skipped: install the plot extra (pip install canfftune[plot])")
        return []
    return [str(p) for p in write_plots(report_dir, res, units.counts_per_rad)]
