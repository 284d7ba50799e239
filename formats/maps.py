"""Reading and writing landmark maps in every format lbl knows (spec §13).

In memory a map is a :class:`lbl.landmarks.LandmarkMap` in the ENU frame of its origin
(``metadata.lon0_deg/lat0_deg``); in files it is WGS84. This module chooses the format by
extension, converts between the two at this edge and holds what the format modules share:
metadata stamping and (de)serialisation, and :class:`MapBuilder`, which collects landmarks read
in WGS84 and turns them into ENU tables.

Formats (extension → module): ``.gml`` GML 2.0 (:mod:`formats.gml`), ``.nds`` NDS-like SQLite
(:mod:`formats.nds`), ``.csv`` / ``.geojson`` / ``.gpkg`` (:mod:`formats.gis`) and ``.osm``
Lanelet2 (read only, :mod:`formats.lanelet2`). The format modules are imported lazily so that
reading a GML map never pays for importing geopandas.
"""

from __future__ import annotations

import datetime as dt
import logging
import math
import os
import re
import sys
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

import lbl
from formats.io import refuse_special
from lbl.errors import FormatError, LblError, MapError, UnknownFormatError
from lbl.frames import LocalFrame
from lbl.landmarks import Kind, LandmarkMap, LandmarkTable, Level, MapMetadata, polyline_length

FloatArray = NDArray[np.float64]

log = logging.getLogger("lbl")

#: File extension → format name. ``.osm`` (Lanelet2) can only be read.
MAP_SUFFIXES: Mapping[str, str] = {
    ".gml": "gml",
    ".nds": "nds",
    ".csv": "csv",
    ".gpkg": "gpkg",
    ".geojson": "geojson",
    ".osm": "osm",
}
#: Formats :func:`write_map` can write.
WRITE_FORMATS: tuple[str, ...] = ("gml", "nds", "csv", "gpkg", "geojson")
#: Formats :func:`read_map` can read.
READ_FORMATS: tuple[str, ...] = (*WRITE_FORMATS, "osm")
#: Text formats, which can also go to standard output (path ``-``).
TEXT_FORMATS: tuple[str, ...] = ("gml", "geojson", "csv")

#: Decimal places of WGS84 degrees in the text formats: 1e-9° ≤ 0.11 mm on the ground.
COORD_DECIMALS = 9

STDOUT = "-"


# --------------------------------------------------------------------------------------------
# Dispatch


def map_format(path: Path | str, fmt: str | None = None, *, writing: bool = False) -> str:
    """The format of a map file: ``fmt`` if given, else from the extension.

    Args:
        path: the file (``-`` for standard output needs ``fmt``).
        fmt: an explicit format name (``gml``, ``nds``, ``csv``, ``gpkg``, ``geojson``, ``osm``).
        writing: check against the writable formats instead of the readable ones.

    Raises:
        FormatError: unknown format or extension (the message lists the known ones), or a
            binary format for standard output.

    >>> map_format("out/map.GeoJSON")
    'geojson'
    >>> map_format("-", "gml", writing=True)
    'gml'
    """
    known = WRITE_FORMATS if writing else READ_FORMATS
    if not writing and str(path) == STDOUT:
        raise UnknownFormatError(
            "maps cannot be read from standard input", where=STDOUT, hint="give a file name"
        )
    if fmt is not None:
        name = fmt.strip().lower().lstrip(".")
        if name not in known:
            raise UnknownFormatError(
                f"unknown map format {fmt!r}", where=str(path), hint=f"known: {', '.join(known)}"
            )
        if writing and str(path) == STDOUT and name not in TEXT_FORMATS:
            raise UnknownFormatError(
                f"{name} is a binary format and cannot go to standard output",
                where=STDOUT,
                hint=f"use one of {', '.join(TEXT_FORMATS)} or a file name",
            )
        return name
    if str(path) == STDOUT:
        raise UnknownFormatError(
            "standard output needs an explicit format",
            where=STDOUT,
            hint=f"give one of {', '.join(TEXT_FORMATS)}",
        )
    suffix = Path(path).suffix.lower()
    name = MAP_SUFFIXES.get(suffix, "")
    if name not in known:
        suffixes = [s for s, f in MAP_SUFFIXES.items() if f in known]
        what = "cannot write" if writing and name else "unknown map file extension"
        raise UnknownFormatError(
            f"{what} {suffix or '(none)'!r}", where=str(path), hint=f"use {' '.join(suffixes)}"
        )
    return name


