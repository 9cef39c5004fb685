"""The report of a run (``tune --report``): figures (the ``plot`` extra, matplotlib), like the
paper's figures 5 and 7-10, and a one-page Markdown summary linking them.

- ``recording.png``: the identification run: velocity (actual, demand) and current (measured,
  command) over time, the samples left out of the fit shaded;
- ``fit.png``: measured torque Kt*Iq vs the identified model, and the residual;
- ``tracking.png``: tracking error of the validation move without and with feedforward on one
  scale, and with feedforward alone on its own.

Every legend sits beside its panel, outside the data.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..traces.trace import Trace, read_trace  # noqa: E402
from .tracking import ratio_text  # noqa: E402

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from ..identify.fit import FitData
    from .analysis import Outcome
    from .run import TuneResult


def _save(fig: Figure, path: Path) -> Path:
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _figure(rows: int, height_in: float, ratios: list[float] | None = None) -> tuple[Figure, Any]:
    """A figure of ``rows`` panels sharing the time axis, laid out so that the legends beside
    the panels (:func:`_legend`) take their own room and cover no data."""
    fig, axes = plt.subplots(
        rows,
        1,
        figsize=(10, height_in),
        sharex=True,
        layout="constrained",
        gridspec_kw={"height_ratios": ratios} if ratios else None,
    )
    return fig, axes


def _legend(fig: Figure) -> None:
    """Each panel's legend to the right of it, outside the data (the constrained layout makes
    the room)."""
    for ax in fig.axes:
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)


def _fit_figure(report_dir: Path, outcome: Outcome) -> Path:
    """``fit.png``: measured torque vs the model, and the residual."""
    fit, ident = outcome.fit, outcome.ident
    t = fit.t_s
    fig, (ax1, ax2) = _figure(2, 6.5, [3, 1])
    ax1.plot(t, fit.torque_nm, lw=0.8, label="measured Kt·Iq\n(filtered)")
    ax1.plot(
        t,
        np.where(fit.keep, fit.model_nm, np.nan),
        lw=0.8,
        ls="--",
        label="model J·dω/dt + B·ω\n+ Mf·sign ω + Ma\n(fitted samples)",
    )
    ax1.set_ylabel("torque [N·m]")
    fig.suptitle(
        f"fit: J {ident.j_kgm2.value:.5g} kg·m², B {ident.b_nms_per_rad.value:.4g} "
        f"N·m·s/rad, Mf {ident.mf_nm.value:.4g} N·m, Ma {ident.ma_nm.value:.4g} N·m"
        f" (R² {ident.r2:.5f})"
    )
    resid = np.where(fit.keep, fit.torque_nm - fit.model_nm, np.nan)
    ax2.plot(t, resid, lw=0.6, color="k", label="measured - model")
    ax2.set_ylabel("residual [N·m]")
    ax2.set_xlabel("time [s]")
    _legend(fig)
    return _save(fig, report_dir / "fit.png")


def _recording_figure(report_dir: Path, tr: Trace, fit: FitData) -> Path:
    """``recording.png``: velocity (actual and demand) and current (measured and command) of
    the identification run, the samples the fit left out shaded."""
    fig, (a1, a2) = _figure(2, 5.5)
    a1.plot(tr.t_s, tr.velocity_rad_s, lw=0.8, label="velocity actual")
    demand = tr.get("position_demand_rad")
    if demand is not None and demand.size > 1:
        dt = 1.0 / tr.fs_hz
        a1.plot(tr.t_s, np.gradient(demand, dt), lw=0.8, ls="--", label="velocity demand")
    a1.set_ylabel("velocity [rad/s]")
    for name, label, style in (
        ("current_a", "current measured", "-"),
        ("current_cmd_a", "current command", "--"),
    ):
        cur = tr.get(name)
        if cur is not None:
            a2.plot(tr.t_s, cur, lw=0.6, ls=style, label=label)
    a2.set_ylabel("current [A]")
    a2.set_xlabel("time [s]")
    for k, ax in enumerate((a1, a2)):
        ymin, ymax = ax.get_ylim()
        ax.fill_between(
            fit.t_s,
            ymin,
            ymax,
            where=~fit.keep,
            color="0.85",
            step="mid",
            label="left out of the fit\n(slow / guard)" if k == 0 else None,
        )
        ax.set_ylim(ymin, ymax)
    fig.suptitle("identification run")
    _legend(fig)
    return _save(fig, report_dir / "recording.png")


def _tracking_figure(
    report_dir: Path, res: TuneResult, paths: tuple[str, str], counts_per_rad: float | None
) -> Path:
    """``tracking.png``: the validation move's tracking error without and with feedforward on
    one scale, and with feedforward alone on its own (it is thousands of times smaller)."""
    fig, (ax, zoom) = _figure(2, 6.5)
    scale, unit = (counts_per_rad, "counts") if counts_per_rad else (1.0, "rad")
    for path, label, axes in zip(
        paths,
        ("without feedforward", "with feedforward"),
        ((ax,), (ax, zoom)),
        strict=True,
    ):
        tr = read_trace(path)
        demand, actual = tr.get("position_demand_rad"), tr.get("position_rad")
        if demand is None or actual is None:
            continue
        for k, a in enumerate(axes):
            color = "C1" if label == "with feedforward" else "C0"
            a.plot(
                tr.t_s, (demand - actual) * scale, lw=0.8, color=color, label=None if k else label
            )
    ax.set_ylabel(f"tracking error [{unit}]")
    zoom.set_ylabel(f"with feedforward, zoomed [{unit}]")
    zoom.set_xlabel("time [s]")
    tk = res.tracking
    if tk is not None:
        fig.suptitle(
            f"validation move: peak {tk.peak_before_counts:.0f} -> "
            f"{tk.peak_after_counts:.2g} counts ({ratio_text(tk.ratio)})"
        )
    _legend(fig)
    return _save(fig, report_dir / "tracking.png")


def identify_plots(report_dir: Path, trace: Trace, outcome: Outcome) -> list[Path]:
    """``recording.png`` and ``fit.png`` of an identified trace (``identify --plot``) in
    ``report_dir``; their paths."""
    report_dir.mkdir(parents=True, exist_ok=True)
    return [
        _recording_figure(report_dir, trace, outcome.fit),
        _fit_figure(report_dir, outcome),
    ]


def write_plots(
    report_dir: Path, res: TuneResult, counts_per_rad: float | None = None
) -> list[Path]:
    """Write the PNGs of a finished tune and ``summary.md`` into ``report_dir``; returns their
    paths. Tracking errors are drawn in position counts if ``counts_per_rad`` is given, else
    in rad."""
    report_dir.mkdir(parents=True, exist_ok=True)
    out: list[Path] = []
    if res.outcome is not None:
        out.append(_fit_figure(report_dir, res.outcome))
        trace_path = res.files.get("trace")
        if trace_path:
            out.append(_recording_figure(report_dir, read_trace(trace_path), res.outcome.fit))
    before, after = res.files.get("validation_before"), res.files.get("validation_after")
    if before and after and res.tracking is not None:
        out.append(_tracking_figure(report_dir, res, (before, after), counts_per_rad))
    out.append(write_summary(report_dir, res, [p.name for p in out]))
    return out


def write_summary(report_dir: Path, res: TuneResult, images: list[str]) -> Path:
    """A one-page Markdown summary (``summary.md``) that links the figures."""
    lines = ["# canfftune report", ""]
    if res.outcome is not None:
        ident = res.outcome.ident
        lines += ["| parameter | value | ±95 % |", "|---|---|---|"]
        for name, est, unit in (
            ("J", ident.j_kgm2, "kg·m²"),
            ("B", ident.b_nms_per_rad, "N·m·s/rad"),
            ("Mf", ident.mf_nm, "N·m"),
            ("Ma", ident.ma_nm, "N·m"),
        ):
            lines.append(f"| {name} | {est.value:.6g} {unit} | {est.ci95[1] - est.value:.2g} |")
        lines += [
            "",
            f"Fit: R² {ident.r2:.6f}, residual {ident.rms_nm:.3g} N·m, condition "
            f"{ident.cond:.3g}, {ident.samples_used} samples ({ident.current} current).",
            "",
        ]
        if res.outcome.gains is not None:
            lines += ["| gain | value | unit |", "|---|---|---|"]
            lines += [
                f"| {g.name} | {g.value:.6g} | {g.unit} |"
                for g in res.outcome.gains.as_dict().values()
            ]
            lines.append("")
    if res.tracking is not None:
        tk = res.tracking
        lines += [
            f"Validation move: peak tracking error {tk.peak_before_counts:.1f} -> "
            f"{tk.peak_after_counts:.2f} counts ({tk.ratio:.0f}x), RMS "
            f"{tk.rms_before_counts:.1f} -> {tk.rms_after_counts:.2f} counts.",
            "",
        ]
    lines += [f"Drive left {res.final_state}; stored: {'yes' if res.stored else 'no'}.", ""]
    lines += [f"![{name}]({name})" for name in images]
    path = report_dir / "summary.md"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path
