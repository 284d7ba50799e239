"""JSON from untrusted files: deep nesting and integers beyond int64 give one-line errors
(issue [hostile] 3.), in every reader that parses JSON."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from formats.drive import read_drive
from formats.io import json_loads
from formats.maps import read_map, write_map
from lbl.errors import FormatError, LblError
from lbl.landmarks import Kind, Landmark, LandmarkMap, LandmarkTable, MapMetadata

DEEP = "[" * 100_000 + "]" * 100_000


def _map() -> LandmarkMap:
    pole = Landmark(Kind.PO, "pole", np.array([[1.0, 2.0]]))
    return LandmarkMap(
        {Kind.PO: LandmarkTable.from_landmarks(Kind.PO, [pole])}, MapMetadata(8.4, 49.0)
    )


@pytest.mark.parametrize(
    "text",
    [DEEP, '{"a": 99999999999999999999}', '{"a": -9223372036854775809}', "[" + "9" * 5000 + "]"],
)
def test_json_loads_refuses_what_later_code_cannot_hold(text: str) -> None:
    with pytest.raises(json.JSONDecodeError):
        json_loads(text)
    assert json_loads('{"a": 9223372036854775807}') == {"a": 2**63 - 1}


def _one_line(exc: LblError) -> str:
    line = exc.one_line()
    assert "\n" not in line
    return line


def test_a_geojson_map_nested_too_deep_or_with_a_huge_id(tmp_path: Path) -> None:
    deep = tmp_path / "deep.geojson"
    deep.write_text(DEEP)
    with pytest.raises(FormatError) as e:
        read_map(deep)
    assert "nested too deeply" in _one_line(e.value) and "deep.geojson" in _one_line(e.value)
    ok = tmp_path / "ok.geojson"
    write_map(_map(), ok)
    doc = json.loads(ok.read_text())
    doc["features"][0]["properties"]["id"] = 10**20
    huge = tmp_path / "huge.geojson"
    huge.write_text(json.dumps(doc))
    with pytest.raises(FormatError) as e:
        read_map(huge)
    assert "64-bit" in _one_line(e.value)


def test_a_csv_maps_sidecar_nested_too_deep(tmp_path: Path) -> None:
    path = tmp_path / "m.csv"
    write_map(_map(), path)
    (tmp_path / "m.csv.meta.json").write_text(DEEP)
    with pytest.raises(FormatError) as e:
        read_map(path)
    assert "m.csv.meta.json" in _one_line(e.value)


def test_a_drive_manifest_nested_too_deep(tmp_path: Path) -> None:
    from formats.drive import MANIFEST

    folder = tmp_path / "x.drive"
    folder.mkdir()
    (folder / MANIFEST).write_text(DEEP)
    with pytest.raises(FormatError) as e:
        read_drive(folder)
    assert "nested too deeply" in _one_line(e.value)


def test_ids_and_stamps_beyond_int64_in_a_csv_map(tmp_path: Path) -> None:
    path = tmp_path / "m.csv"
    write_map(_map(), path)
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    for column in ("id", "timestamp_ns"):
        cells = lines[1].split(",")
        cells[header.index(column)] = "99999999999999999999"
        bad = tmp_path / f"{column}.csv"
        bad.write_text("\n".join([lines[0], ",".join(cells), *lines[2:]]) + "\n")
        (tmp_path / f"{column}.csv.meta.json").write_bytes(
            (tmp_path / "m.csv.meta.json").read_bytes()
        )
        with pytest.raises(FormatError) as e:
            read_map(bad)
        assert f"{column} 99999999999999999999 beyond the 64-bit range" in _one_line(e.value)
        assert f"{column}.csv:2" in _one_line(e.value)


@pytest.mark.parametrize(
    "crs", [{"type": "name", "properties": [1, 2]}, {"properties": {"name": [1]}}]
)
def test_a_geojson_crs_of_the_wrong_shape(tmp_path: Path, crs: object) -> None:
    ok = tmp_path / "ok.geojson"
    write_map(_map(), ok)
    doc = json.loads(ok.read_text())
    doc["crs"] = crs
    bad = tmp_path / "bad.geojson"
    bad.write_text(json.dumps(doc))
    with pytest.raises(FormatError, match="crs without a name"):
        read_map(bad)


def test_an_nds_polyline_claiming_more_points_than_its_blob_holds() -> None:
    from formats import nds
    from formats.maps import MapBuilder

    blob = bytearray()
    nds.put_uvarint(blob, 1)  # one landmark
    nds.put_uvarint(blob, nds.KIND_CODES[Kind.PL] | nds.F_NO_BELIEF)
    nds.put_uvarint(blob, 0)  # subtype
    nds.put_svarint(blob, 1)  # id
    nds.put_svarint(blob, 0)  # stamp
    nds.put_uvarint(blob, 2**31)  # points: 32 GiB if believed
    blob += b"\x00" * 8
    with pytest.raises(FormatError, match="claims 2147483648 points"):
        nds._decode_tile(
            bytes(blob), 0, nds.TILE_LEVEL, subtypes=["solid"], sensors=[], builder=MapBuilder(),
            where="t.nds: tile 0",
        )  # fmt: skip


def test_a_geopackage_with_a_damaged_geometry_blob(tmp_path: Path) -> None:
    import sqlite3

    path = tmp_path / "m.gpkg"
    write_map(_map(), path)
    con = sqlite3.connect(path)
    for (name,) in con.execute("select name from sqlite_master where type='trigger'").fetchall():
        con.execute(f'drop trigger "{name}"')
    con.execute("update PO set geom = X'47500001E6100000DEADBEEFDEADBEEF'")
    con.commit()
    con.close()
    with pytest.raises(FormatError) as e:
        read_map(path)
    assert "damaged geometry" in _one_line(e.value) and "layer PO" in _one_line(e.value)