def read_map(path: Path | str, *, fmt: str | None = None) -> LandmarkMap:
    """Read a landmark map, choosing the format by extension (or ``fmt``).

    Args:
        path: the map file.
        fmt: force a format instead of the extension's.

    Returns:
        The map, in the ENU frame of its origin (read from the file, or the centre of the data
        for files that carry no origin).

    Raises:
        FormatError: unknown extension, unreadable or malformed file (one line, with the place).
    """
    name = map_format(path, fmt)
    p = Path(path)
    check_readable(p)
    if name == "gml":
        from formats import gml

        return gml.read_gml(p)
    if name == "nds":
        from formats import nds

        return nds.read_nds(p)
    if name == "osm":
        from formats import lanelet2

        return lanelet2.read_lanelet2(p)
    from formats.gis import read_csv, read_geojson, read_gpkg

    readers = {"csv": read_csv, "geojson": read_geojson, "gpkg": read_gpkg}
    return readers[name](p)


def write_map(lmap: LandmarkMap, path: Path | str, *, fmt: str | None = None) -> None:
    """Write a landmark map atomically, choosing the format by extension (or ``fmt``).

    The metadata is stamped (lbl version, creation time) by every writer. ``path = "-"`` writes
    a text format (``gml``, ``geojson``, ``csv``; ``fmt`` required) to standard output.

    Raises:
        FormatError: unknown or read-only format, binary format to standard output, unwritable
            place, or a map the format cannot hold.
    """
    name = map_format(path, fmt, writing=True)
    if str(path) == STDOUT:
        if name == "csv":
            log.warning("CSV on standard output carries no map metadata (origin, source, …)")
        data = dumps_map(lmap, name)
        out = sys.stdout.buffer
        out.write(data)
        out.flush()
        return
    p = Path(path)
    if name == "gml":
        from formats import gml

        gml.write_gml(lmap, p)
    elif name == "nds":
        from formats import nds

        nds.write_nds(lmap, p)
    else:
        from formats.gis import write_csv, write_geojson, write_gpkg

        writers = {"csv": write_csv, "geojson": write_geojson, "gpkg": write_gpkg}
        writers[name](lmap, p)


def dumps_map(lmap: LandmarkMap, fmt: str) -> bytes:
    """A map as the bytes of a text format (``gml``, ``geojson`` or ``csv``), metadata stamped."""
    if fmt == "gml":
        from formats import gml

        return gml.dumps_gml(lmap)
    from formats.gis import dumps_csv, dumps_geojson

    if fmt == "geojson":
        return dumps_geojson(lmap).encode("utf-8")
    if fmt == "csv":
        return dumps_csv(lmap).encode("utf-8")
    raise FormatError(f"{fmt!r} is not a text map format", hint=", ".join(TEXT_FORMATS))


def check_readable(path: Path) -> None:
    """Raise a one-line :class:`FormatError` unless ``path`` is an existing readable file."""
    if not path.exists():
        raise FormatError("no such file", where=str(path))
    refuse_special(path, "a map file")
    if not os.access(path, os.R_OK):
        raise FormatError("file is not readable", where=str(path))


# --------------------------------------------------------------------------------------------
# Metadata


