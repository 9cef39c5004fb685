"""The store step of a run: what ``--store`` saves (:mod:`canfftune.drive.store`) and saying so."""

from __future__ import annotations

from ..bus.clock import Clock
from ..config.canopen import store_group_name
from ..drive.drive import Drive
from ..drive.store import StoreRequest, store
from ..errors import DriveError
from ..motion.path import Reporter


def store_request(drive: Drive, wanted: bool, subindex: int | None) -> StoreRequest | None:
    """What ``--store`` saves on ``drive`` (None: nothing: not asked, or the profile maps no
    ``store_parameters``), built without I/O: the group ``subindex`` (None: the profile's
    ``[canopen] store``). The communication groups (1 all, 2 communication) are refused for a
    CSP drive: they would save the tool's PDO mapping."""
    if not (wanted and drive.has("store_parameters")):
        return None
    profile = drive.profile
    cfg = profile.canopen
    sub = subindex or cfg.store_subindex
    if sub in (1, 2) and profile.drive.motion == "csp":
        raise DriveError(
            f"--store would save the {store_group_name(sub)} parameters (0x1010:{sub}) of a "
            "CSP drive, and with them the tool's PDO mapping: store the application parameters"
        )
    return StoreRequest(sub, cfg.store_timeout_s, drive.ref("store_parameters").index)


def save(drive: Drive, req: StoreRequest, clock: Clock, ui: Reporter) -> None:
    """Save (never "all" without saying so) and say how long the drive took."""
    if req.subindex in (1, 2):
        ui.step(
            f"note: 0x1010:{req.subindex} saves the communication parameters as they are now "
            "too (heartbeat, SYNC, PDOs), as asked"
        )
    done = store(drive, req, clock)
    again = " (sent again after a lost answer)" if done.resent else ""
    ui.step(f"saved: the drive answered after {done.answer_s:.2f} s{again}")
