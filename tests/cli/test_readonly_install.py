"""[hostile] 7.: lbl installed (not editable) into a folder its user cannot write — a
container image, a shared site-packages — maps a drive: the compiled kernels go to the user's
cache (one notice), not beside the read-only sources."""

from __future__ import annotations

import os
import shutil
import stat
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from formats.drive import write_drive
from formats.vehicle_config import write_vehicle_config
from lbl.landmarks import Kind, Landmark
from tests.lbl import tfm_scenarios as sc

ROOT = Path(__file__).resolve().parents[2]
NOBODY = 65534


def _open_to_all(path: Path) -> None:
    """Let any user read ``path`` and everything under it (and enter its folders)."""
    for p in [path, *path.rglob("*")]:
        mode = p.stat().st_mode
        extra = stat.S_IROTH | (stat.S_IXOTH if p.is_dir() else 0)
        p.chmod(mode | extra)


def _read_only(path: Path) -> None:
    for p in [path, *path.rglob("*")]:
        p.chmod(p.stat().st_mode & ~(stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH))


@pytest.fixture
def open_tmp() -> Iterator[Path]:
    """A scratch folder other users can enter (pytest's are the owner's only)."""
    path = Path(tempfile.mkdtemp(prefix="lbl-readonly-"))
    path.chmod(0o755)
    yield path
    for p in [path, *path.rglob("*")]:
        if not p.is_symlink():
            p.chmod(p.stat().st_mode | stat.S_IWUSR)
    shutil.rmtree(path, ignore_errors=True)


@pytest.mark.skipif(
    not os.environ.get("LBL_SLOW_TESTS"),
    reason="slow: compiles every kernel of lbl map from nothing (2-3 minutes on 2 cores); "
    "run with LBL_SLOW_TESTS=1",
)
def test_a_read_only_install_maps_a_drive(open_tmp: Path) -> None:
    tmp_path = open_tmp
    site = tmp_path / "site"
    # built from a copy: setuptools builds in the source tree (build/), which stays untouched
    src = tmp_path / "src"
    shutil.copytree(
        ROOT,
        src,
        ignore=shutil.ignore_patterns(
            ".venv", ".git", "out", "build", "*.egg-info", "__pycache__", ".*_cache", ".hypothesis"
        ),
    )
    pip = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
         "--target", str(site), str(src)],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    if pip.returncode != 0:
        pytest.fail(f"pip could not install lbl: {pip.stderr[-800:]}")
    assert (site / "lbl" / "kernels.py").is_file() and not list(site.rglob("*.nbi"))
    work = tmp_path / "work"
    work.mkdir()
    cfg = sc.config(sc.sensor("lidar", [Kind.PO]))
    lms = [Landmark(Kind.PO, "pole", np.array([[40.0 + 15 * i, 2.0]])) for i in range(4)]
    write_drive(sc.Scenario(lms, noise_m=0.02).drive(cfg), work / "s.drive", config=cfg)
    write_vehicle_config(cfg, work / "vehicle.xml")
    home = tmp_path / "home"
    home.mkdir()
    env = {k: v for k, v in os.environ.items() if not k.startswith(("NUMBA_", "XDG_"))}
    env.update(PYTHONPATH=str(site), HOME=str(home), PYTHONDONTWRITEBYTECODE="1")
    _read_only(site)
    root = os.geteuid() == 0
    if root:  # root writes anywhere: run as nobody, who cannot write the install
        _open_to_all(tmp_path)
        for p in (work, home):
            shutil.chown(p, NOBODY, NOBODY)
            for q in p.rglob("*"):
                shutil.chown(q, NOBODY, NOBODY)
        python = Path(os.path.realpath(sys.executable))
        for p in [*tmp_path.parents, *python.parents]:
            if not p.stat().st_mode & stat.S_IXOTH:
                pytest.skip(f"{p} is closed to other users: cannot run this python as nobody")
    r = subprocess.run(
        [sys.executable, "-m", "cli.main", "-v", "map", str(work / "s.drive"), "--config",
         str(work / "vehicle.xml"), "-o", str(work / "m.gpkg")],
        capture_output=True, text=True, check=False, env=env, cwd=work,
        user=NOBODY if root else None, group=NOBODY if root else None,
        extra_groups=[] if root else None,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    assert "read-only: compiled kernels are cached in" in r.stderr
    assert (work / "m.gpkg").is_file()
    cached = list((home / ".cache" / "lbl" / "numba").rglob("*.nbi"))
    assert cached, "no kernel cached in the user's cache folder"
    assert not list(site.rglob("*.nbi"))  # nothing written beside the sources