#: A creation stamp kept as it is: ISO-8601 UTC with seconds and ``Z``.
_ISO_UTC = re.compile(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ")
#: The range of the int64 columns ids and stamps are stored in.
_INT64_MIN, _INT64_MAX = -(2**63), 2**63 - 1


def utc_now_iso() -> str:
    """The current UTC time as ISO-8601 with seconds and a ``Z``, e.g. ``2025-01-31T12:00:00Z``."""
    now = dt.datetime.now(dt.UTC).replace(microsecond=0)
    return now.isoformat().replace("+00:00", "Z")


def creation_stamp(metadata: MapMetadata) -> str:
    """The creation time a writer stores: ``SOURCE_DATE_EPOCH`` if set (the reproducible-builds
    convention), else the map's own if it is one (``lbl map`` sets the drive's last stamp),
    else now — so that equal inputs give byte-identical files.

    Raises:
        FormatError: ``SOURCE_DATE_EPOCH`` is not a whole number of seconds.
    """
    epoch = os.environ.get("SOURCE_DATE_EPOCH", "").strip()
    if epoch:
        try:
            when = dt.datetime.fromtimestamp(int(epoch), dt.UTC)
        except (ValueError, OverflowError, OSError):
            raise FormatError(
                f"SOURCE_DATE_EPOCH = {epoch!r} is not a time in seconds since 1970"
            ) from None
        return when.isoformat().replace("+00:00", "Z")
    own = metadata.created_utc
    return own if _ISO_UTC.fullmatch(own) else utc_now_iso()


def stamp_metadata(metadata: MapMetadata) -> MapMetadata:
    """The metadata a writer stores: this lbl's version and :func:`creation_stamp`."""
    return replace(metadata, lbl_version=lbl.__version__, created_utc=creation_stamp(metadata))


def metadata_to_dict(metadata: MapMetadata) -> dict[str, Any]:
    """The metadata as a JSON-ready dict (the field names of :class:`MapMetadata`; a
    registration σ of 0 — a map placed by a reference — is left out, so such files stay as
    they were)."""
    out = asdict(metadata)
    if not out["registration_sigma_m"]:
        del out["registration_sigma_m"]
    return out


_STR_FIELDS = ("source", "created_utc", "lbl_version", "config_hash", "notes")


def metadata_from_dict(
    data: Mapping[str, Any], *, where: str, default_origin: tuple[float, float] | None = None
) -> MapMetadata:
    """Metadata from a dict as written by :func:`metadata_to_dict`; unknown keys are ignored.

    Args:
        data: the stored values.
        where: the file (and place in it) for error messages.
        default_origin: (lon, lat) degrees used when ``data`` holds no origin.

    Raises:
        FormatError: a value of the wrong type, an origin out of range or missing without a
            default.
    """
    lon, lat = data.get("lon0_deg"), data.get("lat0_deg")
    if lon is None or lat is None:
        if default_origin is None:
            raise FormatError("map metadata has no origin (lon0_deg, lat0_deg)", where=where)
        lon, lat = default_origin
    origin = [_meta_float(lon, "lon0_deg", where), _meta_float(lat, "lat0_deg", where)]
    if not (-180.0 <= origin[0] <= 180.0 and -90.0 <= origin[1] <= 90.0):
        raise FormatError(f"map origin lon={origin[0]}, lat={origin[1]} out of range", where=where)
    texts: dict[str, str] = {}
    for name in _STR_FIELDS:
        value = data.get(name, "")
        if value is None:
            value = ""
        if not isinstance(value, str):
            raise FormatError(f"map metadata {name} must be text, not {value!r}", where=where)
        texts[name] = value
    seed = data.get("seed")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int)):
        raise FormatError(f"map metadata seed must be an integer, not {seed!r}", where=where)
    reg = data.get("registration_sigma_m")
    reg_m = 0.0 if reg is None else _meta_float(reg, "registration_sigma_m", where)
    try:
        return MapMetadata(
            lon0_deg=origin[0], lat0_deg=origin[1], seed=seed, registration_sigma_m=reg_m, **texts
        )
    except MapError as exc:  # the record's own check (the registration σ's range)
        raise FormatError(exc.message, where=where) from None


