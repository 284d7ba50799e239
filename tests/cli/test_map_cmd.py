"""``lbl map`` end to end on a hand-made drive."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from cli.main import lbl
from formats.drive import write_drive
from formats.maps import read_map
from formats.vehicle_config import write_vehicle_config
from lbl.landmarks import Kind, Landmark
from tests.lbl import tfm_scenarios as sc


@pytest.fixture(scope="module")
def drive_and_config(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    d = tmp_path_factory.mktemp("map")
    cfg = sc.config(sc.sensor("lidar", [Kind.PO, Kind.DL, Kind.PL]))
    lms = [
        Landmark(Kind.PO, "pole", np.array([[50.0, 2.0]], dtype=float)),
        Landmark(Kind.DL, "dashed", np.array([[60.0, -1.5], [63.0, -1.5]], dtype=float)),
        Landmark(Kind.PL, "solid", np.array([[30.0, 3.0], [90.0, 3.0]], dtype=float)),
    ]
    drive = sc.Scenario(lms, noise_m=0.02).drive(cfg)
    write_drive(drive, d / "s.drive", config=cfg)
    write_vehicle_config(cfg, d / "vehicle.xml")
    return d / "s.drive", d / "vehicle.xml"


def test_map_writes_map_tracks_and_report(
    drive_and_config: tuple[Path, Path], tmp_path: Path
) -> None:
    drive, cfg = drive_and_config
    out, tracks, report = tmp_path / "m.geojson", tmp_path / "t.parquet", tmp_path / "r.pdf"
    args = ["map", str(drive), "-o", str(out), "--config", str(cfg), "--tracks", str(tracks)]
    r = CliRunner().invoke(lbl, [*args, "--report", str(report), "--json", "--seed", "7"])
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout)
    assert summary["landmarks"] == {"PO": 1, "DL": 1, "PL": 1}
    assert summary["seed"] == 7
    mml = summary["mml"]
    assert set(mml) == {"placed", "revisits fused", "pass check", "PL fragments merged",
                        "PL pass check", "short PL dropped"}  # fmt: skip
    assert mml["pass check"] == {"PO": 1, "DL": 1} and mml["short PL dropped"] == {"PL": 1}
    m = read_map(out)
    assert m.counts() == {"PO": 1, "DL": 1, "PL": 1}
    assert m.metadata.seed == 7
    t = pq.read_table(tracks)
    assert t.num_rows > 10 and set(t.column("kind").to_pylist()) == {"PO", "DL", "PL"}
    assert report.read_bytes()[:4] == b"%PDF"


def test_map_errors_are_one_line(drive_and_config: tuple[Path, Path], tmp_path: Path) -> None:
    drive, _ = drive_and_config
    # the bundled vehicle does not know the sensor "lidar"? it does: use a bad extension instead
    r = CliRunner().invoke(lbl, ["map", str(drive), "-o", str(tmp_path / "m.xyz")])
    assert r.exit_code == 2 and r.output.count("\n") == 1 and "lbl: error" in r.output
    assert not (tmp_path / "m.xyz").exists()
    r = CliRunner().invoke(lbl, ["map", str(tmp_path), "-o", str(tmp_path / "m.gml")])
    assert r.exit_code == 1 and "lbl: error" in r.output
    assert not (tmp_path / "m.gml").exists()


def test_mml_line_chains_the_steps_of_each_kind() -> None:
    from cli.map_cmd import mml_line

    mml = {"placed": {"PO": 9, "DL": 5, "PL": 4}, "revisits fused": {"PO": 4, "DL": 5},
           "pass check": {"PO": 3, "DL": 5}, "PL fragments merged": {"PL": 2}}  # fmt: skip
    assert mml_line(mml) == (
        "PO 9 → 4 (revisits fused) → 3 (pass check); DL 5 → 5 (revisits fused) → 5 (pass check); "
        "PL 4 → 2 (PL fragments merged)"
    )


def _recorded_drive(folder: Path) -> tuple[Path, Path]:
    """A drive ingested with a config file of its own (``car.xml`` beside it: a sensor the
    bundled vehicle does not have)."""
    from formats.vehicle_config import load_vehicle_config

    folder.mkdir(parents=True, exist_ok=True)
    write_vehicle_config(sc.config(sc.sensor("roof_lidar", [Kind.PO])), folder / "car.xml")
    cfg = load_vehicle_config(folder / "car.xml")
    lms = [Landmark(Kind.PO, "pole", np.array([[50.0, 2.0]], dtype=float))]
    write_drive(sc.Scenario(lms, noise_m=0.02).drive(cfg), folder / "s.drive", config=cfg)
    return folder / "s.drive", folder / "car.xml"


def test_map_takes_the_config_the_drive_records(tmp_path: Path) -> None:
    """[newcomer] Without --config the drive's own config is used: at the path it was
    ingested from, else beside the drive, checked by its sha256; else one line saying to
    pass --config, and nothing written."""
    drive, car = _recorded_drive(tmp_path / "a")
    out = tmp_path / "m.geojson"
    r = CliRunner().invoke(lbl, ["map", str(drive), "-o", str(out)])
    assert r.exit_code == 0, r.output
    assert "vehicle config: car.xml (recorded in" in r.output
    assert read_map(out).counts()["PO"] == 1
    # moved with its config to another folder: found beside the drive
    moved = tmp_path / "b"
    moved.mkdir()
    drive.rename(moved / "s.drive")
    car.rename(moved / "car.xml")
    r = CliRunner().invoke(lbl, ["map", str(moved / "s.drive"), "-o", str(tmp_path / "m2.gml")])
    assert r.exit_code == 0, r.output
    # the config changed since: its sha256 no longer matches
    (moved / "car.xml").write_text(
        (moved / "car.xml").read_text(encoding="utf-8").replace("roof_lidar", "lidar2"),
        encoding="utf-8",
    )
    r = CliRunner().invoke(lbl, ["map", str(moved / "s.drive"), "-o", str(tmp_path / "m3.gml")])
    assert r.exit_code == 1 and r.output.count("\n") == 1, r.output
    assert "car.xml" in r.output and "pass --config" in r.output
    assert not (tmp_path / "m3.gml").exists()


def test_an_unknown_sensor_names_it_plainly_and_says_to_pass_the_config(tmp_path: Path) -> None:
    """[newcomer] A drive whose config is passed wrongly: the sensor's plain name and the
    hint to pass the right --config."""
    from formats.vehicle_config import bundled_vehicle_text

    drive, _car = _recorded_drive(tmp_path / "a")
    other = tmp_path / "other.xml"
    other.write_bytes(bundled_vehicle_text("poles-lidar360"))
    r = CliRunner().invoke(lbl, ["map", str(drive), "-o", str(tmp_path / "m.gml"), "--config",
                                 str(other)])  # fmt: skip
    assert r.exit_code == 1 and r.output.count("\n") == 1, r.output
    assert "sensor(s) roof_lidar that" in r.output and "pass --config" in r.output


def test_a_failing_report_leaves_the_old_map_in_place(
    drive_and_config: tuple[Path, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The map and its report are one set: a report that cannot be drawn commits neither."""
    import reports.map_report

    drive, cfg = drive_and_config
    out, report = tmp_path / "m.csv", tmp_path / "r.pdf"
    out.write_text("old map\n")
    (tmp_path / "m.csv.meta.json").write_text("old sidecar\n")

    def broken(*args: object, **kwargs: object) -> None:
        raise OSError("disk full")

    monkeypatch.setattr(reports.map_report, "write_map_report", broken)
    args = ["map", str(drive), "-o", str(out), "--config", str(cfg), "--report", str(report)]
    r = CliRunner().invoke(lbl, args)
    assert r.exit_code != 0
    assert out.read_text() == "old map\n"
    assert (tmp_path / "m.csv.meta.json").read_text() == "old sidecar\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.csv", "m.csv.meta.json"]


