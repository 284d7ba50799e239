"""formats.maps: choosing the format, stdout, stamping, atomic writes, map_info."""

from __future__ import annotations

import json
import sys
import types
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import formats
from formats.maps import (
    MAP_SUFFIXES,
    TEXT_FORMATS,
    WRITE_FORMATS,
    map_format,
    map_info,
    metadata_to_dict,
    read_map,
    write_map,
)
from lbl.errors import FormatError, MapError
from lbl.landmarks import Kind, Landmark, LandmarkMap, LandmarkTable, Level, MapMetadata
from tests.formats.random_map_samples import ISO_UTC, assert_maps_equal, random_map

SUFFIX = {fmt: s for s, fmt in MAP_SUFFIXES.items()}
TOL = {"nds": 1e-2}


def test_suffixes() -> None:
    assert dict(MAP_SUFFIXES) == {
        ".gml": "gml",
        ".nds": "nds",
        ".csv": "csv",
        ".gpkg": "gpkg",
        ".geojson": "geojson",
        ".osm": "osm",
    }
    assert map_format("A/B.GML") == "gml" and map_format("x.osm") == "osm"
    assert map_format("x.txt", "GeoJSON") == "geojson"


@pytest.mark.parametrize("fmt", WRITE_FORMATS)
def test_every_format_round_trips_through_the_dispatch(tmp_path: Path, fmt: str) -> None:
    m = random_map(8, (6, 6, 6))
    path = tmp_path / f"m{SUFFIX[fmt]}"
    write_map(m, path)
    got = read_map(path)
    assert_maps_equal(got, m, xy_tol_m=TOL.get(fmt, 1e-3), quantised=fmt == "nds")
    assert got.metadata.lbl_version and ISO_UTC.match(got.metadata.created_utc)


@pytest.mark.parametrize("fmt", WRITE_FORMATS)
def test_a_fused_maps_registration_sigma_round_trips(tmp_path: Path, fmt: str) -> None:
    """The σ a fused map's landmarks share (lbl.fleet) goes through every format; a map
    without one (0) writes nothing of it, so its files stay as they were."""
    m = random_map(3, (2, 2, 2))
    fused = LandmarkMap(m.tables, replace(m.metadata, registration_sigma_m=0.137))
    write_map(fused, tmp_path / f"f{SUFFIX[fmt]}")
    assert read_map(tmp_path / f"f{SUFFIX[fmt]}").metadata.registration_sigma_m == 0.137
    write_map(m, tmp_path / f"m{SUFFIX[fmt]}")
    assert read_map(tmp_path / f"m{SUFFIX[fmt]}").metadata.registration_sigma_m == 0.0
    assert "registration_sigma_m" not in metadata_to_dict(m.metadata)


@pytest.mark.parametrize("value", [-0.1, "0.2", float("nan"), 1e308])
def test_a_bad_registration_sigma_is_one_line(tmp_path: Path, value: object) -> None:
    path = tmp_path / "m.geojson"
    write_map(random_map(3, (1, 1, 1)), path)
    doc = json.loads(path.read_text(encoding="utf-8"))
    doc["lbl_metadata"]["registration_sigma_m"] = value
    path.write_text(json.dumps(doc), encoding="utf-8")
    with pytest.raises(FormatError) as info:
        read_map(path)
    assert "registration_sigma_m" in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize("text", ["NaN", "-0.5", "INF", "2e3", "abc"])
def test_a_bad_registration_sigma_in_gml_is_one_line(tmp_path: Path, text: str) -> None:
    m = random_map(3, (1, 1, 1))
    path = tmp_path / "m.gml"
    write_map(LandmarkMap(m.tables, replace(m.metadata, registration_sigma_m=0.5)), path)
    raw, tag = path.read_text(encoding="utf-8"), "<lbl:registrationSigma>{}</lbl:registrationSigma>"
    assert raw.count(tag.format("0.5")) == 1
    path.write_text(raw.replace(tag.format("0.5"), tag.format(text)), encoding="utf-8")
    with pytest.raises(FormatError) as info:
        read_map(path)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("value", [-1e-9, float("nan"), float("inf"), 1001.0])
