"""`canfftune identify TRACE` (or ``--bus-log FILE --profile P``): identify the axis from a
recorded trace, or from the bus log of a run, offline."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from ..errors import CanfftuneError, IdentificationError, TraceError
from ..identify.settings import CURRENT_CHOICES, CurrentChoice
from .console import console, err_console
from .options import FILE, file_option

if TYPE_CHECKING:  # the numerics load when a trace is identified, not for --help
    from ..config.profile import Profile
    from ..traces.trace import Trace
    from ..workflow.analysis import Outcome


def _kt_from(trace_meta: dict[str, str], profile: Profile | None, flag: float | None) -> float:
    """Kt [N·m/A]: the flag, else the profile's, else the trace's metadata."""
    if flag is not None:
        return flag
    if profile is not None:
        return profile.scaling.kt_nm_per_a
    raw = trace_meta.get("kt_nm_per_a")
    if raw is not None:
        try:
            kt = float(raw)
        except ValueError:
            kt = math.nan
        if math.isfinite(kt) and kt != 0:
            return kt
        raise TraceError(
            f"the trace's metadata kt_nm_per_a = {raw!r} is not a number; pass --kt-nm-per-a"
        )
    raise click.UsageError(
        "Kt is unknown: pass --kt-nm-per-a or --profile (or record it in the "
        "trace's '# kt_nm_per_a:' metadata line)"
    )


@click.command()
@click.argument("trace", type=FILE, required=False)
@file_option(
    "--bus-log",
    "bus_log",
    "A run's bus log (.blf/.asc/.log) instead of TRACE: the identification recording is "
    "re-assembled from its frames (needs --profile).",
)
@file_option(
    "--profile", "profile_path", "Drive profile (TOML): Kt, identification settings, gain units."
)
@click.option("--kt-nm-per-a", type=float, help="Torque constant [N·m/A] (overrides the profile).")
@click.option(
    "--cutoff-hz",
    type=click.FloatRange(0.0, min_open=True),
    help="Filter cutoff [Hz], > 0 and below half the sampling rate (overrides the profile).",
)
@click.option(
    "--current",
    type=click.Choice(CURRENT_CHOICES),
    help="Which current to fit (overrides the profile).",
)
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of tables.")
@click.option(
    "--untrusted-ok",
    is_flag=True,
    help="Show the result of a trace that fails the checks on the identification (exit 0).",
)
@click.option(
    "--plot",
    "plot_dir",
    type=click.Path(file_okay=False, path_type=Path),
    help="Write recording.png and fit.png of the trace into this folder (the plot extra).",
)
def identify(
    trace: Path | None,
    bus_log: Path | None,
    profile_path: Path | None,
    as_json: bool,
    plot_dir: Path | None,
    **fit: Any,
) -> None:
    """Identify J, B, Mf and Ma from TRACE (CSV or .npz) and compute the feedforward gains.

    Without --profile the flags suffice; gains then need the profile's scaling and are omitted.
    A trace that fails a check on the identification itself (a misattributed or made-up
    sample, phases that disagree on the inertia, a capture too slow) exits 1 with the failed
    checks, unless --untrusted-ok.
    """
    if (trace is None) == (bus_log is None):
        raise click.UsageError(
            "give TRACE or --bus-log FILE, not both"
            if trace
            else "Missing argument 'TRACE' (or give --bus-log FILE)"
        )
    if bus_log is not None and profile_path is None:
        raise click.UsageError("--bus-log needs --profile (node id, objects, recorder layout)")
    try:
        tr, out = _identified(trace, bus_log, profile_path, **fit)
        plots = _plots(plot_dir, tr, out) if plot_dir is not None else None
    except CanfftuneError as err:
        if as_json:  # a script gets one JSON object whatever happened
            click.echo(json.dumps({"error": {"cause": str(err), "exit_code": err.exit_code}}))
        raise
    _show(out, as_json, plots)


def _identified(
    trace: Path | None,
    bus_log: Path | None,
    profile_path: Path | None,
    kt_nm_per_a: float | None,
    cutoff_hz: float | None,
    current: CurrentChoice | None,
    untrusted_ok: bool,
) -> tuple[Trace, Outcome]:
    """The trace and its identification, once the usage is right."""
    from ..config.profile import load_profile
    from ..drive.units import DriveUnits
    from ..identify.trust import failures
    from ..workflow.analysis import fit_settings, identify_trace

    profile = load_profile(profile_path) if profile_path is not None else None
    tr = _trace(trace, bus_log, profile)
    if cutoff_hz is not None and cutoff_hz >= tr.fs_hz / 2:
        raise click.BadParameter(
            f"{cutoff_hz:g} Hz: must be below half the trace's sampling rate ({tr.fs_hz / 2:g} Hz)",
            param_hint="'--cutoff-hz'",
        )
    kt = _kt_from(dict(tr.metadata), profile, kt_nm_per_a)
    settings = fit_settings(profile, cutoff_hz=cutoff_hz, current=current)
    out = identify_trace(
        tr,
        kt,
        settings,
        DriveUnits.from_profile(profile) if profile else None,
        profile.limits if profile else None,
        with_lead=profile is not None and "ff_lead" in profile.objects,
    )
    if not out.trusted:
        text = f"the identification is not trusted: {failures(out.checks)}"
        if not untrusted_ok:
            raise IdentificationError(f"{text} (--untrusted-ok shows the result anyway)")
        err_console.print(f"warning: {text}", style="bold yellow", markup=False)
    return tr, out


def _plots(plot_dir: Path, tr: Trace, out: Outcome) -> list[str]:
    """The trace's figures in ``plot_dir``; their paths."""
    try:
        from ..workflow.report import identify_plots
    except ImportError as err:
        raise click.UsageError("--plot needs the plot extra (pip install canfftune[plot])") from err
    return [str(p) for p in identify_plots(plot_dir, tr, out)]


def _show(out: Outcome, as_json: bool, plots: list[str] | None) -> None:
    """The result: tables (or one JSON object), and where the figures went."""
    from ..workflow.documents import outcome_json
    from .render import checks_table, fit_table, gains_table, parameter_table

    if as_json:
        doc = outcome_json(out)
        if plots is not None:
            doc["plots"] = plots
        click.echo(json.dumps(doc))
        return
    console.print(parameter_table(out.ident))
    if out.gains is not None:
        console.print(gains_table(out.gains))
    else:
        console.print("gains: pass --profile to compute them in the drive's units")
    console.print(fit_table(out.ident))
    console.print(checks_table(out.checks))
    if plots:
        console.print("plots " + ", ".join(plots), markup=False, highlight=False)


def _trace(trace: Path | None, bus_log: Path | None, profile: Profile | None) -> Trace:
    """The trace file, or the identification recording of the bus log."""
    from ..traces.trace import read_trace, require_current
    from ..workflow.offline import identification_trace, logged_recordings

    if bus_log is None or profile is None:
        if trace is None:  # checked by the caller; says so to the type checker
            raise click.UsageError("missing TRACE")
        tr = read_trace(trace)
        require_current(tr, str(trace))
        return tr
    return identification_trace(profile, bus_log, logged_recordings(profile, bus_log))
