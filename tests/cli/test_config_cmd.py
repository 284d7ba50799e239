"""``lbl config check`` and ``lbl config show``."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from cli.main import lbl
from formats.vehicle_config import default_vehicle_config, load_vehicle_config
from tests.formats.test_vehicle_config import BROKEN, FIXTURE, broken_file


def _run(*args: str) -> tuple[int, str, str]:
    result = CliRunner().invoke(lbl, list(args))
    if result.exception and not isinstance(result.exception, SystemExit):
        raise result.exception
    return result.exit_code, result.stdout, result.stderr


def test_check_prints_sensors_kinds_and_thresholds() -> None:
    code, out, err = _run("config", "check", str(FIXTURE))
    assert code == 0, err
    assert out.startswith(f"{FIXTURE}: valid vehicle config 'test-vehicle' (6 sensors, 5 enabled")
    lines = out.splitlines()
    lidar = next(line for line in lines if line.startswith("lidar ") and "yaw" in line)
    assert lidar.split()[:5] == ["lidar", "1", "yes", "25", "45"]
    assert "250.0" in lidar  # FOV area 25 m × 10 m
    front = next(line for line in lines if line.startswith("front_camera ") and "yaw" in line)
    assert front.split()[2] == "no"
    # SPRT values and derived L0 = β_NT/β_FA, ln L0, miss = ln(1 − P_D P_G)
    row = next(line for line in lines if line.split()[:2] == ["lidar", "DL"])
    assert row.split()[2:9] == ["0.730", "0.990", "0.698", "0.254", "2.748", "+1.011", "-1.283"]
    assert "A = 4.595" in out and "B = -4.595" in out and "γ = 9.210" in out


def test_check_quiet_prints_nothing_but_succeeds() -> None:
    code, out, _ = _run("-q", "config", "check", str(FIXTURE))
    assert (code, out) == (0, "")


@pytest.mark.parametrize("case", sorted(BROKEN))
def test_check_broken_file_exits_1_with_one_line(case: str, tmp_path: Path) -> None:
    path, line, part = broken_file(case, tmp_path)
    code, out, err = _run("config", "check", str(path))
    assert code == 1
    assert out == ""
    assert err.count("\n") == 1, err
    prefix = f"lbl: error: {path}:{line}: " if line is not None else f"lbl: error: {path}:"
    assert err.startswith(prefix)
    assert part in err


def test_check_missing_file_exits_1(tmp_path: Path) -> None:
    code, _, err = _run("config", "check", str(tmp_path / "none.xml"))
    assert code == 1
    assert "cannot read vehicle config" in err


def test_show_without_file_prints_the_bundled_vehicle(tmp_path: Path) -> None:
    code, out, _ = _run("config", "show")
    assert code == 0
    assert out.startswith("<?xml")
    path = tmp_path / "shown.xml"
    path.write_text(out)
    assert _run("config", "check", str(path))[0] == 0
    shown = load_vehicle_config(path)
    # every default filled in, including camera heights taken from the mountings
    for s in shown.sensors:
        if s.error_model.model == "camera":
            assert s.error_model.height_m == s.mounting.z
    assert 'llrMaxFactor="2"' in out and 'mapRadius="60"' in out and "<seed>0</seed>" in out
    base = default_vehicle_config()
    assert [s.camera_height_m for s in shown.sensors] == [s.camera_height_m for s in base.sensors]
    assert (shown.sprt, shown.association, shown.tfm, shown.plm) == (
        base.sprt,
        base.association,
        base.tfm,
        base.plm,
    )


def test_show_file_to_output_round_trips(tmp_path: Path) -> None:
    mini = tmp_path / "mini.xml"
    mini.write_text(
        '<vehicle name="mini"><sensor id="3" name="scanner" rate="12.5">'
        '<position x="3.5" y="0" z="0.4" yaw="2"/>'
        '<fov><point x="4" y="-3"/><point x="20" y="-3"/><point x="20" y="3"/></fov>'
        '<errorModel type="lidar" sigma_d="0.05"/>'
        '<landmarks><kind name="PO"><sprt P_D="0.9" beta_NT="0.8" beta_FA="0.1"/>'
        '<limits maxDiameter="0.6"/></kind></landmarks></sensor><seed>42</seed></vehicle>'
    )
    out = tmp_path / "full.xml"
    code, stdout, err = _run("config", "show", str(mini), "-o", str(out))
    assert code == 0, err
    assert stdout == f"wrote {out}\n"
    full = load_vehicle_config(out)
    assert full.equivalent(load_vehicle_config(mini))
    assert full.seed == 42
    assert full.sensor("scanner").limits.po_max_diameter == 0.6


def test_show_invalid_file_exits_1(tmp_path: Path) -> None:
    path, line, _ = broken_file("p-d-out-of-range", tmp_path)
    code, out, err = _run("config", "show", str(path))
    assert (code, out) == (1, "")
    assert err.startswith(f"lbl: error: {path}:{line}: element sprt: attribute P_D 1.7")


@pytest.mark.parametrize("args", [["config"], ["config", "check"], ["config", "show"]])
def test_help_texts(args: list[str]) -> None:
    code, out, _ = _run(*args, "--help")
    assert code == 0
    assert "Usage: lbl " + " ".join(args) in out
    assert len(out.split("\n\n")[1]) > 40  # a real description, not just the usage line


def test_installed_entry_point_runs(tmp_path: Path) -> None:
    exe = Path(sys.executable).with_name("lbl")
    if not exe.exists():
        pytest.skip("lbl entry point not installed next to this interpreter")
    ok = subprocess.run(
        [str(exe), "config", "check", str(FIXTURE)], capture_output=True, text=True, check=False
    )
    assert ok.returncode == 0, ok.stderr
    bad, _, _ = broken_file("entity-bomb", tmp_path)
    proc = subprocess.run(
        [str(exe), "config", "check", str(bad)], capture_output=True, text=True, check=False
    )
    assert proc.returncode == 1
    assert proc.stderr.startswith(f"lbl: error: {bad}:3: ") and "Traceback" not in proc.stderr
