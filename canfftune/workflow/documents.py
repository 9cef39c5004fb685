"""The JSON documents the commands print and the report files hold (one place for the keys):
an identification, a tune run, a machine run, and the ``error`` object of a failed run."""

from __future__ import annotations

from typing import Any

from ..errors import CanfftuneError, TuneFailed, interrupt_text, signum_of
from ..identify.fit import PARAMETER_NAMES
from .analysis import Outcome
from .machine import AxisOutcome, AxisStatus, MachineResult
from .run import TuneResult


def current_loop_json(out: Outcome) -> dict[str, Any] | None:
    """The ``current_loop`` object: tau [s] with its interval, dead time [cycles], the lead [s]
    and whether the drive applies it (None without a current loop)."""
    loop = out.current_loop
    if loop is None:
        return None
    doc: dict[str, Any] = {
        "tau_s": loop.tau_s,
        "tau_stderr_s": loop.tau_stderr_s,
        "ci95_s": list(loop.tau_ci95_s),
        "dead_cycles": loop.dead_cycles,
        "source": loop.source,
        "lead_s": loop.lead_s,
        "lead_applied": out.lead_applied,
    }
    if not out.lead_applied:
        j, b = out.ident.j_kgm2.value, out.ident.b_nms_per_rad.value
        doc["note"] = (
            f"the drive has no feedforward-lead parameter: its feedforward torque acts "
            f"{loop.lead_s * 1e3:.2f} ms late (J*jerk*lag + B*acc*lag, e.g. "
            f"{b * loop.lead_s:.3g} N·m per rad/s² and {j * loop.lead_s:.3g} N·m per "
            "rad/s³); the validation's residual error is mostly this lag"
        )
    return doc


def outcome_json(out: Outcome) -> dict[str, Any]:
    """The JSON object of `identify --json` (and the common keys of `tune --json`)."""
    ident = out.ident
    return {
        "parameters": ident.values(),
        "stderr": ident.stderrs(),
        "ci95": {k: list(e.ci95) for k, e in zip(PARAMETER_NAMES, ident.estimates, strict=True)},
        "gains": {}
        if out.gains is None
        else {name: {"value": g.value, "unit": g.unit} for name, g in out.gains.as_dict().items()},
        "current_loop": current_loop_json(out),
        "checks": [c.as_dict() for c in out.checks],
        "trusted": out.trusted,
        "fit": {
            "r2": ident.r2,
            "rms_nm": ident.rms_nm,
            "cond": ident.cond,
            "samples": ident.samples_used,
            "samples_excluded": ident.samples_excluded,
            "current": ident.current,
            "cutoff_hz": ident.cutoff_hz,
            "fs_hz": ident.fs_hz,
            "velocity": out.velocity_source,
            # a capture slower than the loop: the aliased ripple's jerk coefficient (None: none)
            "jerk_term_nm_per_rad_s3": None
            if ident.jerk_term is None
            else {"value": ident.jerk_term.value, "stderr": ident.jerk_term.stderr},
        },
    }


def result_json(res: TuneResult) -> dict[str, Any]:
    """The JSON object of ``tune --json`` (the keys of ``identify --json`` and the run's)."""
    out: dict[str, Any] = outcome_json(res.outcome) if res.outcome is not None else {}
    out["tracking"] = res.tracking.as_dict() if res.tracking is not None else None
    out["validation"] = res.proof.as_dict() if res.proof is not None else None
    out["settling"] = res.settling  # how the validation without feedforward settled
    out["files"] = {
        "trace": res.files.get("trace"),
        "backup": res.files.get("backup"),
        "report": res.files.get("report"),
    }
    out["written"] = dict(res.written)
    out["stored"] = res.stored
    out["drive_state"] = res.final_state
    if res.stream:
        out["stream"] = [dict(s) for s in res.stream]
    if res.budget is not None:
        out["bus_budget"] = dict(res.budget)
    out["notes"] = list(res.notes)  # EMCY warnings, what the tool saw on the bus
    return out


def axis_json(o: AxisOutcome) -> dict[str, Any]:
    """One axis in the format of a single ``tune --json``, plus which axis and what happened."""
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
            "status": o.status.value,
            "error": o.error,
        }
    )
    if o.stream_stats:
        doc["csp"] = [dict(s) for s in o.stream_stats]
    return doc


def machine_json(m: MachineResult) -> dict[str, Any]:
    """The JSON object of ``tune --machine --json``: the machine and one entry per axis."""
    return {
        "machine": m.machine.name,
        "file": m.machine.path,
        "ok": all(o.status not in (AxisStatus.FAILED, AxisStatus.UNTOUCHED) for o in m.outcomes),
        "axes": [axis_json(o) for o in m.outcomes],
        "files": {},
    }


def error_json(err: BaseException) -> dict[str, Any]:
    """The ``error`` object of ``--json`` for a run that failed or never started: step (None
    if it never started), cause, drive state, whether the old gains are back, exit code."""
    if isinstance(err, TuneFailed):
        return err.as_json()
    if isinstance(err, KeyboardInterrupt):
        signum = signum_of(err)
        cause, code = interrupt_text(signum), 128 + signum
    else:
        cause, code = str(err), err.exit_code if isinstance(err, CanfftuneError) else 1
    return {
        "step": None,
        "cause": cause,
        "drive_state": "untouched",
        "gains_restored": None,
        "exit_code": code,
    }
