"""Tuning a machine: several axes on one bus (the file: :mod:`canfftune.config.machine`).

:func:`run_machine` runs one :class:`~.run.Run` per axis, batch by batch
(:meth:`~canfftune.config.machine.Machine.batches`): only axes of one ``independent`` group move
at the same time, each in its own thread. A failing axis is made safe by its Run (stopped,
disabled, gains restored); the others are then left untouched (``on_failure = "stop"``) or
tuned (``"continue"``), and every outcome says which. Ctrl-C stops the machine: the running
axes are made safe, the rest stay untouched.
"""

from __future__ import annotations

import dataclasses
import enum
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import canopen

from ..config.machine import Machine, MachineAxis
from ..drive.drive import Drive
from ..errors import CanfftuneError, Interrupted, MachineFailed, TuneFailed
from ..motion.path import MotionPath, Reporter
from ..motion.select import make_path
from .run import Run, TuneOptions, TuneResult


class AxisStatus(enum.StrEnum):
    """What became of one axis."""

    TUNED = "tuned"
    DRY_RUN = "dry-run"
    FAILED = "failed"
    UNTOUCHED = "untouched"


@dataclass(frozen=True)
class AxisOutcome:
    """What happened to one axis: its status, the run's result (if it completed), the one-line
    error (failed) or why it was not run (untouched), the exit code, what the motion path saw
    on the bus, its output folder and the files written (also for a failed axis)."""

    axis: MachineAxis
    status: AxisStatus
    result: TuneResult | None = None
    error: str | None = None
    exit_code: int = 0
    stream_stats: tuple[Mapping[str, Any], ...] = ()
    out_dir: Path | None = None
    files: Mapping[str, str] = dataclasses.field(default_factory=dict)


@dataclass(frozen=True)
class MachineResult:
    """A machine run: the machine, one outcome per axis (in the file's order)."""

    machine: Machine
    outcomes: tuple[AxisOutcome, ...]

    def failure(self) -> MachineFailed | None:
        """The error to raise after reporting, if an axis failed (exit 1, or 128 + the signal
        after an interrupt)."""
        failed = [o for o in self.outcomes if o.status is AxisStatus.FAILED]
        if not failed:
            return None
        others = [
            f"{o.axis.name} {o.status}" for o in self.outcomes if o.status is not AxisStatus.FAILED
        ]
        text = "; ".join(
            f"axis {o.axis.name} (node {o.axis.node_id}) failed: {o.error}" for o in failed
        )
        code = max((o.exit_code for o in failed if o.exit_code > 128), default=1)
        return MachineFailed(text + (f"; {', '.join(others)}" if others else ""), code)


#: ``(axis, alone) -> Reporter``: ``alone`` is False while other axes move at the same time
ReporterFactory = Callable[[MachineAxis, bool], Reporter]


class _Cancellable:
    """A Reporter that raises Interrupted at its next step or progress once cancelled (how a
    Ctrl-C reaches the runs of a group, which run in threads)."""

    def __init__(self, inner: Reporter, cancel: threading.Event) -> None:
        self.inner, self.cancel = inner, cancel

    def _check(self) -> None:
        if self.cancel.is_set():
            raise Interrupted("interrupted")

    def step(self, text: str) -> None:
        """The inner step, unless cancelled."""
        self._check()
        self.inner.step(text)

    def progress(self, label: str, total: float, unit: str) -> Callable[[float, float], None]:
        """The inner progress, each update checking for a cancel."""
        cb = self.inner.progress(label, total, unit)

        def update(done: float, total: float) -> None:
            self._check()
            cb(done, total)

        return update

    def end_progress(self) -> None:
        """The inner end."""
        self.inner.end_progress()


