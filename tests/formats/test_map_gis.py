"""GeoJSON, CSV and GeoPackage maps: round trips, the §13.1 contract, GDAL's view, bad input."""

from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import Any

import geopandas as gpd
import numpy as np
import pyogrio
import pytest
import shapely

from formats.gis import (
    dumps_geojson,
    read_csv,
    read_geojson,
    read_gpkg,
    write_csv,
    write_geojson,
    write_gpkg,
)
from formats.io import sidecar_path
from lbl.errors import FormatError
from lbl.frames import LocalFrame
from lbl.landmarks import Kind, LandmarkMap
from tests.formats.random_map_samples import assert_maps_equal, canonical, random_map

MM = 1e-3
WRITERS = {"geojson": write_geojson, "csv": write_csv, "gpkg": write_gpkg}
READERS = {"geojson": read_geojson, "csv": read_csv, "gpkg": read_gpkg}
CONTRACT_ORDER = (
    "kind",
    "subtype",
    "id",
    "belief",
    "timestamp_ns",
    "length",
    "width",
    "diameter",
    "height",
    "cov",
)
CONTRACT = {
    "kind",
    "subtype",
    "id",
    "belief",
    "timestamp_ns",
    "length",
    "width",
    "diameter",
    "height",
    "cov",
}


def _fails(reader: Any, path: Path) -> str:
    with pytest.raises(FormatError) as info:
        reader(path)
    message = str(info.value)
    assert "\n" not in message and str(path) in message
    return message


@pytest.mark.parametrize("fmt", sorted(WRITERS))
@pytest.mark.parametrize("seed", [0, 1])
def test_round_trip_random_map(tmp_path: Path, fmt: str, seed: int) -> None:
    m = random_map(seed, extras=True)
    path = tmp_path / f"m.{fmt}"
    WRITERS[fmt](m, path)
    assert_maps_equal(READERS[fmt](path), m, xy_tol_m=1 * MM, extras=True)


@pytest.mark.parametrize("fmt", sorted(WRITERS))
def test_round_trip_of_an_empty_kind(tmp_path: Path, fmt: str) -> None:
    m = random_map(3, (4, 0, 2))
    WRITERS[fmt](m, tmp_path / f"m.{fmt}")
    assert_maps_equal(READERS[fmt](tmp_path / f"m.{fmt}"), m, xy_tol_m=1 * MM)


# --------------------------------------------------------------------------------------------
# GeoJSON contract


def test_geojson_follows_the_contract(tmp_path: Path) -> None:
    m = random_map(2)
    doc = json.loads(dumps_geojson(m))
    assert doc["type"] == "FeatureCollection"
    assert doc["lbl_metadata"]["lon0_deg"] == 8.43 and doc["lbl_metadata"]["seed"] == 2
    assert len(doc["features"]) == len(m)
    for f in doc["features"]:
        props, geom = f["properties"], f["geometry"]
        assert set(props) <= CONTRACT | {"sensor"}
        assert props["kind"] in ("PO", "DL", "PL") and isinstance(props["subtype"], str)
        want = "Point" if props["kind"] == "PO" else "LineString"
        assert geom["type"] == want
        n = 1 if want == "Point" else len(geom["coordinates"])
        if "cov" in props:
            assert isinstance(props["cov"], str) and len(props["cov"].split()) == 4 * n
        if "id" in props:
            assert isinstance(props["id"], int)
        assert isinstance(props["timestamp_ns"], int)
    text = dumps_geojson(m)
    assert "NaN" not in text.replace('"NaN', "").replace(" NaN", "").replace("NaN ", "")


