"""Speed of the simulated drive on the World (virtual time), and what its hold cycles change.

1. CSP: the paper axis' identification program (METHOD.md, about 6 s) streamed as a standard
   CiA 402 master would, at 500 Hz: per cycle an RPDO (target position) 0.3 ms before a SYNC,
   two TPDOs back (position + torque, statusword), through canopen's network on the host bus
   (its notifier thread receives), the drive's loop at 2500 Hz. Ideal host, then the measured
   host model. No canfftune code.
2. The table path: the same program as a table over SDO (block transfer), played and recorded.
3. What the table path's hold cycles change: the recording after enabling and starting 2 ms
   later (what a tool does) against the old drive's (no time between enable and start).

Prints wall time, factor faster than real time and loop cycles per second. Best of 3.
"""

from __future__ import annotations

import contextlib
import struct
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import canopen
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from sim_speed import identification_program  # noqa: E402

from canfftune_sim.axis import SimAxis  # noqa: E402
from canfftune_sim.config import load_sim_config  # noqa: E402
from canfftune_sim.session import SimSession  # noqa: E402

PROFILES = Path(__file__).resolve().parents[1] / "profiles"
CSP = PROFILES / "paper-axis-csp.toml"
TABLE = PROFILES / "paper-axis.toml"
P = 0.002


def _dl(sdo: canopen.sdo.SdoClient, index: int, sub: int, fmt: str, value: int) -> None:
    sdo.download(index, sub, struct.pack("<" + fmt, value))


def _map(sdo: canopen.sdo.SdoClient, com: int, mapping: int, cob: int, entries: list[int]) -> None:
    _dl(sdo, com, 1, "I", 0x80000000 | cob)
    _dl(sdo, com, 2, "B", 1)
    _dl(sdo, mapping, 0, "B", 0)
    for sub, entry in enumerate(entries, start=1):
        _dl(sdo, mapping, sub, "I", entry)
    _dl(sdo, mapping, 0, "B", len(entries))
    _dl(sdo, com, 1, "I", cob)


@contextlib.contextmanager
def _client(s: SimSession) -> Iterator[tuple[canopen.Network, canopen.RemoteNode]]:
    """A canopen client of node 1 on the session's host bus, disconnected on exit."""
    net = canopen.Network(s.world.host_bus())
    net.NOTIFIER_CYCLE = 0.05
    net.connect()
    try:
        node = canopen.RemoteNode(1, s.drive.node.object_dictionary)
        net.add_node(node)
        node.sdo.RESPONSE_TIMEOUT = 2.0
        yield net, node
    finally:
        net.disconnect()


def csp_run(targets: np.ndarray, timing: str) -> tuple[float, int, int, float]:
    """Wall time, loop ticks, TPDOs received, bus load of one streamed run."""
    with SimSession.from_profile(CSP, timing=timing) as s, _client(s) as (net, node):
        sdo = node.sdo
        _map(sdo, 0x1400, 0x1600, 0x201, [0x607A0020])
        _map(sdo, 0x1800, 0x1A00, 0x181, [0x60640020, 0x60770010])
        _map(sdo, 0x1801, 0x1A01, 0x281, [0x60410010])
        _dl(sdo, 0x60C2, 1, "B", 2)
        _dl(sdo, 0x60C2, 2, "b", -3)
        _dl(sdo, 0x6060, 0, "b", 8)
        node.nmt.state = "OPERATIONAL"
        s.clock.sleep(0.01)
        for cw in (0x06, 0x07, 0x0F):
            _dl(sdo, 0x6040, 0, "H", cw)
        p0 = struct.unpack("<i", sdo.upload(0x6064, 0))[0]
        got: list[bytes] = []
        net.subscribe(0x181, lambda cob, data, ts: got.append(bytes(data)))
        ticks0 = s.drive.clock.index
        t0 = s.clock.now() + 0.01
        wall0 = time.perf_counter()
        for k, target in enumerate(targets):
            s.clock.sleep_until(t0 + k * P - 3e-4)
            net.send_message(0x201, struct.pack("<i", p0 + int(target)))
            s.clock.sleep_until(t0 + k * P)
            net.send_message(0x80, b"")
        s.clock.sleep(0.01)
        wall = time.perf_counter() - wall0
        return wall, s.drive.clock.index - ticks0, len(got), s.bus_stats()["load"]