def _run_axis(
    axis: MachineAxis,
    net: canopen.Network,
    opts: TuneOptions,
    ui: Reporter,
    confirm: Callable[[str], bool] | None,
) -> AxisOutcome:
    out = opts.out_dir / axis.name
    axis_opts = dataclasses.replace(opts, out_dir=out)
    path: MotionPath | None = None
    run: Run | None = None
    try:
        drive = Drive(net, axis.profile, clock=opts.clock)
        path = make_path(drive, opts.polling, opts.clock)
        ask = None if confirm is None else (lambda text: confirm(f"[{axis.name}] {text}"))
        run = Run(drive, axis_opts, ui, ask, path=path)
        res = run.execute()
    except TuneFailed as err:
        files = dict(run.files) if run is not None else {}
        stats = _stats(path)
        return AxisOutcome(
            axis, AxisStatus.FAILED, None, str(err), err.exit_code, stats, out, files
        )
    except CanfftuneError as err:  # before the run touched anything (e.g. a [csp] problem)
        return AxisOutcome(
            axis,
            AxisStatus.FAILED,
            None,
            f"{err}; drive left untouched",
            err.exit_code,
            _stats(path),
            out,
        )
    status = AxisStatus.DRY_RUN if res.outcome is None else AxisStatus.TUNED
    return AxisOutcome(axis, status, res, None, 0, _stats(path), out, dict(res.files))


def _stats(path: MotionPath | None) -> tuple[Mapping[str, Any], ...]:
    return tuple(path.stats()) if path is not None else ()


def run_machine(
    machine: Machine,
    net: canopen.Network,
    opts: TuneOptions,
    reporter: ReporterFactory,
    confirm: Callable[[str], bool] | None = None,
) -> tuple[AxisOutcome, ...]:
    """Tune every axis on ``net`` (batch by batch, see the module docstring); each axis writes
    into ``opts.out_dir / axis.name``. Never raises for one axis' failure: the outcome says
    it. Ctrl-C stops the machine (the running axes are made safe, the rest untouched)."""
    outcomes: dict[str, AxisOutcome] = {}
    stop_reason: str | None = None
    for batch in machine.batches():
        if stop_reason is not None:
            for axis in batch:
                outcomes[axis.name] = AxisOutcome(axis, AxisStatus.UNTOUCHED, error=stop_reason)
            continue
        if len(batch) == 1:
            results = [_run_axis(batch[0], net, opts, reporter(batch[0], True), confirm)]
        else:
            results = _run_group(batch, net, opts, reporter, confirm)
        for r in results:
            outcomes[r.axis.name] = r
        stop_reason = _stop_reason(results, machine)
    return tuple(outcomes[a.name] for a in machine.axes)


def _stop_reason(results: Sequence[AxisOutcome], machine: Machine) -> str | None:
    failed = [r for r in results if r.status is AxisStatus.FAILED]
    interrupted = [r for r in failed if r.exit_code > 128]
    if not (interrupted or (failed and machine.on_failure == "stop")):
        return None
    names = ", ".join(r.axis.name for r in failed)
    if interrupted:
        return f"not run: interrupted during {names}"
    return f'not run: axis {names} failed (on_failure = "stop")'


def _run_group(
    batch: Sequence[MachineAxis],
    net: canopen.Network,
    opts: TuneOptions,
    reporter: ReporterFactory,
    confirm: Callable[[str], bool] | None,
) -> list[AxisOutcome]:
    """Independent axes at the same time, one thread each."""
    cancel = threading.Event()
    results: dict[str, AxisOutcome] = {}

    def work(axis: MachineAxis) -> None:
        ui = _Cancellable(reporter(axis, False), cancel)
        results[axis.name] = _run_axis(axis, net, opts, ui, confirm)

    threads = [
        threading.Thread(target=work, args=(a,), name=f"canfftune-axis-{a.name}") for a in batch
    ]
    for t in threads:
        t.start()
    try:
        for t in threads:
            while t.is_alive():
                t.join(0.1)
    except KeyboardInterrupt:
        cancel.set()
        for t in threads:
            t.join()
    return [results[a.name] for a in batch]