def _meta_float(value: Any, name: str, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise FormatError(f"map metadata {name} must be a number, not {value!r}", where=where)
    if not math.isfinite(value):
        raise FormatError(f"map metadata {name} is not finite", where=where)
    return float(value)


def frame_of(lmap: LandmarkMap) -> LocalFrame:
    """The ENU frame of a map's origin."""
    return LocalFrame(lmap.metadata.lon0_deg, lmap.metadata.lat0_deg)


def table_lonlat(table: LandmarkTable, frame: LocalFrame) -> FloatArray:
    """(P, 2) WGS84 lon, lat degrees of every vertex of a table in the ENU ``frame``."""
    return frame.to_wgs84(table.xy) if len(table) else np.zeros((0, 2))


# --------------------------------------------------------------------------------------------
# Building maps from WGS84 records


@dataclass
class _Rows:
    lonlat: list[FloatArray] = field(default_factory=list)
    cov: list[FloatArray] = field(default_factory=list)
    ids: list[int] = field(default_factory=list)
    subtype: list[str] = field(default_factory=list)
    timestamp_ns: list[int] = field(default_factory=list)
    sensor: list[str] = field(default_factory=list)
    belief: list[float] = field(default_factory=list)
    length: list[float] = field(default_factory=list)
    width: list[float] = field(default_factory=list)
    diameter: list[float] = field(default_factory=list)
    height: list[float] = field(default_factory=list)
    extra: dict[str, list[object]] = field(default_factory=dict)


def _check_attributes(
    where: str, *, id: int, timestamp_ns: int, sizes: Mapping[str, float]
) -> None:
    """A landmark's id and stamp within int64, its sizes ≥ 0 (NaN: unknown), or one line."""
    for field_name, number in (("id", id), ("timestamp_ns", timestamp_ns)):
        if not _INT64_MIN <= int(number) <= _INT64_MAX:
            raise FormatError(f"{field_name} {number} beyond the 64-bit range", where=where)
    for field_name, size in sizes.items():
        if float(size) < 0 or math.isinf(float(size)):
            raise FormatError(f"{field_name} {float(size)!r} is not a size", where=where)


class MapBuilder:
    """Collects landmarks read in WGS84 and builds a :class:`LandmarkMap` in ENU.

    The readers of every format add one landmark at a time (in file order), then call
    :meth:`build` with the metadata they found; without an origin the map is placed at the
    centre of the bounding box of its vertices.
    """

    def __init__(self) -> None:
        self._rows = {k: _Rows() for k in Kind}

    def __len__(self) -> int:
        return sum(len(r.ids) for r in self._rows.values())

    def add(
        self,
        kind: Kind,
        lonlat_wgs84: ArrayLike,
        *,
        where: str,
        subtype: str,
        cov: ArrayLike | None = None,
        id: int = -1,
        timestamp_ns: int = 0,
        sensor: str = "",
        belief: float = math.nan,
        length: float = math.nan,
        width: float = math.nan,
        diameter: float = math.nan,
        height: float = math.nan,
        extra: Mapping[str, object] | None = None,
    ) -> None:
        """Add one landmark.

        Args:
            kind: its kind.
            lonlat_wgs84: (n, 2) vertices, degrees.
            where: file and record, for error messages.
            subtype: its subtype.
            cov: (n, 2, 2) or (4n,) per-vertex covariances, ENU m²; None = unknown (NaN).
            id, timestamp_ns, sensor, belief, length, width, diameter, height: the attributes.
            extra: further properties to keep (values of any type).

        Raises:
            FormatError: the wrong number of vertices for the kind, non-finite or out-of-range
                coordinates, a covariance that does not match the vertices, a negative or
                infinite length, width, diameter or height (NaN: unknown).
        """
        _check_attributes(
            where, id=id, timestamp_ns=timestamp_ns,
            sizes={"length": length, "width": width, "diameter": diameter, "height": height},
        )  # fmt: skip
        ll = np.asarray(lonlat_wgs84, dtype=np.float64).reshape(-1, 2)
        n = ll.shape[0]
        hi = kind.max_points
        if n < kind.min_points or (hi is not None and n > hi):
            raise FormatError(f"a {kind.value} landmark cannot have {n} points", where=where)
        if not np.all(np.isfinite(ll)):
            raise FormatError("non-finite coordinates", where=where)
        if np.any(np.abs(ll[:, 0]) > 180.0) or np.any(np.abs(ll[:, 1]) > 90.0):
            raise FormatError("coordinates outside lon ±180°, lat ±90°", where=where)
        if cov is None:
            c = np.full((n, 2, 2), np.nan)
        else:
            c = np.asarray(cov, dtype=np.float64)
            if c.size != 4 * n:
                raise FormatError(
                    f"covariance has {c.size} values, expected 4 per point ({4 * n})", where=where
                )
            c = c.reshape(n, 2, 2)
        r = self._rows[kind]
        count = len(r.ids)
        for name, value in (extra or {}).items():
            r.extra.setdefault(name, [None] * count).append(value)
        for column in r.extra.values():
            if len(column) == count:
                column.append(None)
        r.lonlat.append(ll)
        r.cov.append(c)
        r.ids.append(int(id))
        r.subtype.append(subtype)
        r.timestamp_ns.append(int(timestamp_ns))
        r.sensor.append(sensor)
        r.belief.append(float(belief))
        r.length.append(float(length))
        r.width.append(float(width))
        r.diameter.append(float(diameter))
        r.height.append(float(height))

    def lonlat(self) -> FloatArray:
        """(P, 2) every vertex added so far, degrees."""
        parts = [a for r in self._rows.values() for a in r.lonlat]
        return np.concatenate(parts) if parts else np.zeros((0, 2))

    def default_origin(self) -> tuple[float, float]:
        """The centre of the bounding box of the vertices, or (0, 0) for no vertices."""
        ll = self.lonlat()
        if ll.shape[0] == 0:
            return (0.0, 0.0)
        f = LocalFrame.around(ll)
        return (f.lon0_deg, f.lat0_deg)

    def build(self, metadata: Mapping[str, Any] | None, *, where: str) -> LandmarkMap:
        """The map in the ENU frame of the origin in ``metadata`` (or of the data's centre).

        DL and PL without a length get the length of their geometry, as
        :class:`~lbl.landmarks.Landmark` does.
        """
        md = metadata_from_dict(metadata or {}, where=where, default_origin=self.default_origin())
        frame = LocalFrame(md.lon0_deg, md.lat0_deg)
        try:
            tables = {k: self._table(k, r, frame) for k, r in self._rows.items()}
        except LblError as exc:
            raise FormatError(exc.message, where=where) from None
        return LandmarkMap(tables=tables, metadata=md)

    @staticmethod
    def _table(kind: Kind, r: _Rows, frame: LocalFrame) -> LandmarkTable:
        n = len(r.ids)
        counts = np.array([a.shape[0] for a in r.lonlat], dtype=np.int64)
        offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        xy = frame.to_enu(np.concatenate(r.lonlat)) if n else np.zeros((0, 2))
        cov = np.concatenate(r.cov) if n else np.zeros((0, 2, 2))
        length = np.array(r.length, dtype=np.float64).reshape(n)
        if kind is not Kind.PO:
            for i in np.flatnonzero(np.isnan(length)):
                length[i] = polyline_length(xy[offsets[i] : offsets[i + 1]])
        extra = {name: _object_array(values) for name, values in r.extra.items()}
        return LandmarkTable(
            kind=kind,
            xy=np.asarray(xy, dtype=np.float64),
            cov=np.asarray(cov, dtype=np.float64),
            offsets=offsets,
            ids=np.array(r.ids, dtype=np.int64).reshape(n),
            subtype=np.array(r.subtype, dtype=np.str_).reshape(n),
            timestamp_ns=np.array(r.timestamp_ns, dtype=np.int64).reshape(n),
            sensor=np.array(r.sensor, dtype=np.str_).reshape(n),
            belief=np.array(r.belief, dtype=np.float64).reshape(n),
            length=length,
            width=np.array(r.width, dtype=np.float64).reshape(n),
            diameter=np.array(r.diameter, dtype=np.float64).reshape(n),
            height=np.array(r.height, dtype=np.float64).reshape(n),
            level=Level.MAP,
            extra=extra,
        )


def _object_array(values: list[object]) -> NDArray[np.object_]:
    out = np.empty(len(values), dtype=object)
    out[:] = values
    return out


# --------------------------------------------------------------------------------------------
# Summary (``lbl info``)


def map_info(path: Path | str, *, fmt: str | None = None) -> dict[str, Any]:
    """What ``lbl info`` shows for a map file: counts, extent, lengths, sizes.

    Definitions: *marking length* = total polyline length of all DL and PL geometries (metres,
    in the map's ENU frame); *bytes per km* = file size / marking length in km; *bytes per
    landmark* = file size / number of landmarks. Extent in metres is the ENU bounding box of all
    vertices around the map origin.

    Args:
        path: the map file.
        fmt: force a format instead of the extension's.

    Returns:
        A JSON-ready dict.
    """
    p = Path(path)
    name = map_format(p, fmt)
    lmap = read_map(p, fmt=name)
    size = p.stat().st_size
    by_kind: dict[str, dict[str, Any]] = {}
    by_sensor: dict[str, int] = {}
    marking_m = 0.0
    for kind, table in lmap.tables.items():
        subtypes, counts = np.unique(table.subtype, return_counts=True)
        length_m = _geometry_length(table)
        by_kind[kind.value] = {
            "count": len(table),
            "subtypes": {str(s): int(c) for s, c in zip(subtypes, counts, strict=True)},
            "length_m": round(length_m, 3),
        }
        if kind is not Kind.PO:
            marking_m += length_m
        for s in table.sensor[table.sensor != ""]:
            key = "+".join(sorted(set(str(s).split("+"))))  # a fused union, in any order
            by_sensor[key] = by_sensor.get(key, 0) + 1
    n = len(lmap)
    info: dict[str, Any] = {
        "file": str(p),
        "format": name,
        "file_size_bytes": size,
        "landmarks": n,
        "by_kind": by_kind,
        "by_sensor": dict(sorted(by_sensor.items())),
        "marking_length_m": round(marking_m, 3),
        "bytes_per_km": round(size / (marking_m / 1000.0), 1) if marking_m > 0 else None,
        "bytes_per_landmark": round(size / n, 1) if n else None,
        "metadata": metadata_to_dict(lmap.metadata),
    }
    info.update(_extent(lmap))
    return info


def _geometry_length(table: LandmarkTable) -> float:
    if len(table) == 0 or table.kind is Kind.PO:
        return 0.0
    seg = np.hypot(*np.diff(table.xy, axis=0).T)
    inner = np.ones(seg.shape[0], dtype=bool)
    inner[table.offsets[1:-1] - 1] = False  # segments that jump from one landmark to the next
    return float(seg[inner].sum())


def _extent(lmap: LandmarkMap) -> dict[str, Any]:
    xy = lmap.all_xy()
    if xy.shape[0] == 0:
        return {"extent_wgs84": None, "extent_enu_m": None}
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    ll = frame_of(lmap).to_wgs84(xy)
    llo, lhi = ll.min(axis=0), ll.max(axis=0)
    return {
        "extent_wgs84": {
            "lon_min": round(float(llo[0]), COORD_DECIMALS),
            "lat_min": round(float(llo[1]), COORD_DECIMALS),
            "lon_max": round(float(lhi[0]), COORD_DECIMALS),
            "lat_max": round(float(lhi[1]), COORD_DECIMALS),
        },
        "extent_enu_m": {
            "x_min": round(float(lo[0]), 3),
            "y_min": round(float(lo[1]), 3),
            "x_max": round(float(hi[0]), 3),
            "y_max": round(float(hi[1]), 3),
            "width": round(float(hi[0] - lo[0]), 3),
            "height": round(float(hi[1] - lo[1]), 3),
        },
    }
