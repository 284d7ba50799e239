"""``lbl localise`` and ``lbl evaluate`` through click's runner (and one real subprocess)."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import click
import numpy as np
import pandas as pd
import pyogrio
import pytest
from click.testing import CliRunner

from cli.main import lbl
from formats.drive import write_drive
from formats.maps import read_map, write_map
from formats.posetrack import PoseTrack, read_posetrack, write_posetrack
from formats.vehicle_config import default_vehicle_config
from lbl.frames import yaw_to_bearing
from tests.lbl import localise_scenarios as ls

FIXTURES = Path(__file__).resolve().parents[2] / "fixtures"


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A short synthetic drive (lidar only) and its ground-truth map on disk."""
    root = tmp_path_factory.mktemp("loc")
    cfg = default_vehicle_config()
    world = ls.make_world(110.0, seed=4)
    sd = ls.make_drive(world, cfg, ls.DriveSpec(seed=5, sensors=("lidar",)))
    drive = write_drive(sd.drive, root / "synth.drive")
    write_map(world.ground_truth_map(), root / "map.geojson")
    truth = sd.truth
    t = truth.t_ns[::20]
    p = truth.pose_at(t)
    other = PoseTrack.build(
        t, ls.FRAME.to_wgs84(p[:, :2] + [0.3, 0.4]), yaw_to_bearing(p[:, 2])
    )  # another localiser: 0.5 m off
    write_posetrack(other, root / "other.csv")
    no_ref = write_drive(sd.drive.with_(reference=None), root / "noref.drive")
    return {
        "root": root,
        "drive": drive,
        "map": root / "map.geojson",
        "other": root / "other.csv",
        "noref": no_ref,
    }


def _run(*args: str) -> tuple[int, str, str]:
    res = CliRunner().invoke(lbl, list(args), catch_exceptions=False)
    return res.exit_code, res.stdout, res.stderr


def test_localise_writes_poses_track_map_report_and_json(data: dict[str, Path]) -> None:
    out = data["root"] / "poses.csv"
    code, stdout, _ = _run(
        "localise", str(data["drive"]), "--map", str(data["map"]), "-o", str(out),
        "--seed", "3", "--particles", "300", "--rate", "5",
        "--map-out", str(data["root"] / "built.geojson"),
        "--report", str(data["root"] / "loc.pdf"), "--json",
    )  # fmt: skip
    assert code == 0, stdout
    summary = json.loads(stdout)
    assert summary["seed"] == 3 and summary["particles"] == {"f_min": 200, "f_max": 300}
    assert summary["rate_hz"] == 5.0
    ev = summary["evaluation"]
    assert ev["lbl"]["absolute"]["mean"] < 0.3
    assert ev["gnss"]["absolute"]["mean"] > 0.5
    track = read_posetrack(out)
    assert len(track) == summary["outputs"]
    assert np.all(np.diff(track.t_ns) == 200_000_000)
    assert np.isfinite(track.cov).all()
    df = pd.read_csv(out)
    assert {"particles", "ess", "observations", "pred_t_ns", "pred_lat"} <= set(df.columns)
    assert df["particles"].max() <= 300
    meta = json.loads((data["root"] / "poses.csv.meta.json").read_text())
    assert meta["seed"] == 3 and meta["f_max"] == 300
    layers = {name for name, _ in pyogrio.list_layers(data["root"] / "poses.gpkg")}
    assert {"track", "poses", "lbl_metadata"} <= layers
    built = read_map(data["root"] / "built.geojson")
    assert len(built) > 0
    assert (data["root"] / "loc.pdf").read_bytes().startswith(b"%PDF")


def test_equal_seeds_write_identical_poses(data: dict[str, Path]) -> None:
    outs = []
    for name in ("a.csv", "b.csv"):
        out = data["root"] / name
        code, stdout, _ = _run(
            "localise", str(data["drive"]), "--map", str(data["map"]), "-o", str(out),
            "--seed", "9", "--particles", "250", "--rate", "4",
        )  # fmt: skip
        assert code == 0, stdout
        outs.append(pd.read_csv(out))
    assert outs[0].equals(outs[1])


