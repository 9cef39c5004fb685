"""The wheel holds the whole tree and works on its own: built from this checkout, installed into a
fresh venv, ``canfftune --help`` and ``canfftune tune --sim --dry-run`` run from it.

The fresh venv gets the wheel without dependencies (``--no-deps``); the dependencies are the
ones already installed here, made visible by a ``.pth`` line (offline-safe, and a ``.pth``
line adds a folder, not that folder's own ``.pth`` files, so this checkout's editable install
is not visible). Every command runs outside the checkout, so only the wheel can answer.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import sysconfig
import venv
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow


def _build_wheel(tmp: Path) -> Path:
    """Build from a clean copy of the sources (a stale build/ folder could add old modules)."""
    src = tmp / "src"
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info", "build")
    for name in ("canfftune", "sim"):
        shutil.copytree(ROOT / name, src / name, ignore=ignore)
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    try:  # offline when the build requirements are installed (the test extra has them)
        import setuptools
        import wheel  # noqa: F401

        offline = int(setuptools.__version__.split(".")[0]) >= 68
    except ImportError:
        offline = False
    args = ["--no-build-isolation"] if offline else []
    out = tmp / "dist"
    cmd = [sys.executable, "-m", "pip", "wheel", "--no-deps", *args, "-w", str(out), str(src)]
    subprocess.run(cmd, check=True, capture_output=True, text=True, timeout=600)
    (whl,) = out.glob("canfftune-*.whl")
    return whl


def _source_packages() -> set[str]:
    pkgs = {
        ".".join(p.parent.relative_to(ROOT).parts)
        for p in (ROOT / "canfftune").rglob("__init__.py")
    }
    return pkgs | {"canfftune_sim"}


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(the wheel, the fresh venv's bin folder)."""
    tmp = tmp_path_factory.mktemp("wheel")
    whl = _build_wheel(tmp)
    env = tmp / "venv"
    venv.EnvBuilder(with_pip=True).create(env)
    bin_dir = env / "bin"
    py = bin_dir / "python"
    site = subprocess.run(
        [str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout.strip()
    here = sysconfig.get_paths()["purelib"]  # the dependencies installed for these tests
    (Path(site) / "canfftune-test-deps.pth").write_text(here + "\n")
    pip = [str(py), "-m", "pip", "install", "--no-deps", "--no-index", "-q", str(whl)]
    subprocess.run(pip, check=True, capture_output=True, text=True, timeout=300)
    return whl, bin_dir


def test_the_wheel_holds_every_package(installed: tuple[Path, Path]) -> None:
    whl, _ = installed
    names = zipfile.ZipFile(whl).namelist()
    in_wheel = {n.rsplit("/", 1)[0].replace("/", ".") for n in names if n.endswith("__init__.py")}
    assert _source_packages() <= in_wheel, _source_packages() - in_wheel
    assert "canfftune/py.typed" in names
    assert any(n.startswith("canfftune_sim/") and n.endswith(".eds") for n in names)


def test_the_installed_program_runs(installed: tuple[Path, Path], tmp_path: Path) -> None:
    _, bin_dir = installed
    exe = str(bin_dir / "canfftune")
    where = subprocess.run(
        [
            str(bin_dir / "python"),
            "-c",
            "import canfftune, canfftune_sim; print(canfftune.__file__)",
        ],
        cwd=tmp_path,
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    assert where.startswith(str(bin_dir.parent)), where  # the wheel's copy, not this checkout
    help_ = subprocess.run([exe, "--help"], cwd=tmp_path, capture_output=True, text=True)
    assert help_.returncode == 0 and "tune" in help_.stdout, help_.stderr
    profile = ROOT / "profiles" / "paper-axis.toml"
    cmd = [exe, "tune", "--sim", "--dry-run", "--profile", str(profile), "--json"]
    dry = subprocess.run(
        cmd + ["--out", str(tmp_path)], cwd=tmp_path, capture_output=True, text=True
    )
    assert dry.returncode == 0, dry.stderr[-2000:]
    doc = json.loads(dry.stdout)
    assert doc["tracking"] is None and Path(doc["files"]["backup"]).is_file()
