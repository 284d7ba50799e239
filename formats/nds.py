"""The NDS-like compact map format (spec §13): one SQLite file of tiles of varint-coded landmarks.

Like NDS, coordinates are 32-bit integers at 360°/2³² per unit (≈ 9.3 mm; rounding moves a
vertex by ≤ 6.6 mm) and the map is cut into the tiles of a fixed grid (NDS level 13 by default:
180°/2¹³ ≈ 0.022° squares, ≈ 2.4 km × 1.6 km at 49° N) keyed by the Morton code of their (x, y)
indices. Each tile's BLOB holds the landmarks whose anchor (PO point, DL midpoint, PL vertex
mean) falls in the tile, delta- and zig-zag-varint-coded. Readable with the standard ``sqlite3``
module; the byte layout (format version 1) is documented in ``docs/formats.md``; the code here is
its reference implementation.

Quantisation (version 1): coordinates 1 NDS unit; belief 1/256; length, width, diameter, height
1 mm; covariances as σx, σy in 0.1 mm and ρ in 1/1000 (the 2×2 matrix is symmetrised, ρ
clipped to [−1, 1]). Ids, timestamps, subtypes and sensors are exact. The evidence of a map
fused from several drives ([fleet]: ``lbl.landmarks.EVIDENCE_COLUMNS``) goes into a table of its
own, ``evidence``, keyed by kind and id; other properties (``LandmarkTable.extra``) are not
stored.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import math
import sqlite3
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from formats.io import atomic_path, json_loads
from formats.maps import (
    MapBuilder,
    check_readable,
    frame_of,
    metadata_to_dict,
    stamp_metadata,
    table_lonlat,
)
from lbl.errors import FormatError
from lbl.landmarks import EVIDENCE_COLUMNS, Kind, LandmarkMap, LandmarkTable

log = logging.getLogger("lbl")

FORMAT_NAME = "lbl-nds-like"
FORMAT_VERSION = 1
#: NDS tiling level of the fixed grid (tile edge 180°/2**level).
TILE_LEVEL = 13

UNITS_PER_DEGREE = 2.0**32 / 360.0
BELIEF_SCALE = 256.0  # units per LLR
ATTR_SCALE = 1000.0  # units per metre (mm)
SIGMA_SCALE = 10000.0  # units per metre (0.1 mm)
RHO_SCALE = 1000.0

# Landmark flags (a uvarint at the start of every landmark record).
KIND_CODES = {Kind.PO: 0, Kind.DL: 1, Kind.PL: 2}
_KINDS = {v: k for k, v in KIND_CODES.items()}
F_COV = 1 << 2
F_LENGTH = 1 << 3
F_WIDTH = 1 << 4
F_DIAMETER = 1 << 5
F_HEIGHT = 1 << 6
F_SENSOR = 1 << 7
F_NO_BELIEF = 1 << 8
_ATTR_FLAGS: tuple[tuple[str, int], ...] = (
    ("length", F_LENGTH),
    ("width", F_WIDTH),
    ("diameter", F_DIAMETER),
    ("height", F_HEIGHT),
)
_KNOWN_FLAGS = (1 << 9) - 1
_MAX_VARINT_BYTES = 10

_SCHEMA = """
PRAGMA page_size = 1024;
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE tiles (tile_id INTEGER PRIMARY KEY, level INTEGER NOT NULL, blob BLOB NOT NULL);
"""
_EVIDENCE_SCHEMA = """
CREATE TABLE evidence (kind INTEGER NOT NULL, id INTEGER NOT NULL, drives_in_view INTEGER,
    drives_seen INTEGER, first_seen_ns INTEGER, last_seen_ns INTEGER, pass_belief REAL,
    PRIMARY KEY (kind, id)) WITHOUT ROWID;