def test_geojson_from_another_tool(tmp_path: Path) -> None:
    doc = {
        "type": "FeatureCollection",
        "name": "exported from QGIS",
        "crs": {"type": "name", "properties": {"name": "urn:ogc:def:crs:OGC:1.3:CRS84"}},
        "features": [
            {
                "type": "Feature",
                "geometry": {"type": "Point", "coordinates": [8.41, 49.01, 112.0]},
                "properties": {"kind": "PO", "subtype": "pole", "id": "17", "colour": "grey"},
            },
            {
                "type": "Feature",
                "geometry": {"type": "LineString", "coordinates": [[8.42, 49.0], [8.42, 49.001]]},
                "properties": {"kind": "dl", "subtype": "stop", "id": "stop-A", "width": 0.5},
            },
            {
                "type": "Feature",
                "geometry": {
                    "type": "LineString",
                    "coordinates": [[8.40, 49.02], [8.43, 49.02], [8.44, 49.03]],
                },
                "properties": {
                    "kind": 2,
                    "subtype": "solid",
                    "timestamp_ns": "1700000000000000001",
                },
            },
        ],
    }
    path = tmp_path / "other.geojson"
    path.write_text(json.dumps(doc))
    m = read_geojson(path)
    assert m.counts() == {"PO": 1, "DL": 1, "PL": 1}
    assert (m.metadata.lon0_deg, m.metadata.lat0_deg) == pytest.approx((8.42, 49.015))
    assert m[Kind.PO].ids[0] == 17 and m[Kind.PO].extra["colour"][0] == "grey"
    assert m[Kind.DL].ids[0] == -1 and m[Kind.DL].extra["source_id"][0] == "stop-A"
    assert m[Kind.PL].timestamp_ns[0] == 1_700_000_000_000_000_001
    assert np.isnan(m[Kind.PO].belief[0]) and np.all(np.isnan(m[Kind.PL].cov))
    assert m[Kind.DL].length[0] == pytest.approx(111.2, abs=0.2)  # from the geometry
    frame = LocalFrame(m.metadata.lon0_deg, m.metadata.lat0_deg)
    assert np.allclose(frame.to_wgs84(m[Kind.PO].xy), [[8.41, 49.01]], atol=1e-10)
    write_geojson(m, tmp_path / "back.geojson")
    again = json.loads((tmp_path / "back.geojson").read_text())
    assert again["features"][0]["properties"]["colour"] == "grey"


def _feature_collection(**props: Any) -> dict[str, Any]:
    return {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "geometry": {"type": "Point", "coordinates": [8.4, 49.0]},
                "properties": {"kind": "PO", "subtype": "pole"},
            },
            {
                "type": "Feature",
                "geometry": {"type": "Point", "coordinates": [8.4, 49.0]},
                "properties": props,
            },
        ],
    }