def road_drives(folder: Path, seeds: tuple[int, ...] = (1, 2)) -> tuple[list[Path], Path]:
    """Drives of one road (5 poles, 6 dashes), one per noise seed, and their vehicle config."""
    cfg = sc.config(sc.sensor("lidar", [Kind.PO, Kind.DL]))
    lms = [
        Landmark(Kind.PO, "pole", np.array([[30.0 + 12 * i, 3.0 * (-1) ** i]])) for i in range(5)
    ] + [Landmark(Kind.DL, "dashed", np.array([[25.0 + 9 * i, -1.5], [28.0 + 9 * i, -1.5]]))
         for i in range(6)]  # fmt: skip
    drives = []
    for seed in seeds:
        path = folder / f"s{seed}.drive"
        write_drive(sc.Scenario(lms, noise_m=0.02, seed=seed).drive(cfg), path, config=cfg)
        drives.append(path)
    write_vehicle_config(cfg, folder / "vehicle.xml")
    return drives, folder / "vehicle.xml"


def test_several_drives_are_fused_into_one_map_with_evidence(tmp_path: Path) -> None:
    drives, cfg = road_drives(tmp_path)
    out = tmp_path / "fleet.csv"
    args = ["map", *map(str, drives), "-o", str(out), "--config", str(cfg), "--json"]
    args += ["--workers", "0"]
    r = CliRunner().invoke(lbl, args)
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout)
    assert len(summary["drives"]) == 2 and all(d["pairs"] >= 8 for d in summary["drives"])
    assert summary["fusion"]["drives"]["PO"] == 2 * summary["landmarks"]["PO"] > 0
    m = read_map(out)
    po = m[Kind.PO]
    assert len(po) == 5 and list(po.extra["drives_seen"]) == [2] * 5
    assert list(po.extra["drives_in_view"]) == [2] * 5
    assert m.metadata.source.startswith("lbl map of 2 drives")
    # the σ the drives' mean shares, in the file (the CSV's sidecar) and in the summary
    assert 0 < m.metadata.registration_sigma_m < 0.05  # two reference-placed drives: mm–cm
    assert m.metadata.registration_sigma_m == pytest.approx(
        summary["registration_sigma_m"], abs=1e-4
    )


def test_several_drives_refuse_what_is_for_one(tmp_path: Path) -> None:
    drives, cfg = road_drives(tmp_path)
    base = ["map", *map(str, drives), "-o", str(tmp_path / "m.gpkg"), "--config", str(cfg)]
    r = CliRunner().invoke(lbl, [*base, "--report", str(tmp_path / "r.pdf")])
    assert r.exit_code == 2 and "--report is for one drive" in r.output
    (tmp_path / "link.drive").symlink_to(drives[0])
    other = tmp_path / "sub"
    other.mkdir()
    for second in (drives[0], other / ".." / drives[0].name, tmp_path / "link.drive"):
        twice = ["map", str(drives[0]), str(second), "-o", str(tmp_path / "m.gpkg")]
        r = CliRunner().invoke(lbl, twice)
        assert r.exit_code == 2 and "drive given twice" in r.output, second
    assert not (tmp_path / "m.gpkg").exists()


def test_standard_output_is_no_map_file(drive_and_config: tuple[Path, Path]) -> None:
    drive, _ = drive_and_config
    r = CliRunner().invoke(lbl, ["map", str(drive), "-o", "-"])
    assert r.exit_code == 2 and "writes a file, not standard output" in r.output
    assert "lbl convert MAP - --to geojson" in r.output  # the command that prints a map
