"""Helpers of the tests of the tool as a guest on the bus (tests/cli/test_guest_*.py).

- :func:`fast_profile`: the paper axis at 1 kHz with a quarter of the travel, written as a
  profile file (a whole ``tune --sim`` takes about two seconds);
- :func:`patched_sessions`: ``canfftune tune --sim`` in this process with more on the simulated
  bus: injected faults, more simulated drives, drive options, a set-up of the World (a "PLC"
  host bus sending SYNC, NMT or SDO requests) before the tool's bus opens;
- :func:`tune`: the command line in this process (click's runner), ``--json``.
"""

from __future__ import annotations

import copy
import json
import tomllib
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import can
from click.testing import CliRunner, Result

from canfftune.cli import main
from canfftune_sim.session import SimSession, read_axis

ROOT = Path(__file__).resolve().parents[2]
PAPER = tomllib.loads((ROOT / "profiles" / "paper-axis.toml").read_text())


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_value(x)}" for k, x in v.items()) + " }"
    return repr(v)


def toml_text(doc: dict[str, Any], prefix: str = "") -> str:
    """A profile document as TOML (tables, arrays of tables, inline tables in [objects])."""
    lines, subs = [], []
    for k, v in doc.items():
        if isinstance(v, dict) and prefix != "objects.":
            subs.append(f"\n[{prefix}{k}]\n" + toml_text(v, f"{prefix}{k}."))
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            subs += [f"\n[[{prefix}{k}]]\n" + toml_text(x, f"{prefix}{k}.") for x in v]
        else:
            lines.append(f"{k} = {_value(v)}")
    return "\n".join(lines) + "\n" + "".join(subs)


def fast_profile(tmp: Path, name: str = "fast-axis", **tables: dict[str, Any]) -> Path:
    """The fast axis (module docstring) as ``tmp/NAME.toml``; ``tables`` are merged in (e.g.
    ``canopen={"store": "all"}``)."""
    d = copy.deepcopy(PAPER)
    d["drive"]["name"] = name
    d["scaling"]["fs_hz"] = d["sim"]["fs_hz"] = 1000.0
    d["scaling"]["velocity_delay_s"] = 0.0005
    for seg in d["program"]["segment"]:
        seg["distance_rev"] *= 0.25
    d["program"]["validation"]["distance_rev"] *= 0.25
    d["program"]["rest_s"] = 0.05
    for key, table in tables.items():
        d.setdefault(key, {}).update(table)
    path = tmp / f"{name}.toml"
    path.write_text(toml_text(d), encoding="utf-8")
    return path


def patched_sessions(
    monkeypatch: Any,
    *,
    extra: Iterable[tuple[Path, int]] = (),
    setup: Callable[[SimSession], None] | None = None,
    **session_kwargs: Any,
) -> list[SimSession]:
    """Every SimSession made from now on gets the drives ``extra`` ``(profile, node id)`` too,
    ``session_kwargs`` (``faults=``, ``options=``) and then ``setup(session)``; the list fills
    with the sessions made."""
    made: list[SimSession] = []
    real = SimSession.__init__

    def init(self: SimSession, axes: Any, **kwargs: Any) -> None:
        more = [read_axis(p, n) for p, n in extra]
        real(self, [*axes, *more], **{**kwargs, **session_kwargs})
        made.append(self)
        if setup is not None:
            setup(self)

    monkeypatch.setattr(SimSession, "__init__", init)
    return made


def plc(session: SimSession) -> can.BusABC:
    """Another host on the simulated bus (a PLC): its frames are world-timed."""
    return session.world.host_bus()


def plc_sync(period_s: float) -> Callable[[SimSession], None]:
    """A session set-up: the PLC sends SYNC (0x080) every ``period_s`` [s], and the wire keeps
    its frames."""

    def setup(session: SimSession) -> None:
        plc(session).send_periodic(
            can.Message(arbitration_id=0x80, data=b"", is_extended_id=False), period_s
        )
        session.world.wire.start_frames()

    return setup


def tune(*args: Any) -> Result:
    """``canfftune tune --sim ARGS --json`` in this process."""
    return CliRunner().invoke(main, ["tune", "--sim", *map(str, args), "--json"])


def error_line(stderr: str) -> str:
    """The one ``error:`` line of a failed command (no traceback)."""
    assert "Traceback" not in stderr, stderr
    lines = [ln for ln in stderr.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1, stderr
    return lines[0]
