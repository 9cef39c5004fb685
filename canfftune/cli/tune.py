"""`canfftune tune`: commission one axis (identify, compute, write and validate its gains)."""

from __future__ import annotations

import contextlib
import json
import math
from collections.abc import Callable
from datetime import datetime
from pathlib import Path
from typing import Any

import click

from .. import interrupts
from ..bus import BusConfig, network
from ..csp_drive import make_drive
from ..errors import CanfftuneError, interrupt_text, signum_of
from ..profile import load_profile
from ..results import outcome_json
from ..trace import new_run_dir
from ..tune import Run, TuneFailed, TuneOptions, TuneResult, write_json
from .console import console, err_console
from .machine import tune_machine
from .options import ask, bus_options, check_run_options, simulated_drive
from .render import fit_table, gains_table, parameter_table, tracking_table
from .report import RichReporter


def result_json(res: TuneResult) -> dict[str, Any]:
    out: dict[str, Any] = outcome_json(res.outcome) if res.outcome is not None else {}
    out["tracking"] = res.tracking.as_dict() if res.tracking is not None else None
    out["files"] = {
        "trace": res.files.get("trace"),
        "backup": res.files.get("backup"),
        "report": res.files.get("report"),
    }
    out["written"] = dict(res.written)
    out["stored"] = res.stored
    out["drive_state"] = res.final_state
    return out


@click.command()
@click.option(
    "--profile",
    "profile_path",
    type=click.Path(dir_okay=False, path_type=Path),
    help="Drive profile (TOML) of the axis to tune.",
)
@click.option(
    "--machine",
    "machine_path",
    type=click.Path(dir_okay=False, path_type=Path),
    help="Machine file (TOML): tune every axis it lists, one after another.",
)
@click.option(
    "--repeat",
    type=click.IntRange(1, 16),
    default=1,
    show_default=True,
    help="Run the test program this many times in one recording (averages noise).",
)
@bus_options
@click.option(
    "--sim",
    is_flag=True,
    help="Tune the simulated drive of the profile's [sim] table on an in-process virtual bus.",
)
@click.option("--seed", type=int, default=None, help="With --sim: noise seed (default: [sim].)")
@click.option("--yes", is_flag=True, help="Do not ask before moving the axis.")
@click.option("--dry-run", is_flag=True, help="Everything before the first motion, then stop.")
@click.option(
    "--store",
    is_flag=True,
    help="Save to non-volatile memory (0x1010) after a successful validation.",
)
@click.option(
    "--out",
    "out_dir",
    type=click.Path(file_okay=False, path_type=Path),
    help="Folder in which each run makes its own run folder NAME-TIME for trace, backup and "
    "report (default canfftune-runs).",
)
@click.option(
    "--report",
    "report_dir",
    type=click.Path(file_okay=False, path_type=Path),
    help="Like --out, and (with the plot extra) PNG figures and a summary in the run folder.",
)
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object on stdout.")
def tune(
    profile_path: Path | None,
    machine_path: Path | None,
    repeat: int,
    interface: str | None,
    channel: str | None,
    bitrate: int | None,
    sim: bool,
    seed: int | None,
    yes: bool,
    dry_run: bool,
    store: bool,
    out_dir: Path | None,
    report_dir: Path | None,
    as_json: bool,
) -> None:
    """Commission one axis: identify it, write tuned feedforward gains, validate them.

    On any error or Ctrl-C the drive is stopped and disabled and the old gains are written back;
    trace and backup stay on disk.
    """
    check_run_options(sim, BusConfig(interface, channel, bitrate), seed, dry_run, store)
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
    if machine_path is not None:
        if repeat != 1:
            raise click.UsageError("--repeat applies to one axis (--profile)")
        tune_machine(
            machine_path,
            bus=BusConfig(interface, channel, bitrate),
            sim=sim,
            seed=seed,
            as_json=as_json,
            out_dir=report_dir or out_dir,
            yes=yes,
            dry_run=dry_run,
            store=store,
        )
        return
    if profile_path is None:  # checked above; says so to the type checker
        raise click.UsageError("missing --profile")
    try:
        res, doc = _tune_one(
            profile_path,
            BusConfig(interface, channel, bitrate),
            sim=sim,
            seed=seed,
            confirm=None if (sim or yes) else ask,
            run=dict(dry_run=dry_run, store=store, repeat=repeat),
            parent=report_dir or out_dir,
            with_plots=report_dir is not None,
        )
    except (CanfftuneError, KeyboardInterrupt) as err:
        if as_json:
            click.echo(json.dumps({"error": error_json(err)}))
        raise
    _print_result(res, doc, as_json)


