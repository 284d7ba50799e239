"""NDS-like SQLite maps: coding primitives, the byte layout, round trips, damaged input."""

from __future__ import annotations

import contextlib
import hashlib
import json
import sqlite3
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from formats.gml import write_gml
from formats.nds import (
    FORMAT_VERSION,
    Cursor,
    degrees_to_nds,
    morton,
    nds_to_degrees,
    put_svarint,
    put_uvarint,
    read_nds,
    tile_corner,
    tile_indices,
    unmorton,
    unzigzag,
    write_nds,
    zigzag,
)
from lbl.errors import FormatError
from lbl.landmarks import Kind, Landmark, LandmarkMap, LandmarkTable, Level, MapMetadata
from tests.formats.random_map_samples import assert_maps_equal, random_map

CM = 1e-2


def _fails(path: Path) -> str:
    with pytest.raises(FormatError) as info:
        read_nds(path)
    message = str(info.value)
    assert "\n" not in message and str(path) in message
    return message


def _sql(path: Path, *statements: str) -> None:
    with contextlib.closing(sqlite3.connect(path)) as con:
        for s in statements:
            con.execute(s)
        con.commit()


# --------------------------------------------------------------------------------------------
# Primitives


@given(st.integers(min_value=-(2**63), max_value=2**63 - 1))
def test_zigzag_round_trip_and_order(n: int) -> None:
    z = zigzag(n)
    assert z >= 0 and unzigzag(z) == n
    assert z == ((n << 1) ^ (n >> 63)) & (2**64 - 1)  # the usual 64-bit definition


@given(st.lists(st.integers(min_value=-(2**63), max_value=2**63 - 1), max_size=50))
def test_varints_round_trip(values: list[int]) -> None:
    out = bytearray()
    for v in values:
        put_svarint(out, v)
    cur = Cursor(bytes(out), "x")
    assert [cur.svarint() for _ in values] == values
    assert cur.at_end()


def test_uvarint_bytes() -> None:
    out = bytearray()
    for v in (0, 1, 127, 128, 300, 2**64 - 1):
        put_uvarint(out, v)
    assert bytes(out) == bytes.fromhex("00 01 7f 8001 ac02 ffffffffffffffffff01")


def test_truncated_varint_is_a_format_error() -> None:
    with pytest.raises(FormatError, match="truncated"):
        Cursor(b"\x80\x80", "t").uvarint()
    with pytest.raises(FormatError, match="64 bits"):
        Cursor(b"\xff" * 11, "t").uvarint()


@given(st.integers(1, 15), st.data())
def test_morton_round_trip(level: int, data: st.DataObject) -> None:
    x = data.draw(st.integers(-(2**level), 2**level - 1))
    y = data.draw(st.integers(-(2 ** (level - 1)), 2 ** (level - 1) - 1))
    code = morton(x, y, level)
    assert 0 <= code < 2 ** (2 * level + 1)
    assert unmorton(code, level) == (x, y)


@given(
    st.floats(-179.999, 179.999, allow_nan=False),
    st.floats(-89.999, 89.999, allow_nan=False),
    st.integers(1, 15),
)
def test_a_coordinate_lies_in_its_tile(lon: float, lat: float, level: int) -> None:
    u = degrees_to_nds([lon, lat])
    tid = morton(*tile_indices(int(u[0]), int(u[1]), level), level)
    cx, cy = tile_corner(tid, level)
    size = 2 ** (31 - level)
    assert cx <= u[0] < cx + size and cy <= u[1] < cy + size
    assert np.all(np.abs(nds_to_degrees(u) - [lon, lat]) <= 180.0 / 2**32 + 1e-12)


# --------------------------------------------------------------------------------------------
# Round trips


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_round_trip_random_map(tmp_path: Path, seed: int) -> None:
    m = random_map(seed)
    write_nds(m, tmp_path / "m.nds")
    assert_maps_equal(read_nds(tmp_path / "m.nds"), m, xy_tol_m=1 * CM, quantised=True)


def test_round_trip_large_extent_many_tiles(tmp_path: Path) -> None:
    m = random_map(9, (30, 30, 30), origin=(-0.01, -0.01), extent_m=30_000.0)
    write_nds(m, tmp_path / "m.nds")
    with contextlib.closing(sqlite3.connect(tmp_path / "m.nds")) as con:
        n_tiles = con.execute("SELECT count(*) FROM tiles").fetchone()[0]
    assert n_tiles > 20  # tiles on both sides of the equator and of Greenwich
    assert_maps_equal(read_nds(tmp_path / "m.nds"), m, xy_tol_m=1 * CM, quantised=True)


