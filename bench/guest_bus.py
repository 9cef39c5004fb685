"""What a `canfftune tune --sim` run does to the bus, measured on the simulated wire: frames by
service, the load over the run, the heartbeats' load and how late they get on the wire behind
block transfers, at 1 Mbit/s and 125 kbit/s (the paper axis' profile unless one is given).

    python bench/guest_bus.py [PROFILE]
"""

from __future__ import annotations

import collections
import json
import sys
from typing import Any

import numpy as np
from click.testing import CliRunner

from canfftune.cli import main
from canfftune_sim.session import SimSession

SERVICES = {
    0x000: "NMT",
    0x080: "SYNC/EMCY",
    0x580: "SDO answer",
    0x600: "SDO request",
    0x700: "heartbeat",
}


def measure(profile: str, bitrate: int) -> dict[str, Any]:
    made: list[SimSession] = []
    real = SimSession.__init__

    def init(self: SimSession, axes: Any, **kw: Any) -> None:
        real(self, axes, **kw)
        self.world.wire.start_frames()
        made.append(self)

    SimSession.__init__ = init  # type: ignore[method-assign]
    try:
        r = CliRunner().invoke(
            main, ["tune", "--sim", "--profile", profile, "--bitrate", str(bitrate), "--json",
                   "--no-bus-log"],
        )  # fmt: skip
    finally:
        SimSession.__init__ = real  # type: ignore[method-assign]
    doc = json.loads(r.stdout)
    session = made[0]
    stats = session.bus_stats()
    frames = session.world.wire.take_frames()
    by = collections.Counter(SERVICES.get(m.arbitration_id & 0x780, "other") for _, _, m in frames)
    beats = np.array([t for t, _, m in frames if m.arbitration_id == 0x77F])
    k = np.arange(beats.size)
    late = beats - k * 0.05 - np.min(beats - k * 0.05)
    span = frames[-1][0] - frames[0][0]
    hb_bits = sum(
        session.world.wire.frame_time_s(m)
        for _, _, m in frames
        if m.arbitration_id & 0x780 == 0x700
    )
    return {
        "bitrate": bitrate,
        "ok": "error" not in doc,
        "frames": stats["frames"],
        "run_s": span,
        "load": stats["wire_time_s"] / span,
        "heartbeat_load": hb_bits / span,
        "by_service": dict(by),
        "tool_heartbeat_late_max_ms": 1e3 * float(late.max()),
        "heartbeat_timeout_ms": doc.get("bus", {}).get("heartbeat_timeout_ms"),
    }


if __name__ == "__main__":
    prof = sys.argv[1] if len(sys.argv) > 1 else "profiles/paper-axis.toml"
    for rate in (1_000_000, 125_000):
        m = measure(prof, rate)
        print(
            f"{rate / 1e3:g} kbit/s: {m['frames']} frames in {m['run_s']:.1f} s of bus time, "
            f"load {100 * m['load']:.1f} %, heartbeats {100 * m['heartbeat_load']:.2f} %, "
            f"tool heartbeat up to {m['tool_heartbeat_late_max_ms']:.1f} ms late "
            f"(loss after {m['heartbeat_timeout_ms']} ms), run ok: {m['ok']}"
        )
        print("   ", ", ".join(f"{k} {v}" for k, v in sorted(m["by_service"].items())))