def test_parquet_poses_and_evaluate_reads_them(data: dict[str, Path]) -> None:
    out = data["root"] / "poses.parquet"
    code, stdout, _ = _run(
        "localise", str(data["drive"]), "--map", str(data["map"]), "-o", str(out),
        "--particles", "250", "--rate", "4", "--json",
    )  # fmt: skip
    assert code == 0, stdout
    loc = json.loads(stdout)["evaluation"]
    import pyarrow.parquet as pq

    meta = json.loads(pq.read_schema(out).metadata[b"lbl"])
    assert meta["seed"] == 0
    # in the map's ENU frame, as localise: the lateral axis of another frame's origin turns by
    # (distance between the origins) / R, 10⁻⁵ rad here, a few µm on a metre of error
    code, stdout, _ = _run(
        "evaluate", str(out), "--drive", str(data["drive"]), "--map", str(data["map"]), "--json"
    )
    assert code == 0, stdout
    ev = json.loads(stdout)
    assert ev["lbl"]["absolute"]["mean"] == pytest.approx(loc["lbl"]["absolute"]["mean"], abs=1e-6)
    assert ev["lbl"]["lateral"]["q997"] == pytest.approx(loc["lbl"]["lateral"]["q997"], abs=1e-6)


def test_evaluate_any_localiser_against_the_reference(data: dict[str, Path]) -> None:
    pdf = data["root"] / "other.pdf"
    code, stdout, _ = _run(
        "evaluate", str(data["other"]), "--drive", str(data["drive"]), "--name", "other",
        "--map", str(data["map"]), "--report", str(pdf), "--json",
    )  # fmt: skip
    assert code == 0, stdout
    ev = json.loads(stdout)
    assert ev["lbl"]["name"] == "other"
    assert ev["lbl"]["absolute"]["mean"] == pytest.approx(0.5, abs=0.01)
    assert ev["lbl"]["nees_mean"] is None  # the CSV has no covariance
    assert pdf.read_bytes().startswith(b"%PDF")
    code, stdout, _ = _run("evaluate", str(data["other"]), "--drive", str(data["drive"]))
    assert code == 0 and "absolute mean [m]" in stdout


def test_bad_input_is_one_line_with_exit_1(data: dict[str, Path]) -> None:
    root = data["root"]
    code, _, err = _run("localise", str(data["drive"]), "-o", str(root / "x.txt"))
    assert code == 2 and err.count("\n") == 1 and "x.txt" in err and ".csv or .parquet" in err
    code, _, err = _run(
        "localise", str(data["noref"]), "--map", str(data["map"]), "-o", str(root / "n.csv"),
        "--report", str(root / "n.pdf"),
    )  # fmt: skip
    assert code == 1 and "reference" in err and err.count("\n") == 1
    code, _, err = _run("evaluate", str(data["other"]), "--drive", str(data["noref"]))
    assert code == 1 and "no reference" in err
    broken = root / "broken.csv"
    broken.write_text("t_ns,lat,lon\n1,49.0,8.4\n")
    code, _, err = _run("evaluate", str(broken), "--drive", str(data["drive"]))
    assert code == 1 and "heading_deg" in err and "broken.csv" in err
    bad = root / "bad.csv"
    bad.write_text("t_ns,lat,lon,heading_deg\n1,49.0,8.4,0\n2,abc,8.4,0\n")
    code, _, err = _run("evaluate", str(bad), "--drive", str(data["drive"]))
    assert code == 1 and "bad.csv:3" in err
    code, _, err = _run("localise", str(root), "-o", str(root / "p.csv"))
    assert code == 1 and "not a drive" in err