def test_metadata_refuses_a_registration_sigma_no_reader_would_take(value: float) -> None:
    with pytest.raises(MapError):
        MapMetadata(8.4, 49.0, registration_sigma_m=value)


def test_unknown_extension_lists_the_known_ones(tmp_path: Path) -> None:
    with pytest.raises(FormatError) as info:
        read_map(tmp_path / "map.shp")
    message = str(info.value)
    assert "'.shp'" in message and "\n" not in message
    for suffix in MAP_SUFFIXES:
        assert suffix in message
    with pytest.raises(FormatError, match=r"\.gml \.nds \.csv \.gpkg \.geojson\)"):
        write_map(random_map(0, (1, 1, 1)), tmp_path / "map.txt")


def test_osm_is_read_only(tmp_path: Path) -> None:
    with pytest.raises(FormatError, match=r"cannot write '\.osm'"):
        write_map(random_map(0, (1, 1, 1)), tmp_path / "map.osm")
    with pytest.raises(FormatError, match="unknown map format 'osm'"):
        write_map(random_map(0, (1, 1, 1)), tmp_path / "map.gml", fmt="osm")


def test_osm_goes_to_the_lanelet2_reader_lazily(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls: list[Path] = []
    want = random_map(0, (1, 1, 1))

    def fake_reader(path: Path) -> LandmarkMap:
        calls.append(path)
        return want

    fake = types.ModuleType("formats.lanelet2")
    fake.read_lanelet2 = fake_reader  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "formats.lanelet2", fake)
    monkeypatch.setattr(formats, "lanelet2", fake, raising=False)
    path = tmp_path / "m.osm"
    path.write_text("<osm/>")
    assert read_map(path) is want and calls == [path]


def test_missing_and_folder_inputs(tmp_path: Path) -> None:
    with pytest.raises(FormatError, match="no such file"):
        read_map(tmp_path / "none.gml")
    (tmp_path / "d.gml").mkdir()
    with pytest.raises(FormatError, match="is a folder"):
        read_map(tmp_path / "d.gml")


def test_output_folder_must_exist(tmp_path: Path) -> None:
    with pytest.raises(FormatError, match="output folder does not exist"):
        write_map(random_map(0, (1, 1, 1)), tmp_path / "no" / "m.nds")


@pytest.mark.parametrize("fmt", TEXT_FORMATS)
def test_text_formats_to_stdout(
    tmp_path: Path, capsysbinary: pytest.CaptureFixture[bytes], fmt: str
) -> None:
    m = random_map(2, (3, 3, 3))
    write_map(m, "-", fmt=fmt)
    data = capsysbinary.readouterr().out
    path = tmp_path / f"m{SUFFIX[fmt]}"
    path.write_bytes(data)
    got = read_map(path)
    assert got.counts() == m.counts()
    if fmt != "csv":  # CSV metadata lives in a sidecar, which stdout cannot carry
        assert got.metadata.source == m.metadata.source


def test_stdout_needs_a_text_format() -> None:
    m = random_map(0, (1, 1, 1))
    with pytest.raises(FormatError, match="needs an explicit format"):
        write_map(m, "-")
    for fmt in ("nds", "gpkg"):
        with pytest.raises(FormatError, match="binary format"):
            write_map(m, "-", fmt=fmt)


def test_reading_standard_input_is_refused() -> None:
    with pytest.raises(FormatError, match="cannot be read from standard input"):
        read_map("-", fmt="geojson")


def test_writers_stamp_the_metadata(tmp_path: Path) -> None:
    """This lbl's version; a creation stamp that is not one is replaced by now."""
    m = random_map(0, (1, 1, 1))
    old = LandmarkMap(m.tables, MapMetadata(8.43, 49.005, lbl_version="0.0.1", created_utc="x"))
    for fmt in WRITE_FORMATS:
        path = tmp_path / f"s{SUFFIX[fmt]}"
        write_map(old, path)
        md = read_map(path).metadata
        assert md.lbl_version != "0.0.1" and ISO_UTC.match(md.created_utc), fmt


