"""[hostile] 6., 9.: ``kill -9`` of ``lbl map`` and ``lbl localise`` at several moments leaves
the old outputs whole (or the new ones complete), the inputs unchanged, and only temporaries
the next run removes."""

from __future__ import annotations

import hashlib
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from formats.drive import write_drive
from formats.maps import read_map
from lbl.landmarks import Kind, Landmark
from tests.lbl import tfm_scenarios as sc

LBL = shutil.which("lbl", path=str(Path(sys.executable).parent))
pytestmark = pytest.mark.skipif(LBL is None, reason="lbl is not installed beside this python")


@pytest.fixture(scope="module")
def inputs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("kill")
    cfg = sc.config(sc.sensor("lidar", [Kind.PO, Kind.DL, Kind.PL]))
    lms = [
        Landmark(Kind.PO, "pole", np.array([[50.0 + 20 * i, 2.0]], dtype=float)) for i in range(8)
    ] + [Landmark(Kind.PL, "solid", np.array([[0.0, 3.0], [400.0, 3.0]], dtype=float))]
    write_drive(sc.Scenario(lms, noise_m=0.02).drive(cfg), d / "s.drive", config=cfg)
    from formats.vehicle_config import write_vehicle_config

    write_vehicle_config(cfg, d / "vehicle.xml")
    subprocess.run([str(LBL), "map", str(d / "s.drive"), "--config", str(d / "vehicle.xml"),
                    "-o", str(d / "m.gpkg")], check=True, capture_output=True)  # fmt: skip
    return d


def _digest(folder: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def _kill_after(args: list[str], seconds: float) -> int | None:
    """Run ``lbl ARGS``, SIGKILL it after ``seconds``; its exit status if it ended first."""
    proc = subprocess.Popen([str(LBL), *args], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            return proc.returncode
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    return None


@pytest.mark.parametrize("command", ["map", "localise"])
def test_kill_9_at_several_moments_loses_nothing(
    inputs: Path, tmp_path: Path, command: str
) -> None:
    out = tmp_path / ("m.gpkg" if command == "map" else "p.csv")
    cfg = ["--config", str(inputs / "vehicle.xml")]
    args = {
        "map": ["map", str(inputs / "s.drive"), *cfg, "-o", str(out), "--report",
                str(tmp_path / "r.pdf")],
        "localise": ["localise", str(inputs / "s.drive"), *cfg, "--map", str(inputs / "m.gpkg"),
                     "-o", str(out), "--report", str(tmp_path / "r.pdf")],
    }[command]  # fmt: skip
    before = _digest(inputs)
    old = b"the previous output"
    killed = 0
    for seconds in (0.3, 1.0, 2.0, 3.5):
        for f in (out, tmp_path / "r.pdf"):
            f.write_bytes(old)
        status = _kill_after(args, seconds)
        killed += status is None
        assert status in (None, 0), status
        # the old output whole, or the new one complete
        if out.read_bytes() != old:
            if command == "map":
                assert read_map(out).counts()["PO"] >= 1
            else:
                assert out.read_text(encoding="utf-8").startswith("t_ns,")
        assert _digest(inputs) == before
    assert killed >= 2  # the moments fell inside the work, not only after it
    r = subprocess.run([str(LBL), *args], capture_output=True, text=True, check=False)
    assert r.returncode == 0, r.stderr
    left = [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]
    assert left == [], left  # the dead writers' temporaries are gone