"""

IntArray = NDArray[np.int64]


# --------------------------------------------------------------------------------------------
# Integer coding


def zigzag(n: int) -> int:
    """Map signed to unsigned integers: 0, −1, 1, −2, … → 0, 1, 2, 3, …

    >>> [zigzag(v) for v in (0, -1, 1, -2, 2)]
    [0, 1, 2, 3, 4]
    """
    return n << 1 if n >= 0 else ((-n) << 1) - 1


def unzigzag(z: int) -> int:
    """Inverse of :func:`zigzag`.

    >>> [unzigzag(v) for v in (0, 1, 2, 3, 4)]
    [0, -1, 1, -2, 2]
    """
    return (z >> 1) ^ -(z & 1)


def put_uvarint(out: bytearray, n: int) -> None:
    """Append an unsigned LEB128 varint (7 bits per byte, low bits first, high bit = more).

    >>> b = bytearray(); put_uvarint(b, 300); bytes(b)
    b'\\xac\\x02'
    """
    if n < 0:
        raise ValueError(f"uvarint of negative {n}")
    while n >= 0x80:
        out.append((n & 0x7F) | 0x80)
        n >>= 7
    out.append(n)


def put_svarint(out: bytearray, n: int) -> None:
    """Append a signed integer as the uvarint of its zig-zag code."""
    put_uvarint(out, zigzag(n))


class Cursor:
    """Reads varints from a BLOB; running off its end is a :class:`FormatError`."""

    def __init__(self, data: bytes, where: str) -> None:
        self.data = data
        self.pos = 0
        self.where = where

    def uvarint(self) -> int:
        """The next unsigned varint."""
        n = shift = 0
        data, pos = self.data, self.pos
        for _ in range(_MAX_VARINT_BYTES):
            if pos >= len(data):
                raise FormatError("tile data ends inside a landmark (truncated)", where=self.where)
            b = data[pos]
            pos += 1
            n |= (b & 0x7F) << shift
            if b < 0x80:
                self.pos = pos
                return n
            shift += 7
        raise FormatError("bad varint in tile data (longer than 64 bits)", where=self.where)

    def svarint(self) -> int:
        """The next zig-zag-coded signed varint."""
        return unzigzag(self.uvarint())

    def remaining(self) -> int:
        """Bytes not read yet."""
        return len(self.data) - self.pos

    def at_end(self) -> bool:
        """Whether every byte has been read."""
        return self.pos == len(self.data)


# --------------------------------------------------------------------------------------------
# NDS coordinates and tiles


def degrees_to_nds(deg: ArrayLike) -> IntArray:
    """Degrees → NDS 32-bit units (360°/2³² each), rounded; longitudes wrap into [−2³¹, 2³¹).

    >>> degrees_to_nds([180.0, -180.0, 90.0]).tolist()
    [-2147483648, -2147483648, 1073741824]
    """
    u = np.rint(np.asarray(deg, dtype=np.float64) * UNITS_PER_DEGREE).astype(np.int64)
    return np.asarray(((u + 2**31) % 2**32) - 2**31, dtype=np.int64)


def nds_to_degrees(units: ArrayLike) -> NDArray[np.float64]:
    """NDS units → degrees."""
    return np.asarray(units, dtype=np.float64) / UNITS_PER_DEGREE


def tile_indices(lon_u: int, lat_u: int, level: int = TILE_LEVEL) -> tuple[int, int]:
    """Signed (x, y) indices of the level-``level`` tile holding an NDS coordinate.

    x has ``level + 1`` bits (longitude spans 2³² units), y has ``level`` bits (latitude spans
    2³¹); both are the top bits of the two's-complement coordinates.

    >>> tile_indices(0, 0), tile_indices(-1, -1)
    ((0, 0), (-1, -1))
    """
    shift = 31 - level
    lat = min(max(lat_u, -(2**30)), 2**30 - 1)
    return lon_u >> shift, lat >> shift


def morton(x: int, y: int, level: int = TILE_LEVEL) -> int:
    """The tile id: the Morton code of the tile indices, x bits at even and y bits at odd
    positions (x masked to ``level + 1`` bits, y to ``level`` bits, two's complement).

    >>> morton(1, 0), morton(0, 1), morton(3, 3), morton(-1, -1, level=2)
    (1, 2, 15, 31)
    """
    xu, yu = x & ((1 << (level + 1)) - 1), y & ((1 << level) - 1)
    code = 0
    for i in range(level + 1):
        code |= ((xu >> i) & 1) << (2 * i)
        code |= ((yu >> i) & 1) << (2 * i + 1)
    return code


def unmorton(code: int, level: int = TILE_LEVEL) -> tuple[int, int]:
    """Signed tile indices (x, y) of a tile id (inverse of :func:`morton`).

    >>> unmorton(morton(-5, 7, 4), 4)
    (-5, 7)
    """
    x = y = 0
    for i in range(level + 1):
        x |= ((code >> (2 * i)) & 1) << i
        y |= ((code >> (2 * i + 1)) & 1) << i
    x = x - (1 << (level + 1)) if x >= 1 << level else x
    y = y - (1 << level) if y >= 1 << (level - 1) else y
    return x, y


def tile_corner(tile_id: int, level: int = TILE_LEVEL) -> tuple[int, int]:
    """South-west corner of a tile in NDS units (lon, lat)."""
    x, y = unmorton(tile_id, level)
    return x << (31 - level), y << (31 - level)


# --------------------------------------------------------------------------------------------
# Writing


@dataclass(frozen=True)
class _Quantised:
    """One table's columns as the integers the BLOB stores."""

    units: IntArray  # (P, 2) NDS units
    belief: IntArray  # (N,) code; valid where has_belief
    has_belief: NDArray[np.bool_]
    attrs: dict[str, tuple[IntArray, NDArray[np.bool_]]]
    cov_ok: NDArray[np.bool_]  # (P,) vertex covariance known
    sigma: IntArray  # (P, 2) σx, σy codes
    rho: IntArray  # (P,)


def _quantise(table: LandmarkTable, lonlat: NDArray[np.float64], where: str) -> _Quantised:
    units = degrees_to_nds(lonlat).reshape(-1, 2)
    belief = np.asarray(table.belief, dtype=np.float64)
    if np.any(np.isinf(belief)):
        raise FormatError("cannot store an infinite belief", where=where)
    has_belief = np.isfinite(belief)
    attrs = {}
    for name, _flag in _ATTR_FLAGS:
        v = np.asarray(getattr(table, name), dtype=np.float64)
        if np.any(np.isinf(v)):
            raise FormatError(f"cannot store an infinite {name}", where=where)
        ok = np.isfinite(v)
        attrs[name] = (np.rint(np.where(ok, v, 0.0) * ATTR_SCALE).astype(np.int64), ok)
    cov = np.asarray(table.cov, dtype=np.float64).reshape(-1, 2, 2)
    cov_ok = ~np.any(np.isnan(cov), axis=(1, 2))
    c = np.where(cov_ok[:, None, None], cov, 0.0)
    if np.any(np.isinf(c)):
        raise FormatError("cannot store an infinite covariance", where=where)
    var = np.stack([c[:, 0, 0], c[:, 1, 1]], axis=1)
    if np.any(var < 0.0):
        raise FormatError("cannot store a covariance with a negative variance", where=where)
    sig = np.sqrt(var)
    prod = sig[:, 0] * sig[:, 1]
    xy = 0.5 * (c[:, 0, 1] + c[:, 1, 0])
    rho = np.clip(np.divide(xy, prod, out=np.zeros_like(xy), where=prod > 0.0), -1.0, 1.0)
    return _Quantised(
        units=units,
        belief=np.rint(np.where(has_belief, belief, 0.0) * BELIEF_SCALE).astype(np.int64),
        has_belief=has_belief,
        attrs=attrs,
        cov_ok=cov_ok,
        sigma=np.rint(sig * SIGMA_SCALE).astype(np.int64),
        rho=np.rint(rho * RHO_SCALE).astype(np.int64),
    )


class _Dictionary:
    """A string table: index of each distinct string, in order of first use."""

    def __init__(self) -> None:
        self.index: dict[str, int] = {}

    def code(self, text: str) -> int:
        return self.index.setdefault(text, len(self.index))

    def values(self) -> list[str]:
        return list(self.index)


@dataclass
class _TileState:
    out: bytearray
    count: int = 0
    prev_id: int = 0
    prev_ts: int = 0


def _encode_landmark(
    st: _TileState,
    corner: tuple[int, int],
    *,
    table: LandmarkTable,
    q: _Quantised,
    i: int,
    subtypes: _Dictionary,
    sensors: _Dictionary,
) -> None:
    out = st.out
    a, b = int(table.offsets[i]), int(table.offsets[i + 1])
    flags = KIND_CODES[table.kind]
    cov_any = bool(q.cov_ok[a:b].any())
    flags |= F_COV if cov_any else 0
    for name, flag in _ATTR_FLAGS:
        flags |= flag if q.attrs[name][1][i] else 0
    sensor = str(table.sensor[i])
    flags |= F_SENSOR if sensor else 0
    flags |= 0 if q.has_belief[i] else F_NO_BELIEF
    put_uvarint(out, flags)
    put_uvarint(out, subtypes.code(str(table.subtype[i])))
    ident, ts = int(table.ids[i]), int(table.timestamp_ns[i])
    put_svarint(out, ident - st.prev_id)
    put_svarint(out, ts - st.prev_ts)
    st.prev_id, st.prev_ts = ident, ts
    if q.has_belief[i]:
        put_svarint(out, int(q.belief[i]))
    if table.kind is Kind.PL:
        put_uvarint(out, b - a)
    px, py = corner
    for x, y in q.units[a:b].tolist():
        put_svarint(out, x - px)
        put_svarint(out, y - py)
        px, py = x, y
    if sensor:
        put_uvarint(out, sensors.code(sensor))
    for name, _flag in _ATTR_FLAGS:
        codes, ok = q.attrs[name]
        if ok[i]:
            put_svarint(out, int(codes[i]))
    if cov_any:
        for v in range(a, b):
            if not q.cov_ok[v]:
                put_uvarint(out, 0)
                continue
            put_uvarint(out, int(q.sigma[v, 0]) + 1)
            put_uvarint(out, int(q.sigma[v, 1]))
            put_svarint(out, int(q.rho[v]))
    st.count += 1


def encode_tiles(
    lmap: LandmarkMap, level: int = TILE_LEVEL, *, where: str = "NDS"
) -> tuple[dict[int, bytes], list[str], list[str]]:
    """Encode a map into tile BLOBs.

    Returns:
        ``(tiles, subtypes, sensors)``: tile id → BLOB, and the two string tables.
    """
    frame = frame_of(lmap)
    subtypes, sensors = _Dictionary(), _Dictionary()
    entries: list[tuple[int, int, int, Kind, int]] = []  # (tile, id, order, kind, row)
    quantised: dict[Kind, _Quantised] = {}
    for kind, table in lmap.tables.items():
        if not len(table):
            continue
        quantised[kind] = _quantise(table, table_lonlat(table, frame), f"{where}: {kind.value}")
        anchor = degrees_to_nds(frame.to_wgs84(table.anchor))
        for i, (ax, ay) in enumerate(anchor.tolist()):
            tid = morton(*tile_indices(ax, ay, level), level)
            entries.append((tid, int(table.ids[i]), len(entries), kind, i))
    entries.sort(key=lambda e: e[:3])
    states: dict[int, _TileState] = {}
    for tid, _ident, _order, kind, i in entries:
        st = states.setdefault(tid, _TileState(bytearray()))
        _encode_landmark(
            st,
            tile_corner(tid, level),
            table=lmap[kind],
            q=quantised[kind],
            i=i,
            subtypes=subtypes,
            sensors=sensors,
        )
    tiles = {}
    for tid, st in states.items():
        head = bytearray()
        put_uvarint(head, st.count)
        tiles[tid] = bytes(head + st.out)
    return tiles, subtypes.values(), sensors.values()


def write_nds(lmap: LandmarkMap, path: Path | str, *, level: int = TILE_LEVEL) -> None:
    """Write a map as an NDS-like SQLite file, atomically.

    Args:
        lmap: the map.
        path: the output file.
        level: NDS tiling level, 1…15 (default 13).

    Raises:
        FormatError: a value the format cannot hold (infinite, negative variance) or an
            unwritable place.
    """
    if not 1 <= level <= 15:
        raise FormatError(f"NDS tile level must be 1…15, not {level}", where=str(path))
    md = stamp_metadata(lmap.metadata)
    tiles, subtypes, sensors = encode_tiles(lmap, level, where=str(path))
    evidence = _evidence_rows(lmap, str(path))
    kept = set(EVIDENCE_COLUMNS) if evidence else set()
    dropped = sorted({name for t in lmap.tables.values() for name in t.extra} - kept)
    if dropped:
        log.warning("%s: the NDS-like format does not keep properties %s", path, dropped)
    meta = {
        "format": FORMAT_NAME,
        "format_version": str(FORMAT_VERSION),
        "level": str(level),
        "origin": json.dumps({"lon0_deg": md.lon0_deg, "lat0_deg": md.lat0_deg}),
        "metadata": json.dumps(metadata_to_dict(md), sort_keys=True),
        "subtypes": json.dumps(subtypes),
        "sensors": json.dumps(sensors),
        "counts": json.dumps(lmap.counts()),
    }
    with atomic_path(path) as tmp:
        try:
            with contextlib.closing(sqlite3.connect(tmp)) as con:
                con.executescript(_SCHEMA)
                con.executemany("INSERT INTO meta (key, value) VALUES (?, ?)", meta.items())
                con.executemany(
                    "INSERT INTO tiles (tile_id, level, blob) VALUES (?, ?, ?)",
                    ((tid, level, blob) for tid, blob in sorted(tiles.items())),
                )
                if evidence:
                    con.executescript(_EVIDENCE_SCHEMA)
                    con.executemany("INSERT INTO evidence VALUES (?, ?, ?, ?, ?, ?, ?)", evidence)
                con.commit()
        except sqlite3.Error as exc:
            raise FormatError(f"cannot write the SQLite file: {exc}", where=str(path)) from None


# --------------------------------------------------------------------------------------------
# Reading


def read_nds(path: Path | str) -> LandmarkMap:
    """Read an NDS-like map (the SQLite file is opened read-only).

    Raises:
        FormatError: not an SQLite database, not an lbl NDS-like map (no or a foreign ``meta``
            table), an unsupported format version, or damaged tile data (tile and landmark
            named).
    """
    p = Path(path)
    check_readable(p)
    where = str(p)
    uri = p.resolve().as_uri() + "?mode=ro"
    try:
        con = sqlite3.connect(uri, uri=True)
    except sqlite3.Error as exc:
        raise FormatError(f"cannot open as SQLite: {exc}", where=where) from None
    with contextlib.closing(con):
        meta = _read_meta(con, where)
        level, subtypes, sensors, metadata, counts = _parse_meta(meta, where)
        builder = MapBuilder()
        try:
            rows = con.execute(
                "SELECT tile_id, level, CAST(blob AS BLOB) FROM tiles ORDER BY tile_id"
            ).fetchall()
        except sqlite3.Error as exc:
            raise FormatError(f"cannot read the tiles table: {exc}", where=where) from None
        for tid, lvl, blob in rows:
            tile_where = f"{where}: tile {tid}"
            if lvl != level or not isinstance(blob, bytes) or not isinstance(tid, int):
                raise FormatError(f"tile of level {lvl!r}, expected {level}", where=tile_where)
            _decode_tile(
                blob,
                tid,
                level,
                subtypes=subtypes,
                sensors=sensors,
                builder=builder,
                where=tile_where,
            )
        evidence = _read_evidence(con, where)
    lmap = builder.build(metadata, where=where)
    if lmap.counts() != counts:
        raise FormatError(
            f"holds {lmap.counts()} landmarks but its meta table says {counts} (tiles missing?)",
            where=where,
        )
    tables = {k: t.take(np.argsort(t.ids, kind="stable")) for k, t in lmap.tables.items()}
    return LandmarkMap(tables=_with_evidence(tables, evidence), metadata=lmap.metadata)


def _evidence_rows(lmap: LandmarkMap, where: str) -> list[tuple[Any, ...]]:
    """The rows of the ``evidence`` table: every landmark of the kinds whose table carries all
    of :data:`EVIDENCE_COLUMNS` (none if a kind's ids are not unique: keyed by id)."""
    rows: list[tuple[Any, ...]] = []
    for kind, t in lmap.tables.items():
        if not len(t) or not set(EVIDENCE_COLUMNS) <= set(t.extra):
            continue
        if np.unique(t.ids).size != len(t):
            log.warning("%s: %s ids are not unique: its evidence is not kept", where, kind.value)
            continue
        cols = [np.asarray(t.extra[c]) for c in EVIDENCE_COLUMNS]
        for i in range(len(t)):
            ints = [int(cols[j][i]) for j in range(4)]
            belief = float(cols[4][i])
            rows.append((KIND_CODES[kind], int(t.ids[i]), *ints, belief))
    return rows


def _read_evidence(con: sqlite3.Connection, where: str) -> dict[tuple[int, int], tuple[Any, ...]]:
    """The ``evidence`` table, where the file has one: (kind code, id) → its five values."""
    try:
        found = con.execute(
            "SELECT name FROM sqlite_master WHERE type = 'table' AND name = 'evidence'"
        ).fetchone()
        rows = con.execute("SELECT * FROM evidence").fetchall() if found else []
    except sqlite3.Error as exc:
        raise FormatError(f"cannot read the evidence table: {exc}", where=where) from None
    by_key: dict[tuple[int, int], tuple[Any, ...]] = {}
    for r in rows:
        if len(r) != 7 or not all(isinstance(v, int) for v in r[:6]):
            raise FormatError(f"evidence row {r!r} is not 6 integers and a number", where=where)
        if not isinstance(r[6], (int, float)):
            raise FormatError(f"evidence row {r!r}: pass_belief is not a number", where=where)
        by_key[(r[0], r[1])] = r[2:]
    return by_key


def _with_evidence(
    tables: dict[Kind, LandmarkTable], by_key: dict[tuple[int, int], tuple[Any, ...]]
) -> dict[Kind, LandmarkTable]:
    """``tables`` with the evidence columns of the rows ``by_key`` names (none: unchanged)."""
    out = dict(tables)
    for kind, t in tables.items():
        code = KIND_CODES[kind]
        got = [by_key.get((code, int(i))) for i in t.ids]
        if not len(t) or all(g is None for g in got):
            continue
        fill = (-1, -1, 0, 0, math.nan)
        vals = [g if g is not None else fill for g in got]
        extra = dict(t.extra)
        for j, name in enumerate(EVIDENCE_COLUMNS):
            dtype = np.float64 if name == "pass_belief" else np.int64
            extra[name] = np.array([v[j] for v in vals], dtype=dtype)
        out[kind] = dataclasses.replace(t, extra=extra)
    return out


def _read_meta(con: sqlite3.Connection, where: str) -> dict[str, Any]:
    try:
        return dict(con.execute("SELECT key, value FROM meta").fetchall())
    except sqlite3.DatabaseError as exc:
        text = str(exc)
        if "no such table" in text or "no such column" in text:
            raise FormatError(
                "not an lbl NDS-like map: no meta(key, value) table", where=where
            ) from None
        if "not a database" in text:
            raise FormatError(
                "not an SQLite database (so not an NDS-like map)", where=where
            ) from None
        raise FormatError(f"cannot read the SQLite database: {text}", where=where) from None


def _parse_meta(
    meta: dict[str, Any], where: str
) -> tuple[int, list[str], list[str], dict[str, Any], dict[str, int]]:
    if meta.get("format") != FORMAT_NAME:
        raise FormatError(
            f"not an lbl NDS-like map: meta format is {meta.get('format')!r}, "
            f"expected {FORMAT_NAME!r}",
            where=where,
        )
    version = str(meta.get("format_version"))
    if version != str(FORMAT_VERSION):
        raise FormatError(
            f"unsupported NDS-like format version {version} (this lbl reads {FORMAT_VERSION})",
            where=where,
        )

    def load(key: str) -> Any:
        try:
            return json_loads(meta[key])
        except (KeyError, TypeError, json.JSONDecodeError):
            raise FormatError(f"meta table: {key!r} missing or not JSON", where=where) from None

    try:
        level = int(meta.get("level", ""))
    except ValueError:
        raise FormatError(f"meta table: bad level {meta.get('level')!r}", where=where) from None
    if not 1 <= level <= 15:
        raise FormatError(f"meta table: tile level {level} outside 1…15", where=where)
    subtypes, sensors, metadata, counts = (
        load("subtypes"),
        load("sensors"),
        load("metadata"),
        load("counts"),
    )
    if not (
        _str_list(subtypes)
        and _str_list(sensors)
        and isinstance(metadata, dict)
        and isinstance(counts, dict)
    ):
        raise FormatError(
            "meta table: subtypes, sensors, metadata or counts malformed", where=where
        )
    return level, subtypes, sensors, metadata, counts


def _str_list(value: Any) -> bool:
    return isinstance(value, list) and all(isinstance(v, str) for v in value)


def _lookup(table: Sequence[str], index: int, what: str, where: str) -> str:
    if index >= len(table):
        raise FormatError(f"{what} code {index} not in the meta table", where=where)
    return table[index]


def _decode_tile(
    blob: bytes,
    tid: int,
    level: int,
    *,
    subtypes: Sequence[str],
    sensors: Sequence[str],
    builder: MapBuilder,
    where: str,
) -> None:
    cur = Cursor(blob, where)
    n = cur.uvarint()
    corner = tile_corner(tid, level)
    prev = [0, 0]  # id, timestamp
    for k in range(n):
        cur.where = f"{where}, landmark {k}"
        _decode_landmark(cur, corner, prev, subtypes=subtypes, sensors=sensors, builder=builder)
    if not cur.at_end():
        raise FormatError(f"{len(blob) - cur.pos} bytes after the last landmark", where=where)


def _decode_landmark(
    cur: Cursor,
    corner: tuple[int, int],
    prev: list[int],
    *,
    subtypes: Sequence[str],
    sensors: Sequence[str],
    builder: MapBuilder,
) -> None:
    where = cur.where
    flags = cur.uvarint()
    if flags & ~_KNOWN_FLAGS or (flags & 3) not in _KINDS:
        raise FormatError(f"bad landmark flags {flags:#x}", where=where)
    kind = _KINDS[flags & 3]
    subtype = _lookup(subtypes, cur.uvarint(), "subtype", where)
    prev[0] += cur.svarint()
    prev[1] += cur.svarint()
    belief = math.nan if flags & F_NO_BELIEF else cur.svarint() / BELIEF_SCALE
    n = {Kind.PO: 1, Kind.DL: 2}.get(kind) or cur.uvarint()
    if n < 2 and kind is Kind.PL:
        raise FormatError(f"a PL landmark with {n} points", where=where)
    if n > cur.remaining() // 2:  # every vertex takes two varints of a byte at least
        raise FormatError(
            f"a {kind.value} landmark claims {n} points, more than the tile holds", where=where
        )
    units = np.empty((n, 2), dtype=np.int64)
    x, y = corner
    for v in range(n):
        x += cur.svarint()
        y += cur.svarint()
        units[v] = (x, y)
    sensor = _lookup(sensors, cur.uvarint(), "sensor", where) if flags & F_SENSOR else ""
    attrs = {
        name: (cur.svarint() / ATTR_SCALE if flags & flag else math.nan)
        for name, flag in _ATTR_FLAGS
    }
    cov = _decode_cov(cur, n) if flags & F_COV else None
    builder.add(
        kind,
        nds_to_degrees(units),
        where=where,
        subtype=subtype,
        cov=cov,
        id=prev[0],
        timestamp_ns=prev[1],
        sensor=sensor,
        belief=belief,
        length=attrs["length"],
        width=attrs["width"],
        diameter=attrs["diameter"],
        height=attrs["height"],
    )


def _decode_cov(cur: Cursor, n: int) -> NDArray[np.float64]:
    cov = np.full((n, 2, 2), np.nan)
    for v in range(n):
        sx_code = cur.uvarint()
        if sx_code == 0:
            continue
        sx, sy = (sx_code - 1) / SIGMA_SCALE, cur.uvarint() / SIGMA_SCALE
        xy = cur.svarint() / RHO_SCALE * sx * sy
        cov[v] = ((sx * sx, xy), (xy, sy * sy))
    return cov
