"""Writing files so that a crash or a second run never loses one: atomic writes (temporary file
and rename), exclusive creates that refuse an existing file (backups), and one new run folder per
run."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any


def atomic_write(path: str | Path, write: Callable[[IO[bytes]], None]) -> Path:
    """Write a file via a temporary file in the same folder and a rename."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, p)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return p


def write_new(path: str | Path, data: bytes) -> Path:
    """Create ``path`` with ``data``, atomically, refusing an existing file (FileExistsError):
    written to a temporary file, then hard-linked into place (a link never replaces a file),
    or, where the file system has no hard links, created with ``open(path, "xb")``."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        try:
            os.link(tmp, p)
        except FileExistsError:
            raise
        except OSError:  # no hard links here: exclusive create (not atomic, but never replaces)
            with open(p, "xb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
    finally:
        Path(tmp).unlink(missing_ok=True)
    return p


def new_run_dir(parent: str | Path, name: str, stamp: str) -> Path:
    """A new, empty run folder ``parent/name-stamp`` (``-2``, ``-3``... if that exists): each run
    writes into its own, so no run replaces another's backup."""
    base = Path(parent)
    base.mkdir(parents=True, exist_ok=True)
    for n in range(1, 1000):
        p = base / (f"{name}-{stamp}" if n == 1 else f"{name}-{stamp}-{n}")
        try:
            p.mkdir()
        except FileExistsError:
            continue
        return p
    raise FileExistsError(f"no free run folder name {name}-{stamp}-N in {base}")


def write_json(path: str | Path, obj: Any) -> Path:
    """Write ``obj`` as indented, key-sorted JSON, atomically (replacing the file)."""
    text = json.dumps(obj, indent=2, sort_keys=True).encode()

    def write(f: IO[bytes]) -> None:
        f.write(text)

    return atomic_write(path, write)


def write_new_json(path: str | Path, obj: Any) -> Path:
    """Like :func:`write_json`, but refuse an existing file (FileExistsError): for backups."""
    return write_new(path, json.dumps(obj, indent=2, sort_keys=True).encode())
