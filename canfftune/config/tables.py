"""The one way to read and validate a TOML table (profiles, their ``[csp]``, machine files).

A :class:`Table` wraps one parsed table and the dotted key it sits at; each accessor checks the
type and range of one key and remembers that the key was read, and :meth:`Table.done` refuses the
keys nobody read (misspellings, with a suggestion). Every problem is a
:class:`~canfftune.errors.ProfileError` naming the file, the dotted key, the bad value and what
is expected.
"""

from __future__ import annotations

import difflib
import math
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TypeVar

from ..errors import ProfileError

S = TypeVar("S", bound=str)
TWO_PI = 2.0 * math.pi


class _Missing:
    """The default of an accessor whose key is required."""


MISSING: Any = _Missing()


def _range_text(lo: float | None, hi: float | None, lo_open: bool) -> str:
    parts = []
    if lo is not None:
        parts.append(f"{'>' if lo_open else '>='} {lo:g}")
    if hi is not None:
        parts.append(f"<= {hi:g}")
    return " and ".join(parts)


def _short(value: Any, limit: int = 60) -> str:
    """``repr(value)``, cut to ``limit`` characters."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


class Table:
    """One TOML table being read: its file, its dotted key and which keys were read.

    ``hint`` is the document that describes the table (named in "unknown key" errors).
    """

    def __init__(self, path: str, key: str, data: Any, hint: str = "profiles/README.md") -> None:
        self.path, self.key, self.hint = path, key, hint
        if not isinstance(data, dict):
            raise ProfileError(path, key, f"= {data!r}: expected a table")
        self.data: dict[str, Any] = data
        self.used: set[str] = set()

    def name(self, key: str) -> str:
        """The dotted name of ``key`` in the file."""
        return f"{self.key}.{key}" if self.key else key

    def fail(self, key: str, msg: str) -> ProfileError:
        """The error for ``key`` (to raise)."""
        return ProfileError(self.path, self.name(key), msg)

    def has(self, key: str) -> bool:
        """Whether the table gives ``key``."""
        return key in self.data

    def raw(self, key: str, default: Any = MISSING) -> Any:
        """The value as parsed (``default`` if absent; a required key is "missing")."""
        self.used.add(key)
        if key not in self.data:
            if default is MISSING:
                raise self._missing(key)
            return default
        return self.data[key]

    def _missing(self, key: str) -> ProfileError:
        """A required key that is absent: a misspelling of it if the table has one."""
        unread = [k for k in self.data if k not in self.used]
        close = difflib.get_close_matches(key, unread, n=1)
        if close:
            return self.fail(close[0], f"unknown {self._kind(close[0])} (did you mean {key!r}?)")
        return self.fail(key, f"missing; add it (see {self.hint})")

    def _kind(self, key: str) -> str:
        """ "table" or "key", as the file has ``key``."""
        value = self.data[key]
        tables = isinstance(value, list) and value and all(isinstance(v, dict) for v in value)
        return "table" if isinstance(value, dict) or tables else "key"

    def table(self, key: str) -> Table:
        """A required sub-table."""
        return Table(self.path, self.name(key), self.raw(key), self.hint)

    def opt_table(self, key: str) -> Table | None:
        """A sub-table, or None if absent."""
        return self.table(key) if key in self.data else None

    def tables(self, key: str, lo: int = 1, hi: int | None = None) -> list[Table]:
        """An array of tables (``[[key]]``) with ``lo``..``hi`` entries."""
        raw = self.raw(key)
        count = len(raw) if isinstance(raw, list) else None
        if count is None or count < lo or (hi is not None and count > hi):
            want = f"{lo}..{hi}" if hi is not None and hi != lo else f"{lo} or more"
            raise self.fail(
                key,
                f"= {raw!r}: expected {want} [[{self.name(key)}]] tables",
            )
        return [Table(self.path, f"{self.name(key)}[{i}]", t, self.hint) for i, t in enumerate(raw)]

    def number(
        self,
        key: str,
        lo: float | None = None,
        hi: float | None = None,
        *,
        default: Any = MISSING,
        lo_open: bool = False,
    ) -> float:
        """A finite number within ``lo``..``hi`` (``lo`` excluded if ``lo_open``)."""
        v = self.raw(key, default)
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise self.fail(key, f"= {v!r}: expected a number")
        try:
            f = float(v)
        except OverflowError:
            raise self.fail(key, f"= {v!r}: far too large; expected a finite number") from None
        if not math.isfinite(f):
            raise self.fail(key, f"= {v!r}: expected a finite number")
        if (lo is not None and (f < lo or (lo_open and f == lo))) or (hi is not None and f > hi):
            raise self.fail(key, f"= {v!r}: expected {_range_text(lo, hi, lo_open)}")
        return f

    def opt_number(
        self, key: str, lo: float | None = None, hi: float | None = None, *, lo_open: bool = False
    ) -> float | None:
        """Like :meth:`number`, None if absent."""
        if key not in self.data:
            self.used.add(key)
            return None
        return self.number(key, lo, hi, lo_open=lo_open)

    def positive(self, key: str, hi: float | None = None, *, default: Any = MISSING) -> float:
        """A finite number > 0 (and <= ``hi``)."""
        return self.number(key, 0.0, hi, default=default, lo_open=True)

    def integer(self, key: str, lo: int, hi: int, default: Any = MISSING) -> int:
        """An integer within ``lo``..``hi``."""
        v = self.raw(key, default)
        if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
            raise self.fail(key, f"= {v!r}: expected an integer {lo}..{hi}")
        return v

    def boolean(self, key: str, default: Any = MISSING) -> bool:
        """``true`` or ``false``."""
        v = self.raw(key, default)
        if not isinstance(v, bool):
            raise self.fail(key, f"= {v!r}: expected true or false")
        return v

    def string(self, key: str, default: Any = MISSING) -> str:
        """A non-empty string."""
        v = self.raw(key, default)
        if not isinstance(v, str) or not v:
            raise self.fail(key, f"= {v!r}: expected a non-empty string")
        return v

    def choice(self, key: str, choices: Sequence[S], default: Any = MISSING) -> S:
        """One of ``choices`` (typed as the Literal they spell)."""
        v = self.raw(key, default)
        for c in choices:
            if v == c:
                return c
        raise self.fail(key, f"= {v!r}: expected one of {', '.join(choices)}")

    def distance(self, stem: str, lo_open: bool = True) -> float:
        """A length given as ``<stem>_rad`` or ``<stem>_rev`` (exactly one), in rad."""
        has_rad, has_rev = f"{stem}_rad" in self.data, f"{stem}_rev" in self.data
        if has_rad == has_rev:
            self.used.update({f"{stem}_rad", f"{stem}_rev"})
            raise self.fail(
                f"{stem}_rad", f"give exactly one of {self.name(stem)}_rad or {self.name(stem)}_rev"
            )
        if has_rad:
            return self.number(f"{stem}_rad", 0.0, lo_open=lo_open)
        rev = self.number(f"{stem}_rev", 0.0, lo_open=lo_open)
        if not math.isfinite(rev * TWO_PI):
            raise self.fail(f"{stem}_rev", f"= {rev!r}: far too large; expected a finite distance")
        return rev * TWO_PI

    def done(self, known: Sequence[str] = ()) -> None:
        """Refuse every key that was not read (with the closest known one, if any is close);
        ``known`` adds names that are valid here but were not read."""
        unknown = sorted(set(self.data) - self.used)
        if not unknown:
            return
        key = unknown[0]
        what = self._kind(key)
        close = difflib.get_close_matches(key, sorted(self.used | set(known)), n=1)
        hint = f"did you mean {close[0]!r}? (see {self.hint})" if close else f"see {self.hint}"
        # a table's contents say nothing the name does not: only a key's value is shown
        value = "" if what == "table" else f" (value {_short(self.data[key])})"
        raise self.fail(key, f"unknown {what}{value}; {hint}")


def read_toml(path: str | Path, what: str = "profile") -> dict[str, Any]:
    """Read and parse a TOML file; ProfileError naming it if it cannot be read, is not UTF-8
    text or is not valid TOML (``what`` names the kind of file in the message)."""
    p = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as err:
        raise ProfileError(p, "", f"cannot read the {what} ({err.strerror or err})") from err
    except UnicodeDecodeError as err:
        raise ProfileError(
            p,
            "",
            f"not a UTF-8 text file ({err.reason} at byte {err.start}); a {what} is TOML text",
        ) from err
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ProfileError(p, "", f"not valid TOML: {err}") from err