@pytest.mark.parametrize(
    ("props", "message"),
    [
        ({"subtype": "pole"}, "features[1]: missing required property 'kind'"),
        ({"kind": "PO"}, "features[1]: missing required property 'subtype'"),
        ({"kind": "XX", "subtype": "a"}, "unknown landmark kind 'XX'"),
        ({"kind": "DL", "subtype": "a"}, "DL landmark needs a LineString geometry, not Point"),
        ({"kind": "PO", "subtype": "a", "belief": "high"}, "'belief' must be a number"),
        ({"kind": "PO", "subtype": "a", "timestamp_ns": 1.5}, "'timestamp_ns' must be an integer"),
        ({"kind": "PO", "subtype": "a", "cov": "1 2 3"}, "covariance has 3 values"),
    ],
)
def test_geojson_features_that_break_the_contract(
    tmp_path: Path, props: dict[str, Any], message: str
) -> None:
    path = tmp_path / "bad.geojson"
    path.write_text(json.dumps(_feature_collection(**props)))
    assert message in _fails(read_geojson, path)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('{"type": "FeatureCollection", "features": [', "not valid JSON"),
        ("[1, 2, 3]", "not a GeoJSON FeatureCollection"),
        ('{"type": "FeatureCollection"}', "without a features array"),
        (
            '{"type": "FeatureCollection", "features": [], '
            '"crs": {"type": "name", "properties": {"name": "EPSG:25832"}}}',
            "EPSG:25832",
        ),
        ('{"type": "FeatureCollection", "features": [{"type": "Feature"}]}', "without geometry"),
    ],
)
def test_broken_geojson(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "bad.geojson"
    path.write_text(text)
    assert message in _fails(read_geojson, path)


def test_truncated_geojson_names_the_line(tmp_path: Path) -> None:
    path = tmp_path / "t.geojson"
    text = dumps_geojson(random_map(0, (3, 3, 3)))
    path.write_text(text[: len(text) // 2])
    assert f"{path}:" in _fails(read_geojson, path)


# --------------------------------------------------------------------------------------------
# What GDAL (QGIS's reader) sees


def _assert_gdal_sees(gdf: gpd.GeoDataFrame, n: int, kinds: set[str]) -> None:
    assert gdf.crs is not None and gdf.crs.to_epsg() == 4326
    assert len(gdf) == n
    assert bool(shapely.is_valid(np.asarray(gdf.geometry.values)).all())
    assert set(gdf["kind"]) == kinds


def test_gdal_reads_our_geojson_without_warnings(tmp_path: Path) -> None:
    m = random_map(5)
    tables = {
        k: t.with_columns(ids=np.arange(len(t)) + 100 * i)
        for i, (k, t) in enumerate(m.tables.items())
    }
    m = LandmarkMap(tables, m.metadata)  # every landmark with an id, as in lbl's own maps
    write_geojson(m, tmp_path / "m.geojson")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gdf = pyogrio.read_dataframe(tmp_path / "m.geojson")
    _assert_gdal_sees(gdf, len(m), {"PO", "DL", "PL"})
    assert {"subtype", "id", "timestamp_ns", "cov"} <= set(gdf.columns)


def test_gdal_reads_our_geopackage(tmp_path: Path) -> None:
    m = random_map(5)
    path = tmp_path / "m.gpkg"
    write_gpkg(m, path)
    layers = dict(pyogrio.list_layers(path))
    assert layers == {"PO": "Point", "DL": "LineString", "PL": "LineString", "lbl_metadata": None}
    for kind in Kind:
        info = pyogrio.read_info(path, layer=kind.value)
        assert info["crs"] == "EPSG:4326"
        assert list(info["fields"][:10]) == list(CONTRACT_ORDER)
        gdf = pyogrio.read_dataframe(path, layer=kind.value)
        _assert_gdal_sees(gdf, len(m[kind]), {kind.value})
    meta = pyogrio.read_dataframe(path, layer="lbl_metadata")
    assert dict(zip(meta["key"], meta["value"], strict=True))["seed"] == "5"


def test_gdal_reads_our_csv_with_wkt(tmp_path: Path) -> None:
    m = random_map(5)
    write_csv(m, tmp_path / "m.csv")
    gdf = pyogrio.read_dataframe(
        tmp_path / "m.csv", GEOM_POSSIBLE_NAMES="wkt", KEEP_GEOM_COLUMNS="NO"
    )
    assert len(gdf) == len(m) and bool(shapely.is_valid(np.asarray(gdf.geometry.values)).all())
    assert set(shapely.get_type_id(np.asarray(gdf.geometry.values))) == {0, 1}  # points, lines


# --------------------------------------------------------------------------------------------
# CSV specifics


def test_csv_sidecar_holds_the_metadata(tmp_path: Path) -> None:
    m = random_map(1, (2, 2, 2))
    path = tmp_path / "m.csv"
    write_csv(m, path)
    side = json.loads(sidecar_path(path).read_text())
    assert side["lbl_metadata"]["notes"] == m.metadata.notes
    assert path.read_text().splitlines()[0].startswith("id,kind,subtype,wkt,belief,timestamp_ns")
    sidecar_path(path).unlink()
    got = read_csv(path)
    assert got.counts() == m.counts()
    frame = LocalFrame(got.metadata.lon0_deg, got.metadata.lat0_deg)
    want = LocalFrame(8.43, 49.005)
    for kind in Kind:
        a = frame.to_wgs84(canonical(got[kind]).xy)
        b = want.to_wgs84(canonical(m[kind]).xy)
        assert np.abs(a - b).max() < 1e-8


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("id,kind,wkt\n1,PO,POINT (8.4 49)\n", ":1: CSV map lacks column(s) subtype"),
        ("kind,subtype\nPO,pole\n", ":1: CSV map lacks column(s) wkt"),
        ("kind,subtype,wkt\nPO,pole,POINT (8.4 49)\nPO,pole,POINT (8.4\n", ":3: bad WKT"),
        ("kind,subtype,wkt\nPO,pole,POINT (8.4 49)\nPO,,POINT (8.4 49)\n", ":3: missing required"),
        ("kind,subtype,wkt,id\nPL,solid,LINESTRING (8.4 49),x\n", ":2:"),
        ("", "empty file"),
    ],
)
def test_broken_csv(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(text)
    assert message in _fails(read_csv, path)


def test_broken_sidecar(tmp_path: Path) -> None:
    path = tmp_path / "m.csv"
    write_csv(random_map(1, (1, 1, 1)), path)
    sidecar_path(path).write_text("{not json")
    with pytest.raises(FormatError, match="sidecar"):
        read_csv(path)


# --------------------------------------------------------------------------------------------
# GeoPackage specifics


def test_gpkg_in_another_crs_is_reprojected(tmp_path: Path) -> None:
    m = random_map(6, (5, 5, 5), nan_share=1.0)
    write_gpkg(m, tmp_path / "m.gpkg")
    utm = tmp_path / "utm.gpkg"
    for kind in Kind:
        gdf = pyogrio.read_dataframe(tmp_path / "m.gpkg", layer=kind.value).to_crs(25832)
        pyogrio.write_dataframe(gdf, utm, layer=kind.value)
    got = read_gpkg(utm)
    assert got.counts() == m.counts()
    frame = LocalFrame(got.metadata.lon0_deg, got.metadata.lat0_deg)
    for kind in Kind:
        a = frame.to_wgs84(canonical(got[kind]).xy)
        b = LocalFrame(8.43, 49.005).to_wgs84(canonical(m[kind]).xy)
        assert np.abs(a - b).max() < 1e-8


def test_not_a_geopackage(tmp_path: Path) -> None:
    path = tmp_path / "x.gpkg"
    path.write_text("hello")
    assert "not a GeoPackage" in _fails(read_gpkg, path)


def test_geopackage_without_landmark_layers(tmp_path: Path) -> None:
    path = tmp_path / "x.gpkg"
    gdf = gpd.GeoDataFrame({"a": [1]}, geometry=shapely.points([[8.4, 49.0]]), crs=4326)
    pyogrio.write_dataframe(gdf, path, layer="roads")
    assert "no PO, DL or PL layer" in _fails(read_gpkg, path)


def test_geopackage_row_of_the_wrong_kind(tmp_path: Path) -> None:
    path = tmp_path / "x.gpkg"
    gdf = gpd.GeoDataFrame(
        {"kind": ["PO", "DL"], "subtype": ["pole", "dashed"]},
        geometry=shapely.points([[8.4, 49.0], [8.5, 49.0]]),
        crs=4326,
    )
    pyogrio.write_dataframe(gdf, path, layer="PO")
    assert "layer PO, fid 2: a DL landmark in layer PO" in _fails(read_gpkg, path)


def test_zero_length_lines_are_warned_about(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    m = random_map(1, (1, 2, 1))
    xy = m[Kind.DL].xy.copy()
    xy[1] = xy[0]
    dl = m[Kind.DL].with_vertices(xy)
    write_geojson(LandmarkMap({**m.tables, Kind.DL: dl}, m.metadata), tmp_path / "z.geojson")
    assert "1 DL landmarks have zero length" in caplog.text


def test_a_csv_map_and_a_sidecar_of_another_write_are_told(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """[hostile] 6.: a kill between the two renames of a CSV map leaves a new sidecar beside
    an old CSV (or the reverse): the sidecar records its CSV's sha256, and a pair that does
    not belong together is a warning naming the sidecar (a CSV edited by hand is one too, and
    keeps its metadata)."""
    from formats.gis import read_csv, write_csv
    from lbl.landmarks import Kind, Landmark, LandmarkMap, LandmarkTable, MapMetadata

    def one(x: float, notes: str) -> LandmarkMap:
        pole = Landmark(Kind.PO, "pole", np.array([[x, 0.0]]))
        tables = {k: LandmarkTable.empty(k) for k in Kind}
        tables[Kind.PO] = LandmarkTable.from_landmarks(Kind.PO, [pole])
        return LandmarkMap(tables, MapMetadata(8.4, 49.0, notes=notes))

    write_csv(one(0.0, "old"), tmp_path / "old.csv")
    write_csv(one(5.0, "new"), tmp_path / "new.csv")
    with caplog.at_level("WARNING", logger="lbl"):
        assert read_csv(tmp_path / "new.csv").metadata.notes == "new"
    assert not caplog.messages
    (tmp_path / "new.csv.meta.json").replace(tmp_path / "old.csv.meta.json")
    with caplog.at_level("WARNING", logger="lbl"):
        read_csv(tmp_path / "old.csv")
    (msg,) = caplog.messages
    assert "old.csv.meta.json" in msg and "another version of this CSV" in msg