@settings(max_examples=25, deadline=None)
@given(st.floats(-179.9, 179.9), st.floats(-84.0, 84.0), st.floats(-500.0, 500.0))
def test_coordinates_round_trip_within_1_cm_anywhere(
    tmp_path_factory: pytest.TempPathFactory, lon: float, lat: float, east_m: float
) -> None:
    lm = Landmark(Kind.PO, "pole", np.array([[east_m, -east_m / 2]]), id=1, level=Level.MAP)
    m = LandmarkMap({Kind.PO: LandmarkTable.from_landmarks(Kind.PO, [lm])}, MapMetadata(lon, lat))
    path = tmp_path_factory.mktemp("nds") / "p.nds"
    write_nds(m, path)
    got = read_nds(path)[Kind.PO].xy[0]
    assert np.hypot(*(got - lm.xy[0])) <= 0.66 * CM  # ≤ half a unit in each axis


def test_landmarks_are_in_the_tile_of_their_anchor(tmp_path: Path) -> None:
    m = random_map(4, (10, 10, 10), extent_m=10_000.0)
    path = tmp_path / "m.nds"
    write_nds(m, path)
    from formats.maps import frame_of

    expected: dict[int, int] = {}
    for t in m.tables.values():
        u = degrees_to_nds(frame_of(m).to_wgs84(t.anchor))
        for x, y in u.tolist():
            tid = morton(*tile_indices(x, y, 13), 13)
            expected[tid] = expected.get(tid, 0) + 1
    with contextlib.closing(sqlite3.connect(path)) as con:
        rows = con.execute("SELECT tile_id, level, blob FROM tiles").fetchall()
    assert {r[0] for r in rows} == set(expected)
    assert {r[1] for r in rows} == {13}
    for tid, _level, blob in rows:
        assert Cursor(blob, "").uvarint() == expected[tid]


def test_meta_table(tmp_path: Path) -> None:
    m = random_map(2, (3, 4, 5))
    write_nds(m, tmp_path / "m.nds")
    with contextlib.closing(sqlite3.connect(tmp_path / "m.nds")) as con:
        meta = dict(con.execute("SELECT key, value FROM meta"))
    assert meta["format"] == "lbl-nds-like" and meta["format_version"] == str(FORMAT_VERSION)
    assert json.loads(meta["origin"]) == {"lon0_deg": 8.43, "lat0_deg": 49.005}
    assert json.loads(meta["metadata"])["seed"] == 2
    assert json.loads(meta["counts"]) == {"PO": 3, "DL": 4, "PL": 5}


def test_golden_blob_matches_the_documented_layout(tmp_path: Path) -> None:
    # One PO at the origin and one DL, so the NDS integers are known exactly.
    lon0, lat0 = 8.4, 49.0
    origin = np.zeros((1, 2))
    po = Landmark(
        Kind.PO, "pole", origin, id=7, timestamp_ns=1000, belief=2.5, diameter=0.2, level=Level.MAP
    )
    cov = np.array([[[0.04, 0.006], [0.006, 0.01]], [[np.nan] * 2] * 2])
    dl = Landmark(
        Kind.DL,
        "dashed",
        np.zeros((2, 2)),
        cov=cov,
        id=9,
        timestamp_ns=400,
        belief=float("nan"),
        sensor="lidar",
        length=3.0,
        level=Level.MAP,
    )
    tables = {
        k: LandmarkTable.from_landmarks(k, [x for x in (po, dl) if x.kind is k]) for k in Kind
    }
    write_nds(LandmarkMap(tables, MapMetadata(lon0, lat0)), tmp_path / "g.nds")
    with contextlib.closing(sqlite3.connect(tmp_path / "g.nds")) as con:
        ((tid, blob),) = con.execute("SELECT tile_id, blob FROM tiles").fetchall()
    lon_u, lat_u = round(lon0 * 2**32 / 360), round(lat0 * 2**32 / 360)
    x, y = lon_u >> 18, lat_u >> 18
    assert tid == sum(((x >> i) & 1) << (2 * i) | ((y >> i) & 1) << (2 * i + 1) for i in range(14))
    dx, dy = lon_u - (x << 18), lat_u - (y << 18)

    def uv(n: int) -> bytes:
        out = bytearray()
        put_uvarint(out, n)
        return bytes(out)

    def sv(n: int) -> bytes:
        return uv(2 * n if n >= 0 else -2 * n - 1)

    want = uv(2)  # two landmarks, sorted by id: PO 7, DL 9
    # PO: flags kind 0 | diameter (bit 5); subtype 0; id +7; t +1000; belief 2.5*256; x, y;
    # diameter 200 mm
    want += uv(0 | 1 << 5) + uv(0) + sv(7) + sv(1000) + sv(640) + sv(dx) + sv(dy) + sv(200)
    # DL: kind 1 | cov (bit 2) | length (bit 3) | sensor (bit 7) | no belief (bit 8)
    want += uv(1 | 1 << 2 | 1 << 3 | 1 << 7 | 1 << 8) + uv(1) + sv(2) + sv(-600)
    want += sv(dx) + sv(dy) + sv(0) + sv(0)  # second vertex: delta to the first
    want += uv(0)  # sensor code 0 = "lidar"
    want += sv(3000)  # length 3000 mm
    want += uv(2000 + 1) + uv(1000) + sv(300)  # σx 0.2 m, σy 0.1 m, ρ 0.3; then a NaN vertex
    want += uv(0)
    assert blob == want
    got = read_nds(tmp_path / "g.nds")
    assert got[Kind.DL].sensor[0] == "lidar" and np.isnan(got[Kind.DL].belief[0])
    assert np.allclose(got[Kind.DL].cov[0], cov[0]) and np.all(np.isnan(got[Kind.DL].cov[1]))