def table_run(table: np.ndarray) -> tuple[tuple[float, float, float, float], bytes]:
    """Wall times of the download, the play, the upload; world time of the transfers; and the
    recording."""
    with SimSession.from_profile(TABLE) as s, _client(s) as (_, node):
        wall0, world0 = time.perf_counter(), s.clock.now()
        data = table.astype("<i4").tobytes()
        with node.sdo.open(0x2010, 0, "wb", block_transfer=True, size=len(data)) as f:
            f.write(data)
        wall1, world1 = time.perf_counter(), s.clock.now()
        for sub, fmt, value in ((1, "B", 0x1F), (2, "I", len(table)), (3, "B", 1), (4, "B", 1)):
            _dl(node.sdo, 0x2020, sub, fmt, value)
        for cw in (0x06, 0x07, 0x0F):
            _dl(node.sdo, 0x6040, 0, "H", cw)
        s.clock.sleep(0.002)
        _dl(node.sdo, 0x2011, 1, "B", 1)
        s.clock.sleep(len(table) / 2500.0 + 0.01)
        wall2, world2 = time.perf_counter(), s.clock.now()
        with node.sdo.open(0x2021, 0, "rb", block_transfer=True) as f:
            rec = f.read()
        wall3, world3 = time.perf_counter(), s.clock.now()
        walls = (wall1 - wall0, wall2 - wall1, wall3 - wall2)
        return (*walls, (world1 - world0) + (world3 - world2)), rec


def main() -> None:
    cfg = load_sim_config(TABLE)
    p = identification_program(cfg.fs_hz, cfg.position_counts_per_rev)
    real_s = p.size / cfg.fs_hz
    targets = np.round(p[:: int(cfg.fs_hz * P)])
    print(f"identification program: {p.size} loop cycles = {real_s:.2f} s, {targets.size} SYNCs")
    for timing in ("ideal", "measured"):
        best = min((csp_run(targets, timing) for _ in range(3)), key=lambda r: r[0])
        wall, ticks, tpdos, load = best
        print(
            f"CSP 500 Hz, {timing:>8} host: {wall:6.2f} s wall, {real_s / wall:5.1f}x real time, "
            f"{ticks / wall:9.0f} loop cycles/s, {tpdos} TPDO1 of {targets.size}, "
            f"bus load {load:.1%}"
        )
    table = np.round(p * cfg.program_lsb_per_count).astype(np.int32)
    runs = [table_run(table) for _ in range(3)]
    (down, play, up, transfer_s), rec_bytes = min(runs, key=lambda r: r[0][1])
    print(
        f"table path: download {table.nbytes / 1e3:.0f} kB {down:.2f} s wall, play {play:.3f} s "
        f"wall ({real_s / play:.0f}x real time, {p.size / play:.0f} loop cycles/s), upload "
        f"{5 * 4 * table.size / 1e3:.0f} kB {up:.2f} s wall; the transfers take {transfer_s:.2f} "
        "s of bus time"
    )
    # the hold cycles between enabling and the program start
    rec = np.frombuffer(rec_bytes, dtype="<f4").reshape(-1, 5)
    old = SimAxis(cfg)
    old.enabled = True
    old.start_program(table, 0x1F, table.size)
    old.advance(table.size)
    ref = old.recording()
    dp = np.max(np.abs(rec[:, 1] - ref[:, 1]))
    di = np.max(np.abs(rec[:, 4] - ref[:, 4]))
    err_new = np.max(np.abs(rec[:, 0] - rec[:, 1]))
    err_old = np.max(np.abs(ref[:, 0] - ref[:, 1]))
    print(
        f"table path vs the old drive (start at enable): position actual differs by at most "
        f"{dp:.1f} counts, current by {di:.0f} current counts; peak tracking error "
        f"{err_new:.1f} vs {err_old:.1f} counts (no feedforward)"
    )


if __name__ == "__main__":
    main()
