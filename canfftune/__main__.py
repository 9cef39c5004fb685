"""The `canfftune` program: the console script and ``python -m canfftune``.

Until the command line has installed its own handlers, Ctrl-C, SIGTERM and SIGHUP end the
program with one line (and with ``--json`` the error object on stdout) and exit 128 + the signal
(nothing has been opened or written yet), so a press during the imports never shows a
traceback.
"""

import json
import os
import signal
import sys
from types import FrameType

from .errors import interrupt_text

_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


def _startup_signal(signum: int, frame: FrameType | None) -> None:
    if "--json" in sys.argv[1:]:  # scripts parse stdout: the same error object as a failed run
        err: dict[str, object] = {"step": None, "cause": interrupt_text(signum)}
        err |= {"drive_state": "untouched", "gains_restored": None, "exit_code": 128 + signum}
        os.write(1, (json.dumps({"error": err}) + "\n").encode())
    os.write(2, f"error: {interrupt_text(signum)}\n".encode())
    os._exit(128 + signum)


def main() -> None:
    """Run the command line (after the start-up signal guard)."""
    for s in _SIGNALS:
        signal.signal(s, _startup_signal)
    from .cli import main as cli

    try:
        cli(prog_name="canfftune")
    finally:  # done: a late press must not kill the exiting interpreter (it resets handlers)
        for s in _SIGNALS:
            signal.signal(s, signal.SIG_IGN)


if __name__ == "__main__":
    main()
