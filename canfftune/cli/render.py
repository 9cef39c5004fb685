"""Rich tables shared by the commands: parameters, gains, fit diagnostics."""

from __future__ import annotations

from rich.table import Table

from ..drive.units import Gains
from ..identify.fit import PARAMETER_UNITS, Identification
from ..workflow.tracking import Tracking

_LABELS = ("J  inertia", "B  viscous friction", "Mf Coulomb friction", "Ma constant torque")


def parameter_table(ident: Identification) -> Table:
    """The identified J, B, Mf, Ma with their 95 % interval and unit."""
    t = Table(title="Identified mechanics", title_justify="left")
    t.add_column("parameter")
    t.add_column("value", justify="right")
    t.add_column("±95 %", justify="right")
    t.add_column("unit")
    for label, est, unit in zip(_LABELS, ident.estimates, PARAMETER_UNITS, strict=True):
        half = est.ci95[1] - est.value
        t.add_row(label, f"{est.value:.6g}", f"{half:.2g}", unit)
    return t


def gains_table(gains: Gains) -> Table:
    """The gains in the drive's units."""
    t = Table(title="Feedforward gains (drive units)", title_justify="left")
    t.add_column("gain")
    t.add_column("value", justify="right")
    t.add_column("unit")
    for g in gains.as_dict().values():
        t.add_row(g.name, f"{g.value:.6g}", g.unit)
    return t


def fit_table(ident: Identification) -> Table:
    """R², residual, condition, samples, current, filter."""
    t = Table(title="Fit", title_justify="left")
    t.add_column("diagnostic")
    t.add_column("value", justify="right")
    t.add_row("R²", f"{ident.r2:.6f}")
    t.add_row("residual RMS", f"{ident.rms_nm:.4g} N·m")
    t.add_row("condition number", f"{ident.cond:.3g}")
    t.add_row("samples used / excluded", f"{ident.samples_used} / {ident.samples_excluded}")
    t.add_row("current", ident.current)
    t.add_row("filter cutoff", f"{ident.cutoff_hz:g} Hz")
    return t


def tracking_table(tr: Tracking) -> Table:
    """Peak and RMS tracking error [counts] without and with feedforward."""
    t = Table(title="Validation move: tracking error", title_justify="left")
    t.add_column("")
    t.add_column("without FF", justify="right")
    t.add_column("with FF", justify="right")
    t.add_column("ratio", justify="right")
    t.add_row(
        "peak [counts]",
        f"{tr.peak_before_counts:.4g}",
        f"{tr.peak_after_counts:.4g}",
        f"{tr.ratio:.3g}x",
    )
    ratio_rms = tr.rms_before_counts / tr.rms_after_counts if tr.rms_after_counts else 0.0
    t.add_row(
        "RMS [counts]",
        f"{tr.rms_before_counts:.4g}",
        f"{tr.rms_after_counts:.4g}",
        f"{ratio_rms:.3g}x",
    )
    return t