def error_json(err: BaseException) -> dict[str, Any]:
    """The ``error`` object of ``--json`` for a run that failed or never started."""
    if isinstance(err, TuneFailed):
        return err.as_json()
    if isinstance(err, KeyboardInterrupt):
        signum = signum_of(err)
        return {
            "step": None,
            "cause": interrupt_text(signum),
            "drive_state": "untouched",
            "gains_restored": None,
            "exit_code": 128 + signum,
        }
    code = err.exit_code if isinstance(err, CanfftuneError) else 1
    return {
        "step": None,
        "cause": str(err),
        "drive_state": "untouched",
        "gains_restored": None,
        "exit_code": code,
    }


def _tune_one(
    profile_path: Path,
    bus: BusConfig,
    *,
    sim: bool,
    seed: int | None,
    confirm: Callable[[str], bool] | None,
    run: dict[str, Any],
    parent: Path | None,
    with_plots: bool,
) -> tuple[TuneResult, dict[str, Any]]:
    """One axis: the run in a new run folder inside ``parent``; its result and JSON document."""
    profile = load_profile(profile_path)
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S-%f")
    out = new_run_dir(parent or Path("canfftune-runs"), profile.drive.name, stamp)
    opts = TuneOptions(out_dir=out, bus=None if sim else bus.kwargs(), **run)
    try:
        with contextlib.ExitStack() as stack:
            cfg = stack.enter_context(simulated_drive(profile_path, seed)) if sim else bus
            net = stack.enter_context(network(cfg))
            try:
                res = Run(make_drive(net, profile), opts, RichReporter(), confirm).execute()
            finally:
                interrupts.settle()  # what is left is reporting: print it whole
    finally:
        with contextlib.suppress(OSError):
            out.rmdir()  # only if the run wrote nothing (e.g. the bus did not open)
    doc = result_json(res)
    if res.outcome is not None:
        doc["files"]["report"] = str(write_json(out / "report.json", doc))
        if with_plots:
            doc["files"]["plots"] = _plots(
                out, res, profile.scaling.position_counts_per_rev / (2 * math.pi)
            )
            write_json(out / "report.json", doc)
    return res, doc


def _print_result(res: TuneResult, doc: dict[str, Any], as_json: bool) -> None:
    if as_json:
        click.echo(json.dumps(doc))
        return
    if res.outcome is None:
        console.print(
            f"dry run: nothing moved; backup at {res.files.get('backup')}; drive {res.final_state}"
        )
        return
    console.print(parameter_table(res.outcome.ident))
    if res.outcome.gains is not None:
        console.print(gains_table(res.outcome.gains))
    console.print(fit_table(res.outcome.ident))
    if res.tracking is not None:
        console.print(tracking_table(res.tracking))
    console.print(
        f"trace {res.files.get('trace')}, backup {res.files.get('backup')}, report "
        f"{doc['files']['report']}; stored: {'yes' if res.stored else 'no'}; drive "
        f"{res.final_state}"
    )


def _plots(report_dir: Path, res: TuneResult, counts_per_rad: float) -> list[str]:
    try:
        from ..plots import write_plots
    except ImportError:
        err_console.print("plots skipped: install the plot extra (pip install canfftune[plot])")
        return []
    return [str(p) for p in write_plots(report_dir, res, counts_per_rad)]
