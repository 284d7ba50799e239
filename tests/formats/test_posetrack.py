"""The pose-track CSV of spec §13.1: write → read round trip and clear errors."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from formats.io import sidecar_path
from formats.posetrack import (
    PoseTrack,
    read_poses,
    read_posetrack,
    write_poses,
    write_posetrack,
)
from lbl.errors import FormatError, InputError


def track(n: int = 5, cov: bool = True) -> PoseTrack:
    rng = np.random.default_rng(0)
    ll = np.column_stack([8.4 + rng.uniform(0, 1e-3, n), 49.0 + rng.uniform(0, 1e-3, n)])
    c = np.column_stack([np.full(n, 0.04), np.full(n, 0.001), np.full(n, 0.09), np.full(n, 1.5)])
    return PoseTrack.build(
        np.arange(n, dtype=np.int64) * 100_000_000 + 1_700_000_000_000_000_000,
        ll,
        rng.uniform(0, 360, n),
        c if cov else None,
    )


@pytest.mark.parametrize("cov", [True, False])
def test_round_trip(tmp_path: Path, cov: bool) -> None:
    t = track(cov=cov)
    write_posetrack(t, tmp_path / "p.csv")
    r = read_posetrack(tmp_path / "p.csv")
    np.testing.assert_array_equal(r.t_ns, t.t_ns)
    np.testing.assert_array_equal(r.lonlat_wgs84, t.lonlat_wgs84)
    np.testing.assert_array_equal(r.heading_deg, t.heading_deg)
    np.testing.assert_array_equal(r.cov, t.cov)
    header = (tmp_path / "p.csv").read_text().splitlines()[0]
    assert header.startswith("t_ns,lat,lon,heading_deg")
    assert ("cov_xx" in header) is cov


def test_optional_columns_and_extras(tmp_path: Path) -> None:
    p = tmp_path / "p.csv"
    p.write_text("t_ns, lat ,lon,heading_deg,cov_yy,extra\n1,49.0,8.4,90,0.25,x\n2,49.0,8.41,,,y\n")
    with pytest.raises(InputError, match=r"p.csv:3: missing value in column 'heading_deg'"):
        read_posetrack(p)
    p.write_text("t_ns,lat,lon,heading_deg,cov_yy\n1,49.0,8.4,90,0.25\n2,49.0,8.41,91,\n")
    r = read_posetrack(p)
    assert len(r) == 2
    assert r.cov[0, 2] == 0.25 and np.isnan(r.cov[1, 2]) and np.isnan(r.cov[:, 0]).all()


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("t_ns,lat,lon\n1,2,3\n", "missing column"),
        ("t_ns,lat,lon,heading_deg\n", "no rows"),
        ("t_ns,lat,lon,heading_deg\n1.5,49,8,0\n", r"p.csv:2: t_ns '1.5' is not an integer"),
        ("t_ns,lat,lon,heading_deg\n1,49,8,0\n1,49,8,0\n", r"p.csv:3: stamps not strictly"),
        ("t_ns,lat,lon,heading_deg\n1,abc,8,0\n", r"p.csv:2: lat 'abc' is not a finite"),
        ("t_ns,lat,lon,heading_deg\n1,49,8,0\n2,95,8,0\n", r"p.csv:3: lat/lon .* out of range"),
        ("t_ns,lat,lon,heading_deg,cov_xx\n1,49,8,0,-1\n", r"p.csv:2: negative variance"),
        ("", "empty file"),
    ],
)
def test_errors_name_file_and_line(tmp_path: Path, text: str, message: str) -> None:
    p = tmp_path / "p.csv"
    p.write_text(text)
    with pytest.raises(InputError, match=message):
        read_posetrack(p)


def test_missing_and_binary_file(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no such pose-track file"):
        read_posetrack(tmp_path / "nope.csv")
    p = tmp_path / "b.csv"
    p.write_bytes(b"\xff\xfe\x00\x81garbage")
    with pytest.raises((InputError, FormatError)):
        read_posetrack(p)


def test_record_validation() -> None:
    with pytest.raises(InputError, match="strictly increasing"):
        PoseTrack.build(np.array([2, 1]), np.zeros((2, 2)), np.zeros(2))
    with pytest.raises(InputError):
        PoseTrack(np.array([1]), np.zeros((1, 2)), np.zeros(1), np.zeros((1, 3)))


def test_write_is_atomic(tmp_path: Path) -> None:
    with pytest.raises(FormatError):
        write_posetrack(track(), tmp_path / "missing-folder" / "p.csv")
    assert not list(tmp_path.iterdir())


def _result(n: int = 4) -> SimpleNamespace:
    """The fields of a localisation result that :func:`pose_columns` reads."""
    ll = np.column_stack([8.4 + 1e-5 * np.arange(n), 49.0 + 1e-5 * np.arange(n)])
    pose = np.zeros((n, 3))
    return SimpleNamespace(
        t_ns=np.arange(n, dtype=np.int64) * 100_000_000,
        lonlat_wgs84=ll,
        pred_lonlat_wgs84=ll,
        pred_pose_enu=pose,
        pred_t_ns=np.arange(n, dtype=np.int64) * 100_000_000,
        heading_deg=np.full(n, 90.0),
        cov=np.tile(np.diag([0.01, 0.02, 1e-4]), (n, 1, 1)),
        particles=np.full(n, 1000),
        ess=np.full(n, 500.0),
        observations=np.full(n, 3),
        gnss_used=np.ones(n, dtype=bool),
        gnss_rejected=np.zeros(n, dtype=bool),
        hpl_m=np.full(n, 0.5),
        supported=np.ones(n, dtype=bool),
    )


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_localiser_output_round_trip(tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"poses{suffix}"
    write_poses(_result(), path, {"seed": 7, "drive": "d"})
    track, extras = read_poses(path)
    assert len(track) == 4 and np.allclose(track.cov[:, 0], 0.01)
    assert np.allclose(extras["hpl_m"], 0.5) and np.all(extras["supported"] == 1)
    if suffix == ".csv":
        side = json.loads(sidecar_path(path).read_text())
        assert side["seed"] == 7 and len(side["csv_sha256"]) == 64


def test_a_pose_sidecar_of_another_csv_is_told(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    old, new = tmp_path / "old.csv", tmp_path / "new.csv"
    write_poses(_result(4), old, {"seed": 1, "drive": "d"})
    write_poses(_result(5), new, {"seed": 2, "drive": "d"})
    read_poses(old)
    assert not caplog.records
    sidecar_path(new).replace(sidecar_path(old))  # a kill between the two renames
    read_poses(old)
    msg = caplog.records[-1].getMessage()
    assert "old.csv.meta.json" in msg and "another version of this pose track" in msg


def test_a_pose_sidecar_that_is_not_json_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "p.csv"
    write_poses(_result(), path, {"seed": 1, "drive": "d"})
    sidecar_path(path).write_text("{not json")
    with pytest.raises(FormatError, match="sidecar is not JSON") as e:
        read_poses(path)
    assert "p.csv.meta.json" in str(e.value)


def test_a_row_with_too_many_fields_names_its_line(tmp_path: Path) -> None:
    path = tmp_path / "p.csv"
    path.write_text("t_ns,lat,lon,heading_deg\n1,49,8,0\n2,49,8,0,5\n")
    with pytest.raises(FormatError, match="line 3 has 5 fields, the header 4") as e:
        read_posetrack(path)
    assert f"{path}:3" in e.value.one_line()
