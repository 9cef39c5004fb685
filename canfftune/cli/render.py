"""Rich tables shared by the commands: parameters, gains, fit diagnostics, the checks on the
identification, the validations and the refined parameters. Every cell, header and caption is
plain text (a unit like ``[counts]`` is no rich markup), and every number says its unit."""

from __future__ import annotations

from collections.abc import Sequence

from rich.console import Group
from rich.table import Table
from rich.text import Text

from ..drive.units import Gains
from ..identify.fit import PARAMETER_UNITS, Identification
from ..identify.trust import Check
from ..workflow.tracking import Tracking, ratio_text
from ..workflow.validation import MIN_SHARE, Proof

_LABELS = ("J  inertia", "B  viscous friction", "Mf Coulomb friction", "Ma constant torque")


def table(title: str, first: str, *right: str, caption: str | None = None) -> Table:
    """A table with a left-aligned first column and right-aligned others; title, headers and
    caption as plain text."""
    t = Table(
        title=Text(title),
        title_justify="left",
        caption=Text(caption) if caption else None,
        caption_justify="left",
    )
    t.add_column(Text(first))
    for name in right:
        t.add_column(Text(name), justify="right")
    return t


def add_row(t: Table, *cells: str) -> None:
    """A row of plain-text cells (brackets in a value or a name are shown as they are)."""
    t.add_row(*(Text(c) for c in cells))


def parameter_table(ident: Identification) -> Table:
    """The identified J, B, Mf, Ma with their 95 % interval and unit."""
    t = table("Identified mechanics", "parameter", "value", "±95 %")
    t.add_column("unit")
    for label, est, unit in zip(_LABELS, ident.estimates, PARAMETER_UNITS, strict=True):
        half = est.ci95[1] - est.value
        add_row(t, label, f"{est.value:.6g}", f"{half:.2g}", unit)
    return t


def gains_table(gains: Gains) -> Table:
    """The gains in the drive's units."""
    t = table("Feedforward gains (drive units)", "gain", "value")
    t.add_column("unit")
    for g in gains.as_dict().values():
        add_row(t, g.name, f"{g.value:.6g}", g.unit)
    return t


def fit_table(ident: Identification) -> Table:
    """R², residual, condition, samples, current, filter."""
    t = table("Fit", "diagnostic", "value")
    add_row(t, "R²", f"{ident.r2:.6f}")
    add_row(t, "residual RMS", f"{ident.rms_nm:.4g} N·m")
    add_row(t, "condition number", f"{ident.cond:.3g}")
    add_row(t, "samples used / excluded", f"{ident.samples_used} / {ident.samples_excluded}")
    add_row(t, "current", ident.current)
    add_row(t, "filter cutoff", f"{ident.cutoff_hz:g} Hz")
    if ident.jerk_term is not None:  # a capture slower than the drive's loop
        jt = ident.jerk_term
        add_row(t, "jerk term (aliased ripple)", f"{jt.value:.3g} ± {jt.stderr:.2g} N·m/(rad/s³)")
    return t


def tracking_table(
    tr: Tracking, counts_per_rad: float | None = None, mm_per_rad: float | None = None
) -> Table:
    """Peak and RMS tracking error without and with feedforward [counts], and when
    ``counts_per_rad`` (the position resolution [counts/rad]) is given also in mm on a linear
    axis (``mm_per_rad``: its travel [mm/rad]), else in rad."""
    t = table("Validation move: tracking error", "", "without FF", "with FF", "ratio")
    ratio_rms = tr.rms_before_counts / tr.rms_after_counts if tr.rms_after_counts else 0.0
    rows = (
        ("peak", tr.peak_before_counts, tr.peak_after_counts, tr.ratio),
        ("RMS", tr.rms_before_counts, tr.rms_after_counts, ratio_rms),
    )
    for name, before, after, ratio in rows:
        add_row(t, f"{name} [counts]", f"{before:.4g}", f"{after:.4g}", ratio_text(ratio))
        if counts_per_rad:
            k, unit = (mm_per_rad or 1.0) / counts_per_rad, "mm" if mm_per_rad else "rad"
            add_row(t, f"{name} [{unit}]", f"{before * k:.4g}", f"{after * k:.4g}", "")
    return t


def checks_table(checks: Sequence[Check]) -> Table:
    """The checks on the identification: value, limit, passed."""
    t = table("Checks on the identification", "check", "value", "limit", "")
    for c in checks:
        unit = f" {c.unit}" if c.unit else ""
        bound = "<=" if c.kind == "max" else ">="
        verdict = "ok" if c.passed else "FAIL"
        add_row(t, c.name, f"{c.value:.4g}{unit}", f"{bound} {c.limit:.4g}{unit}", verdict)
    return t


def refinement_table(proof: Proof) -> Table:
    """Identified and refined parameters with their 95 % intervals, and the ones in use."""
    t = table(
        "Parameters: identified, from the tracking error, used",
        "parameter",
        "identified ±95 %",
        "from tracking error ±95 %",
        "used",
    )
    for label, p in zip(_LABELS, proof.refined().values(), strict=True):
        ident = f"{p['identified']:.6g} ± {p['identified_ci95'][1] - p['identified']:.2g}"
        ref = (
            f"{p['refined']:.6g} ± {p['refined_ci95'][1] - p['refined']:.2g}"
            if p["fitted"]
            else "not identifiable"
        )
        add_row(t, label, ident, ref, f"{p['used']:.6g}")
    return t


def trials_table(proof: Proof) -> Group:
    """Each validation with feedforward: peak and RMS error, the predicted peak, the kept one;
    then one line with the ratios and why refinement stopped (not wrapped to the table)."""
    used = proof.used
    line = (
        f"tracking ratio {ratio_text(proof.measured_ratio)}"
        + (
            f" on what the gains left (the loop's answers to the host's late setpoints "
            f"removed; the drive saw {ratio_text(proof.peak_before_counts / used.peak_counts)})"
            if used.on_gains_left and used.peak_counts > 0
            else ""
        )
        + ", predicted "
        f"{ratio_text(proof.predicted_ratio)} (share {proof.share:.3g}, at least "
        f"{MIN_SHARE:g}); refinement: {proof.stopped}"
    )
    t = table(
        "Validations with feedforward",
        "trial",
        "peak [counts]",
        "predicted [counts]",
        "RMS [counts]",
        "",
    )
    for k, tr in enumerate(proof.trials):
        add_row(
            t,
            "identified" if k == 0 else f"refined {k}",
            f"{tr.peak_counts:.4g}",
            f"{tr.predicted_peak_counts:.4g}",
            f"{tr.rms_counts:.4g}",
            "kept" if k == proof.kept else "",
        )
    return Group(t, Text(line))