def test_map_info_figures(tmp_path: Path) -> None:
    lms = [
        Landmark(Kind.PO, "pole", np.array([[0.0, 0.0]]), id=1, sensor="lidar"),
        Landmark(Kind.DL, "dashed", np.array([[0.0, 0.0], [3.0, 4.0]]), id=2, sensor="lidar"),
        Landmark(Kind.DL, "stop", np.array([[10.0, 0.0], [10.0, 2.0]]), id=3),
        Landmark(Kind.PL, "solid", np.array([[0.0, 5.0], [100.0, 5.0], [100.0, 105.0]]), id=4),
        # a fused map's union of sensors comes in the order the drives had them
        Landmark(Kind.PO, "sign", np.array([[9.0, 1.0]]), id=5, sensor="lidar+fisheye_left"),
        Landmark(Kind.PO, "sign", np.array([[9.0, 9.0]]), id=6, sensor="fisheye_left+lidar"),
    ]
    tables = {
        k: LandmarkTable.from_landmarks(k, [x for x in lms if x.kind is k], level=Level.MAP)
        for k in Kind
    }
    m = LandmarkMap(tables, MapMetadata(8.4, 49.0, source="unit"))
    path = tmp_path / "m.geojson"
    write_map(m, path)
    info = map_info(path)
    assert info["format"] == "geojson" and info["landmarks"] == 6
    assert info["by_kind"]["DL"] == {
        "count": 2,
        "subtypes": {"dashed": 1, "stop": 1},
        "length_m": 7.0,
    }
    assert info["by_kind"]["PL"]["length_m"] == pytest.approx(200.0, abs=1e-3)
    assert info["by_sensor"] == {"fisheye_left+lidar": 2, "lidar": 2}
    assert info["marking_length_m"] == pytest.approx(207.0, abs=1e-3)
    size = path.stat().st_size
    assert info["file_size_bytes"] == size
    assert info["bytes_per_km"] == pytest.approx(size / 0.207, rel=1e-4)
    assert info["bytes_per_landmark"] == pytest.approx(size / 6, abs=0.05)
    assert info["extent_enu_m"]["width"] == pytest.approx(100.0, abs=1e-3)
    assert info["extent_enu_m"]["height"] == pytest.approx(105.0, abs=1e-3)
    ll = info["extent_wgs84"]
    assert ll["lon_min"] == pytest.approx(8.4, abs=1e-9) and ll["lat_max"] > 49.0009
    assert info["metadata"]["source"] == "unit"
    json.dumps(info)


def test_map_info_of_an_empty_map(tmp_path: Path) -> None:
    path = tmp_path / "e.nds"
    write_map(LandmarkMap({}, MapMetadata(8.4, 49.0)), path)
    info = map_info(path)
    assert info["landmarks"] == 0 and info["bytes_per_km"] is None
    assert info["extent_wgs84"] is None
    assert np.isfinite(info["file_size_bytes"])


@pytest.mark.parametrize("fmt", ["csv", "geojson", "gml"])
def test_a_negative_size_in_a_map_file_is_refused(tmp_path: Path, fmt: str) -> None:
    dash = Landmark(Kind.DL, "dashed", np.array([[10.0, 2.0], [13.0, 2.0]]), length=3.0)
    lmap = LandmarkMap(
        {Kind.DL: LandmarkTable.from_landmarks(Kind.DL, [dash], level=Level.MAP)},
        MapMetadata(8.4, 49.0),
    )
    path = tmp_path / f"m.{fmt}"
    write_map(lmap, path)
    text = path.read_text(encoding="utf-8")
    broken = text.replace("3.0", "-3.0", 1) if fmt != "gml" else text.replace(">3.0<", ">-3.0<")
    assert broken != text
    path.write_text(broken, encoding="utf-8")
    with pytest.raises(FormatError, match=r"length -3\.0 is not a size") as e:
        read_map(path)
    assert str(path) in e.value.one_line()
