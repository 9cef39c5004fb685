"""The one error tree: its classes, exit codes, and the CiA 301 abort texts (canopen's own)."""

from __future__ import annotations

import signal

from canopen.sdo.exceptions import SdoAbortedError

from canfftune import errors
from canfftune.errors import (
    CanfftuneError,
    IdentificationError,
    Interrupted,
    InterruptSignal,
    SdoAbort,
    TuneFailed,
    ValidationError,
)


def test_abort_texts_are_canopens():
    for code, text in SdoAbortedError.CODES.items():
        assert text.lower() in str(SdoAbort(code, "reading x")).lower()
    assert "unknown abort code" in str(SdoAbort(0x12345678, "reading x"))
    tables = [k for k, v in vars(errors).items() if isinstance(v, dict) and not k.startswith("_")]
    assert not tables  # no copy of the table


def test_the_tree_drawn_in_the_docstring_is_the_tree():
    doc = errors.__doc__ or ""
    for name, cls in vars(errors).items():
        if isinstance(cls, type) and issubclass(cls, CanfftuneError | KeyboardInterrupt):
            assert name in doc, f"{name} is not drawn in errors.py's docstring"
    assert issubclass(ValidationError, IdentificationError)


def test_exit_codes_of_interrupts_and_failed_runs():
    assert Interrupted(signum=signal.SIGTERM).exit_code == 143
    failed = TuneFailed("excite", InterruptSignal(signal.SIGHUP), "READY TO SWITCH ON")
    assert failed.exit_code == 129 and "excite failed: interrupted (SIGHUP)" in str(failed)
    assert failed.as_json()["cause"] == "interrupted (SIGHUP)"
    assert TuneFailed("write", ValidationError("no"), "x").exit_code == 1
