"""Rich tables shared by the commands: parameters, gains, fit diagnostics, the checks on the
identification, the validations and the refined parameters."""

from __future__ import annotations

from collections.abc import Sequence

from rich.table import Table

from ..drive.units import Gains
from ..identify.fit import PARAMETER_UNITS, Identification
from ..identify.trust import Check
from ..workflow.tracking import Tracking
from ..workflow.validation import MIN_SHARE, Proof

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


def _table(title: str, first: str, *right: str) -> Table:
    """A table with a left-aligned first column and right-aligned others."""
    t = Table(title=title, title_justify="left")
    t.add_column(first)
    for name in right:
        t.add_column(name, justify="right")
    return t


def checks_table(checks: Sequence[Check]) -> Table:
    """The checks on the identification: value, limit, passed."""
    t = _table("Checks on the identification", "check", "value", "limit", "")
    for c in checks:
        unit = f" {c.unit}" if c.unit else ""
        bound = "<=" if c.kind == "max" else ">="
        verdict = "ok" if c.passed else "FAIL"
        t.add_row(c.name, f"{c.value:.4g}{unit}", f"{bound} {c.limit:.4g}{unit}", verdict)
    return t


def refinement_table(proof: Proof) -> Table:
    """Identified and refined parameters with their 95 % intervals, and the ones in use."""
    t = _table(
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
        t.add_row(label, ident, ref, f"{p['used']:.6g}")
    return t


def trials_table(proof: Proof) -> Table:
    """Each validation with feedforward: peak and RMS error, the predicted peak, the kept one."""
    t = _table(
        "Validations with feedforward",
        "trial",
        "peak [counts]",
        "predicted [counts]",
        "RMS [counts]",
        "",
    )
    for k, tr in enumerate(proof.trials):
        t.add_row(
            "identified" if k == 0 else f"refined {k}",
            f"{tr.peak_counts:.4g}",
            f"{tr.predicted_peak_counts:.4g}",
            f"{tr.rms_counts:.4g}",
            "kept" if k == proof.kept else "",
        )
    t.caption = (
        f"tracking ratio {proof.measured_ratio:.3g}x, predicted {proof.predicted_ratio:.3g}x "
        f"(share {proof.share:.3g}, at least {MIN_SHARE:g}); refinement: {proof.stopped}"
    )
    return t