def test_nds_is_at_least_5x_smaller_than_gml(tmp_path: Path) -> None:
    m = random_map(11, (40, 200, 30), nan_share=0.0)
    write_nds(m, tmp_path / "m.nds")
    write_gml(m, tmp_path / "m.gml")
    ratio = (tmp_path / "m.gml").stat().st_size / (tmp_path / "m.nds").stat().st_size
    assert ratio >= 5.0, ratio


def test_reading_does_not_change_the_file(tmp_path: Path) -> None:
    path = tmp_path / "m.nds"
    write_nds(random_map(1, (2, 2, 2)), path)
    before = hashlib.sha256(path.read_bytes()).hexdigest()
    read_nds(path)
    assert hashlib.sha256(path.read_bytes()).hexdigest() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.nds"]


def test_values_the_format_cannot_hold(tmp_path: Path) -> None:
    m = random_map(1, (2, 2, 2))
    po = m[Kind.PO].with_columns(height=np.array([np.inf, 1.0]))
    with pytest.raises(FormatError, match="infinite height"):
        write_nds(LandmarkMap({**m.tables, Kind.PO: po}, m.metadata), tmp_path / "x.nds")
    cov = m[Kind.DL].cov.copy()
    cov[0] = [[-1.0, 0.0], [0.0, 1.0]]
    dl = m[Kind.DL].with_vertices(m[Kind.DL].xy, cov)
    with pytest.raises(FormatError, match="negative variance"):
        write_nds(LandmarkMap({**m.tables, Kind.DL: dl}, m.metadata), tmp_path / "x.nds")
    assert not list(tmp_path.iterdir())


# --------------------------------------------------------------------------------------------
# Not ours, damaged


def test_not_an_sqlite_file(tmp_path: Path) -> None:
    path = tmp_path / "x.nds"
    path.write_bytes(b"this is a text file, not a database\n" * 100)
    assert "not an SQLite database" in _fails(path)


def test_sqlite_without_meta(tmp_path: Path) -> None:
    path = tmp_path / "x.nds"
    _sql(path, "CREATE TABLE roads (id INTEGER)")
    assert "no meta" in _fails(path)


def test_empty_file(tmp_path: Path) -> None:
    path = tmp_path / "x.nds"
    path.write_bytes(b"")
    assert "no meta" in _fails(path)


def test_foreign_meta_table(tmp_path: Path) -> None:
    path = tmp_path / "x.nds"
    _sql(path, "CREATE TABLE meta (key TEXT, value TEXT)", "INSERT INTO meta VALUES ('a', 'b')")
    assert "not an lbl NDS-like map" in _fails(path)
    path.unlink()
    _sql(path, "CREATE TABLE meta (name TEXT, data BLOB)")
    assert "no meta(key, value)" in _fails(path)


def test_wrong_version(tmp_path: Path) -> None:
    path = tmp_path / "m.nds"
    write_nds(random_map(1, (2, 2, 2)), path)
    _sql(path, "UPDATE meta SET value = '99' WHERE key = 'format_version'")
    assert "unsupported NDS-like format version 99" in _fails(path)


def test_truncated_file(tmp_path: Path) -> None:
    path = tmp_path / "m.nds"
    write_nds(random_map(1, (50, 200, 50)), path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    _fails(path)


def test_damaged_tiles(tmp_path: Path) -> None:
    path = tmp_path / "m.nds"
    write_nds(random_map(1, (5, 5, 5), extent_m=100.0), path)
    _sql(path, "UPDATE tiles SET blob = substr(blob, 1, length(blob) - 3)")
    assert "truncated" in _fails(path) and "tile" in _fails(path)
    write_nds(random_map(1, (5, 5, 5), extent_m=100.0), path)
    _sql(path, "UPDATE tiles SET blob = blob || x'00'")
    assert "bytes after the last landmark" in _fails(path)
    write_nds(random_map(1, (5, 5, 5), extent_m=100.0), path)
    _sql(path, "UPDATE tiles SET blob = x'01' || x'03'")
    assert "bad landmark flags" in _fails(path)


def test_missing_tile_is_noticed(tmp_path: Path) -> None:
    path = tmp_path / "m.nds"
    write_nds(random_map(1, (20, 20, 20), extent_m=20_000.0), path)
    _sql(path, "DELETE FROM tiles WHERE tile_id = (SELECT min(tile_id) FROM tiles)")
    assert "tiles missing" in _fails(path)
