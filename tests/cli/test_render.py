import io
import math

from rich.console import Console

from canfftune.cli import render
from canfftune.config.profile import load_profile
from canfftune.drive.units import DriveUnits
from canfftune.workflow.tracking import Tracking


def _text(table) -> str:
    buf = io.StringIO()
    Console(file=buf, width=200).print(table)
    return buf.getvalue()


def test_tracking_table_shows_mm_on_a_linear_axis_and_rad_on_a_rotary_one():
    tr = Tracking(2000.0, 0.5, 900.0, 0.25)
    linear = DriveUnits.from_profile(load_profile("profiles/vertical-axis.toml"))
    rotary = DriveUnits.from_profile(load_profile("profiles/paper-axis.toml"))
    assert linear.mm_per_rad == 10.0 / (2 * math.pi) and rotary.mm_per_rad is None
    mm = _text(render.tracking_table(tr, linear.counts_per_rad, linear.mm_per_rad))
    rad = _text(render.tracking_table(tr, rotary.counts_per_rad, rotary.mm_per_rad))
    # 2000 counts of a 10 000-count revolution on a 10 mm lead: 2 mm
    assert "peak [mm]" in mm and "│          2 │" in mm and "[rad]" not in mm
    assert "peak [rad]" in rad and "│      1.257 │" in rad and "[mm]" not in rad
