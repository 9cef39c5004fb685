import math
from pathlib import Path

import pytest

from canfftune.bus.network import network
from canfftune.bus.simulated import simulated_bus
from canfftune.config.profile import load_profile
from canfftune.drive.drive import Drive
from canfftune.motion.path import QuietReporter
from canfftune.workflow.run import Run, TuneOptions

pytest.importorskip("matplotlib")


def test_report_pngs(tmp_path):
    from canfftune.workflow.report import write_plots

    prof = load_profile("profiles/paper-axis.toml")
    with simulated_bus([(Path(prof.path), None)]) as sim, network(sim.config) as net:
        drive = Drive(net, prof, clock=sim.clock)
        opts = TuneOptions(out_dir=tmp_path, clock=sim.clock)
        res = Run(drive, opts, QuietReporter()).execute()
    paths = write_plots(tmp_path, res, 10000 / (2 * math.pi))
    assert {p.name for p in paths} == {"fit.png", "recording.png", "tracking.png", "summary.md"}
    summary = (tmp_path / "summary.md").read_text()
    assert "![tracking.png](tracking.png)" in summary and "| J |" in summary
    for p in paths[:-1]:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 10_000
