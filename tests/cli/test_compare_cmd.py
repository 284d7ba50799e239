"""``lbl compare`` end to end: map files in, window table + GeoPackage + report + JSON out."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import geopandas as gpd
import numpy as np
import pandas as pd
import pyogrio
import pytest
from click.testing import CliRunner

from cli.compare_cmd import parse_kinds, parse_sigma
from cli.main import lbl
from formats.drive import write_drive
from formats.maps import write_map
from formats.posetrack import PoseTrack, write_posetrack
from lbl.compare import CompareConfig, compare_maps, reproject_map, sample_path
from lbl.errors import UsageError
from lbl.frames import LocalFrame
from lbl.landmarks import Kind
from tests.formats.drive_testing import make_drive, vehicle_config
from tests.lbl.synthetic_compare_maps import perturb, road_map


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("compare")
    rng = np.random.default_rng(11)
    a, path = road_map(rng, 900.0)
    b, _ = perturb(a, rng)
    write_map(a, d / "a.geojson")
    write_map(reproject_map(b, 8.405, 49.001), d / "b.gpkg")  # another origin
    frame = LocalFrame(a.metadata.lon0_deg, a.metadata.lat0_deg)
    ll = frame.to_wgs84(path[::5])
    pt = PoseTrack.build(np.arange(ll.shape[0]) * 10**8, ll, np.zeros(ll.shape[0]))
    write_posetrack(pt, d / "traj.csv")
    return {"a": d / "a.geojson", "b": d / "b.gpkg", "traj": d / "traj.csv", "dir": d}


def n_windows(traj: Path, step: float = 50.0) -> int:
    from formats.posetrack import read_posetrack

    xy = LocalFrame(8.4, 49.0).to_enu(read_posetrack(traj).lonlat_wgs84)
    return int(sample_path(xy, step)[0].shape[0])


def run(*args: str) -> tuple[int, str]:
    r = CliRunner().invoke(lbl, list(args))
    return r.exit_code, r.stdout if r.exit_code == 0 else r.output


def test_compare_writes_table_gpkg_report_and_json(files: dict[str, Path], tmp_path: Path) -> None:
    out, report = tmp_path / "w.csv", tmp_path / "r.pdf"
    code, text = run(
        "compare",
        str(files["a"]),
        str(files["b"]),
        "--trajectory",
        str(files["traj"]),
        "-o",
        str(out),
        "--report",
        str(report),
        "--json",
    )
    assert code == 0, text
    summary = json.loads(text)
    nw = n_windows(files["traj"])
    assert nw == 18  # a winding 900 m road, its chords sampled every 5 m: 0 … 850 m
    assert summary["n_windows"] == nw
    assert set(summary["global"]) == {"PO", "DL", "PL", "ALL"}
    g = summary["global"]["ALL"]
    assert g["rp"] + g["fn"] == g["n_a"] and g["rp"] + g["fp"] == g["n_b"]
    assert 0.7 < g["f1"] < 1.0
    table = pd.read_csv(out)
    assert len(table) == nw
    for col in ("lat", "lon", "po_precision", "dl_recall", "pl_f1", "all_f1", "all_count_diff"):
        assert col in table.columns
    assert table["lat"].between(48.99, 49.01).all()
    assert (table["all_rp"] == table["po_rp"] + table["dl_rp"] + table["pl_rp"]).all()
    gpkg = out.with_suffix(".gpkg")
    layers = {name for name, _ in pyogrio.list_layers(gpkg)}
    assert layers == {"windows", "trajectory"}
    win = gpd.read_file(gpkg, layer="windows")
    assert win.crs.to_epsg() == 4326 and len(win) == nw
    assert win.geometry.geom_type.eq("Polygon").all()
    np.testing.assert_allclose(win["all_f1"], table["all_f1"])
    # the window centre lies inside its circle
    centres = gpd.GeoSeries(gpd.points_from_xy(table["lon"], table["lat"]), crs="EPSG:4326")
    assert win.geometry.contains(centres).all()
    assert report.read_bytes()[:5] == b"%PDF-"


def test_numbers_match_the_library(files: dict[str, Path], tmp_path: Path) -> None:
    from formats.maps import read_map

    out = tmp_path / "w.parquet"
    code, text = run(
        "compare",
        str(files["a"]),
        str(files["b"]),
        "--trajectory",
        str(files["traj"]),
        "-o",
        str(out),
        "--kinds",
        "DL,PO",
        "--step",
        "40",
        "--radius",
        "60",
    )
    assert code == 0, text
    a = read_map(files["a"])
    b = reproject_map(read_map(files["b"]), a.metadata.lon0_deg, a.metadata.lat0_deg)
    from formats.posetrack import read_posetrack

    frame = LocalFrame(a.metadata.lon0_deg, a.metadata.lat0_deg)
    traj = frame.to_enu(read_posetrack(files["traj"]).lonlat_wgs84)
    res = compare_maps(a, b, CompareConfig(step_m=40, radius_m=60, kinds=(Kind.DL, Kind.PO)), traj)
    table = pd.read_parquet(out)
    assert "pl_f1" not in table.columns
    np.testing.assert_array_equal(table["dl_rp"], res.windows["DL"].rp)
    np.testing.assert_allclose(table["all_f1"], res.windows["ALL"].f1)
    assert "PO" in text and "ALL" in text


def test_without_trajectory(files: dict[str, Path], tmp_path: Path) -> None:
    code, text = run(
        "compare", str(files["a"]), str(files["a"]), "-o", str(tmp_path / "w.csv"), "--json"
    )
    assert code == 0, text
    s = json.loads(text)
    assert s["trajectory"] is None and s["n_windows"] > 10
    assert s["global"]["ALL"]["f1"] == 1.0


def test_drive_trajectory(files: dict[str, Path], tmp_path: Path) -> None:
    drive = make_drive(np.random.default_rng(2))
    assert drive.reference is not None
    write_drive(drive, tmp_path / "d.drive", config=vehicle_config())
    code, text = run(
        "compare",
        str(files["a"]),
        str(files["b"]),
        "--trajectory",
        str(tmp_path / "d.drive"),
        "-o",
        str(tmp_path / "w.csv"),
        "--json",
    )
    assert code == 0, text
    frame = LocalFrame(8.4, 49.0)
    expect, _ = sample_path(frame.to_enu(drive.reference.lonlat_wgs84), 50.0)
    assert json.loads(text)["n_windows"] == expect.shape[0]


@pytest.mark.parametrize(
    ("extra", "message", "status"),
    [
        (["-o", "w.txt"], "window table is .csv or .parquet", 2),
        (["-o", "no-such-folder/w.csv"], "output folder does not exist", 1),
        (["-o", "w.csv", "--report", "r.png"], "report is a .pdf", 2),
        (["-o", "w.csv", "--kinds", "PO,XX"], "unknown landmark kind 'XX'", 2),
        (["-o", "w.csv", "--kinds", "PO,PO"], "names a kind twice", 2),
        (["-o", "w.csv", "--default-sigma", "PO=abc"], "--default-sigma", 2),
        (["-o", "w.csv", "--default-sigma", "PO=0"], "--default-sigma 'PO=0'", 2),
        (["-o", "w.csv", "--default-sigma", "PO=nan"], "(finite, > 0)", 2),
    ],
)
def test_bad_options_are_one_line_errors(
    files: dict[str, Path], tmp_path: Path, extra: list[str], message: str, status: int
) -> None:
    args = [str(tmp_path / e) if e.startswith(("w.", "r.")) else e for e in extra]
    code, text = run("compare", str(files["a"]), str(files["b"]), *args)
    assert code == status, text  # usage mistakes 2, data errors 1
    assert message in text
    assert "Traceback" not in text
    assert not list(tmp_path.iterdir())


def test_bad_trajectory_names_file_and_line(files: dict[str, Path], tmp_path: Path) -> None:
    bad = tmp_path / "t.csv"
    bad.write_text("t_ns,lat,lon,heading_deg\n1,49.0,8.4,0\n2,49.0,x,0\n")
    code, text = run(
        "compare",
        str(files["a"]),
        str(files["b"]),
        "--trajectory",
        str(bad),
        "-o",
        str(tmp_path / "w.csv"),
    )
    assert code == 1
    assert f"{bad}:3: lon 'x' is not a finite number" in text
    other = tmp_path / "t.txt"
    other.write_text("x")
    code, text = run(
        "compare",
        str(files["a"]),
        str(files["b"]),
        "--trajectory",
        str(other),
        "-o",
        str(tmp_path / "w.csv"),
    )
    assert code == 1 and "pose-track .csv" in text


def test_option_parsers() -> None:
    assert parse_kinds("dl, PO") == (Kind.DL, Kind.PO)
    assert parse_sigma("0.3") == {Kind.PO: 0.3, Kind.DL: 0.3, Kind.PL: 0.3}
    assert parse_sigma("DL=0.2")[Kind.DL] == 0.2
    assert parse_sigma("DL=0.2")[Kind.PO] == 0.1
    with pytest.raises(UsageError):
        parse_kinds(",")


@pytest.mark.skipif(
    shutil.which("lbl") is None and sys.prefix == sys.base_prefix, reason="not installed"
)
def test_installed_lbl_runs(files: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "w.csv"
    exe = shutil.which("lbl") or str(sys.prefix) + "/bin/lbl"
    r = subprocess.run(
        [exe, "-q", "compare", str(files["a"]), str(files["b"]), "-o", str(out), "--kinds", "PO"],
        capture_output=True,
        text=True,
        check=False,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    assert out.is_file() and out.with_suffix(".gpkg").is_file()


def _two_poles(tmp_path: Path, offset_m: float) -> tuple[Path, Path]:
    """A one-pole ground truth (no covariance) and a map with the pole ``offset_m`` east."""
    from lbl.landmarks import Landmark, LandmarkMap, LandmarkTable, MapMetadata

    def one(x: float) -> LandmarkMap:
        pole = Landmark(Kind.PO, "pole", np.array([[x, 0.0]]))
        tables = {k: LandmarkTable.empty(k) for k in Kind}
        tables[Kind.PO] = LandmarkTable.from_landmarks(Kind.PO, [pole])
        return LandmarkMap(tables, MapMetadata(8.4, 49.0))

    write_map(one(0.0), tmp_path / "gt.geojson")
    write_map(one(offset_m), tmp_path / "b.geojson")
    return tmp_path / "gt.geojson", tmp_path / "b.geojson"


def test_match_radius_is_a_metric_gate_and_ground_truth_and_drive_name_the_inputs(
    tmp_path: Path,
) -> None:
    """[newcomer] --match-radius 1.0 matches a pole 0.9 m off and not one 1.1 m off (the
    default σ 0.1 m matches neither); ``B --ground-truth A`` is ``A B``; ``--trajectory`` is
    still read as ``--drive``."""
    from cli.compare_cmd import parse_match_radius
    from lbl.compare import match_sigma
    from lbl.config import AssociationConfig

    assert match_sigma(1.0, AssociationConfig()) == pytest.approx(1.0 / np.sqrt(2 * 9.21034))
    assert parse_match_radius("PO=1,DL=0.5") == {Kind.PO: 1.0, Kind.DL: 0.5}
    for offset, radius, matched in ((0.9, "1.0", 1), (1.1, "1.0", 0), (0.9, None, 0)):
        gt, b = _two_poles(tmp_path, offset)
        extra = ["--match-radius", radius] if radius else []
        code, text = run(
            "compare", str(b), "--ground-truth", str(gt), "-o", str(tmp_path / "w.csv"),
            "--no-chamfer", "--json", *extra,
        )  # fmt: skip
        assert code == 0, text
        assert json.loads(text)["global"]["PO"]["rp"] == matched, (offset, radius)
    code, text = run("compare", str(b), "-o", str(tmp_path / "w.csv"))
    assert code == 2 and "give A B" in text
    code, text = run(
        "compare", str(b), "--ground-truth", str(gt), "-o", str(tmp_path / "w.csv"),
        "--match-radius", "PL=1", "--pl-gate", "0.5",
    )  # fmt: skip
    assert code == 2 and "give one" in text
