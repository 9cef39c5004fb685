"""What one axis' run takes and gives: the recorded channels, the steps as error lines name
them (:class:`Step`), the options (:class:`TuneOptions`) and the result (:class:`TuneResult`)
of :class:`~canfftune.workflow.run.Run`."""

from __future__ import annotations

import enum
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..bus.clock import MONOTONIC, Clock
from ..motion.table import Polling
from .analysis import Outcome
from .guest import GuestSession
from .tracking import Tracking
from .validation import Proof

#: what a dry run without the probe cannot check
DRY_CURRENT = "dry run: the current could not be checked without moving (--dry-run --probe)"


class Step(enum.StrEnum):
    """The steps of a run, as the one error line names them."""

    CONNECT = "connect"
    CHECK = "check"
    BACKUP = "backup"
    PROBE = "probe"
    EXCITE = "excite"
    CAPTURE = "capture"
    IDENTIFY = "identify"
    VALIDATE = "validate"
    WRITE = "write"
    STORE = "store"


@dataclass(frozen=True)
class TuneOptions:
    """How to run: the run folder, store after a good validation, stop before the first motion,
    how the table path polls its program, the settling standstill before each validation move
    [s] (the position loop settles with the gains in force; not counted in the tracking error),
    the test program's repeats in one recording, the bus (kept in the backup as a hint), the
    clock every wait uses, the guest session on the bus (:mod:`.guest`: heartbeat supervision,
    EMCY policy, other masters; None: none), the 0x1010 subindex ``store`` saves (None: the
    profile's ``[canopen] store``), the bus' bit rate [bit/s] and the most refinement
    iterations (None: up to three, each only if the measured error says it pays;
    :mod:`.validation`)."""

    out_dir: Path
    store: bool = False
    dry_run: bool = False
    polling: Polling = field(default_factory=Polling)
    settle_s: float = 0.5
    repeat: int = 1
    bus: Mapping[str, Any] | None = None
    clock: Clock = MONOTONIC
    refine: int | None = None
    #: the bus' bit rate [bit/s] for the CSP bus budget (None: unknown)
    bitrate_bit_s: int | None = None
    guest: GuestSession | None = None
    store_subindex: int | None = None
    #: with ``dry_run``: run the probe move only, then write everything back
    probe: bool = False


@dataclass(frozen=True)
class TuneResult:
    """A finished run: the identification (None after a dry run), the gains written (drive
    units), the tracking, the files, whether stored, the final state, identity, backup, the
    notes of the guest session (EMCY warnings, the bus), what the motion path saw and what the
    validations proved (prediction, refinement)."""

    outcome: Outcome | None
    written: Mapping[str, float | int]
    tracking: Tracking | None
    files: Mapping[str, str]
    stored: bool
    final_state: str
    identity: tuple[int, int, int]
    backup: Mapping[str, float | int] = field(default_factory=dict)
    notes: tuple[str, ...] = ()
    #: what the motion path saw on the bus in each run (CSP: jitter, late setpoints, ...)
    stream: Sequence[Mapping[str, Any]] = ()
    #: the CSP stream's bus budget (None for the table path)
    budget: Mapping[str, Any] | None = None
    proof: Proof | None = None
    #: how the validation without feedforward settled after its move (one line)
    settling: str | None = None