def test_comma2k19_without_landmarks_gives_gnss_plus_odometry(tmp_path: Path) -> None:
    drive = FIXTURES / "comma2k19-example-1"
    if not drive.is_dir():
        pytest.skip("fixture missing")
    out = tmp_path / "comma.csv"
    code, stdout, _ = _run(
        "localise", str(drive), "-o", str(out), "--report", str(tmp_path / "c.pdf"), "--json"
    )
    assert code == 0, stdout
    ev = json.loads(stdout)["evaluation"]
    assert ev["lbl"]["n"] > 500
    integrity = json.loads(stdout)["integrity"]  # no landmarks: no protection claimed
    assert integrity["supported_share"] == 0.0 and integrity["hpl_none_share"] == 1.0
    integrity = json.loads(stdout)["integrity"]  # no landmarks: no protection claimed
    assert integrity["supported_share"] == 0.0 and integrity["hpl_none_share"] == 1.0
    # no map: every output is GNSS + odometry; the u-blox's latency is found from the drive
    # (its fixes against the odometry), so the output is better than raw GNSS
    assert ev["lbl"]["absolute"]["mean"] < 0.7 * ev["gnss"]["absolute"]["mean"]
    # the robust GNSS term weighs positions only: the heading is the odometry's between the
    # fixes' positions, within a fraction of the receiver's own (0.27° against 0.23° today)
    assert ev["lbl"]["heading_deg"]["mean_abs"] < 1.5 * ev["gnss"]["heading_deg"]["mean_abs"]
    assert (tmp_path / "c.pdf").stat().st_size > 10_000
    meta = json.loads((tmp_path / "comma.csv.meta.json").read_text())
    assert meta["gnss_latency_auto"] is True and 0.05 <= meta["gnss_latency_s"] <= 0.2
    # a minute of driving is too short to tell a gyro's bias from the GNSS: none is taken out
    assert meta["gyro_bias"] is True and meta["gyro_bias_dps"] is None
    # told there is none, the output lags with the fixes: about as good as raw GNSS
    code, stdout, _ = _run(
        "localise", str(drive), "-o", str(tmp_path / "c0.csv"), "--gnss-latency", "0", "--json",
        "--no-gyro-bias",
    )  # fmt: skip
    assert code == 0, stdout
    ev0 = json.loads(stdout)["evaluation"]
    assert ev0["lbl"]["absolute"]["mean"] < 1.1 * ev0["gnss"]["absolute"]["mean"]
    assert ev0["lbl"]["absolute"]["std"] < 1.2 * ev0["gnss"]["absolute"]["std"]
    meta = json.loads((tmp_path / "c0.csv.meta.json").read_text())
    assert meta["gnss_latency_auto"] is False and meta["gnss_latency_s"] == 0.0
    assert meta["gyro_bias"] is False
    code, _, err = _run(
        "localise", str(drive), "-o", str(tmp_path / "c1.csv"), "--gnss-latency", "soon"
    )
    assert code == 2 and "neither 'auto' nor a number" in err
    # a known latency, given
    code, stdout, _ = _run(
        "localise", str(drive), "-o", str(tmp_path / "c2.csv"), "--gnss-latency", "0.08",
        "--gnss-sigma-scale", "3", "--json",
    )  # fmt: skip
    assert code == 0, stdout
    summary = json.loads(stdout)
    ev2 = summary["evaluation"]
    assert ev2["lbl"]["absolute"]["mean"] < ev2["gnss"]["absolute"]["mean"]  # GNSS weakened 3×
    meta = json.loads((tmp_path / "c2.csv.meta.json").read_text())
    assert meta["gnss_latency_s"] == 0.08 and meta["gnss_sigma_scale"] == 3.0


def test_the_installed_command_runs(data: dict[str, Path]) -> None:
    exe = shutil.which("lbl", path=str(Path(sys.executable).parent))
    if exe is None:
        pytest.skip("lbl is not installed in this environment")
    res = subprocess.run(
        [exe, "evaluate", str(data["other"]), "--drive", str(data["drive"]), "--json"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert res.returncode == 0, res.stderr
    assert math.isclose(json.loads(res.stdout)["lbl"]["absolute"]["mean"], 0.5, abs_tol=0.01)


def test_the_cli_offers_every_gnss_model_with_the_core_default() -> None:
    from cli.fovopt_cmd import fov_opt
    from cli.localise_cmd import localise
    from lbl.plm import GNSS_MODELS, PlmOptions

    for command in (localise, fov_opt):
        (opt,) = [p for p in command.params if p.name == "gnss_model"]
        assert isinstance(opt.type, click.Choice)
        assert set(opt.type.choices) == set(GNSS_MODELS)
        assert opt.default == PlmOptions().gnss_model
    defaults = {p.name: p.default for p in localise.params}
    assert defaults["resample_min_m"] == PlmOptions().resample_min_m
    assert defaults["gnss_tau_s"] == PlmOptions().gnss_tau_s
    from lbl import fovopt

    fov_defaults = {p.name: p.default for p in fov_opt.params}
    assert fov_defaults["grid"] == fovopt.DEFAULT_GRID
    assert fov_defaults["camera"] == fovopt.FRONT_CAMERA
