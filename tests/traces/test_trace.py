import numpy as np
import pytest
from numpy.testing import assert_array_equal

from canfftune.errors import TraceError
from canfftune.traces.trace import make_trace, read_trace, require_current, write_trace


def _trace(n=100):
    t = np.arange(n) / 2500.0
    rng = np.random.default_rng(0)
    return make_trace(
        {"t_s": t, "velocity_rad_s": rng.normal(size=n), "current_a": rng.normal(size=n)},
        {"kt_nm_per_a": "0.5"},
    )


@pytest.mark.parametrize("suffix", [".csv", ".npz"])
def test_round_trip_exact(tmp_path, suffix):
    tr = _trace()
    p = write_trace(tmp_path / f"t{suffix}", tr)
    back = read_trace(p)
    for k in tr.columns:
        assert_array_equal(back.columns[k], tr.columns[k])
    assert back.metadata["kt_nm_per_a"] == "0.5"
    assert back.fs_hz == pytest.approx(2500.0)
    assert not list(tmp_path.glob(".*tmp"))


def test_errors(tmp_path):
    f = tmp_path / "a.csv"
    f.write_text("# only comments\n")
    with pytest.raises(TraceError, match="no header"):
        read_trace(f)
    f.write_text("t_s,velocity\n0,1\n")
    with pytest.raises(TraceError, match="unknown column 'velocity'"):
        read_trace(f)
    f.write_text("t_s,velocity_rad_s\n0,1\n")
    with pytest.raises(TraceError, match="no current column"):
        require_current(read_trace(f))  # readable (a validation trace), not identifiable
    f.write_text("t_s,velocity_rad_s,current_a\n0,1,2\n1,x,3\n")
    with pytest.raises(TraceError, match="comma-separated numbers"):
        read_trace(f)
    with pytest.raises(TraceError, match="cannot read"):
        read_trace(tmp_path / "missing.csv")
    t = np.array([0.0, 0.1, 0.3, 0.4])
    tr = make_trace({"t_s": t, "velocity_rad_s": t, "current_a": t})
    with pytest.raises(TraceError, match="not uniformly sampled"):
        _ = tr.fs_hz
