"""Landmark maps for GIS tools: GeoJSON, CSV with WKT, GeoPackage (spec §13, §13.1).

All three hold one record per landmark with the §13.1 properties — ``kind`` (PO|DL|PL) and
``subtype`` (required), ``id``, ``belief``, ``timestamp_ns``, ``length``, ``width``, ``diameter``,
``height`` and ``cov`` (space-separated, 4 values per point, row-major, ENU m²) — and a WGS84
(EPSG:4326, lon/lat) ``Point`` (PO) or ``LineString`` (DL, PL). An unknown value is left out
(GeoJSON) or empty/NULL (CSV, GeoPackage); NaN inside ``cov`` is written ``NaN``. ``sensor`` is
written where known; other properties read from a file are kept in ``LandmarkTable.extra`` and
written back.

Metadata: GeoJSON carries it in a top-level ``lbl_metadata`` member; a GeoPackage in the
non-spatial table ``lbl_metadata(key, value)``; a CSV in the sidecar ``NAME.csv.meta.json``
(``{"lbl_metadata": {...}}``), so the CSV itself stays plain for every tool. A file without
metadata (written by another tool) is placed at the centre of its data.

GeoJSON and CSV are written and read with the standard json module and pandas (exact control
of the §13.1 contract, 64-bit ids and timestamps, 9-decimal coordinates ≤ 0.11 mm); the
GeoPackage goes through geopandas/pyogrio (GDAL).
"""

from __future__ import annotations

import itertools
import json
import logging
import math
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import shapely
from numpy.typing import NDArray

from formats.io import (
    atomic_path,
    csv_problem,
    json_loads,
    refuse_cut_csv,
    sidecar_is_stale,
    sidecar_path,
    write_csv_with_sidecar,
)
from formats.maps import (
    COORD_DECIMALS,
    MapBuilder,
    check_readable,
    frame_of,
    metadata_to_dict,
    stamp_metadata,
    table_lonlat,
)
from lbl.errors import FormatError, LblError
from lbl.landmarks import Kind, LandmarkMap, LandmarkTable, MapMetadata

log = logging.getLogger("lbl")

#: The §13.1 properties, in the order lbl writes them.
PROPERTIES = (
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
_FLOATS = ("belief", "length", "width", "diameter", "height")
_KNOWN = frozenset((*PROPERTIES, "sensor"))
_GEOMETRY = {Kind.PO: "Point", Kind.DL: "LineString", Kind.PL: "LineString"}
#: Names of the WKT column a CSV reader accepts (case-insensitive).
WKT_COLUMNS = ("wkt", "geometry", "geom")
METADATA_LAYER = "lbl_metadata"
_CRS84 = frozenset(
    {"urn:ogc:def:crs:OGC:1.3:CRS84", "urn:ogc:def:crs:OGC::CRS84", "EPSG:4326", "CRS84"}
)


# --------------------------------------------------------------------------------------------
# Values


def cov_text(cov: NDArray[np.float64]) -> str | None:
    """The ``cov`` property of one landmark: 4 values per point, or None when all unknown.

    >>> cov_text(np.array([[[0.01, 0.0], [0.0, float("nan")]]]))
    '0.01 0.0 0.0 NaN'
    """
    if np.all(np.isnan(cov)):
        return None
    return " ".join("NaN" if math.isnan(v) else repr(float(v)) for v in cov.reshape(-1))


def _missing(value: Any) -> bool:
    if value is None or value is pd.NA:
        return True
    if isinstance(value, float):
        return math.isnan(value)
    return isinstance(value, str) and value.strip() == ""


def _as_float(value: Any, name: str, where: str) -> float:
    if _missing(value):
        return math.nan
    if isinstance(value, bool):
        raise FormatError(f"property {name!r} must be a number, not {value!r}", where=where)
    try:
        return float(value)
    except (TypeError, ValueError):
        raise FormatError(
            f"property {name!r} must be a number, not {value!r}", where=where
        ) from None


def _as_int(value: Any, name: str, where: str, default: int) -> int:
    if _missing(value):
        return default
    if isinstance(value, bool):
        raise FormatError(f"property {name!r} must be an integer, not {value!r}", where=where)
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating) and float(value).is_integer():
        return int(value)
    if isinstance(value, str):
        try:
            return int(value.strip())
        except ValueError:
            pass
    raise FormatError(f"property {name!r} must be an integer, not {value!r}", where=where)


def _parse_id(value: Any, where: str) -> tuple[int, str | None]:
    """(id, source_id): integers and integer strings are ids; other strings are kept aside."""
    if isinstance(value, str) and not _missing(value):
        try:
            return int(value.strip()), None
        except ValueError:
            return -1, value
    return _as_int(value, "id", where, -1), None


def _parse_cov(value: Any, where: str) -> NDArray[np.float64] | None:
    if _missing(value):
        return None
    try:
        if isinstance(value, str):
            return np.array([float(v) for v in value.split()], dtype=np.float64)
        return np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise FormatError(
            f"property 'cov' is not a list of numbers: {value!r}", where=where
        ) from None


def _json_value(value: Any) -> Any:
    """A value JSON can hold (numpy scalars unwrapped, NaN → None)."""
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _add_feature(
    builder: MapBuilder,
    where: str,
    props: Mapping[str, Any],
    geom_type: str | None,
    lonlat: NDArray[np.float64],
    *,
    layer_kind: Kind | None = None,
) -> None:
    """Check one record against the §13.1 contract and add it to ``builder``."""
    kind_value = props.get("kind")
    if _missing(kind_value):
        if layer_kind is None:
            raise FormatError("missing required property 'kind'", where=where)
        kind = layer_kind
    else:
        try:
            kind = Kind.parse(str(kind_value))
        except LblError as exc:
            raise FormatError(exc.message, where=where, hint=exc.hint) from None
    if layer_kind is not None and kind is not layer_kind:
        raise FormatError(f"a {kind.value} landmark in layer {layer_kind.value}", where=where)
    subtype = props.get("subtype")
    if _missing(subtype):
        raise FormatError("missing required property 'subtype'", where=where)
    if geom_type != _GEOMETRY[kind]:
        raise FormatError(
            f"a {kind.value} landmark needs a {_GEOMETRY[kind]} geometry, not {geom_type}",
            where=where,
        )
    ident, source_id = _parse_id(props.get("id"), where)
    extra = {k: v for k, v in props.items() if k not in _KNOWN and not _missing(v)}
    if source_id is not None:
        extra["source_id"] = source_id
    sensor = props.get("sensor")
    builder.add(
        kind,
        lonlat,
        where=where,
        subtype=str(subtype),
        cov=_parse_cov(props.get("cov"), where),
        id=ident,
        timestamp_ns=_as_int(props.get("timestamp_ns"), "timestamp_ns", where, 0),
        sensor="" if _missing(sensor) else str(sensor),
        extra=extra,
        **{name: _as_float(props.get(name), name, where) for name in _FLOATS},
    )


def _properties(table: LandmarkTable, i: int) -> dict[str, Any]:
    """The properties of row i in the §13.1 order; unknown values left out."""
    props: dict[str, Any] = {"kind": table.kind.value, "subtype": str(table.subtype[i])}
    if table.ids[i] >= 0:
        props["id"] = int(table.ids[i])
    if not math.isnan(table.belief[i]):
        props["belief"] = float(table.belief[i])
    props["timestamp_ns"] = int(table.timestamp_ns[i])
    for name in _FLOATS[1:]:
        value = float(getattr(table, name)[i])
        if not math.isnan(value):
            props[name] = value
    cov = cov_text(table.cov[table.offsets[i] : table.offsets[i + 1]])
    if cov is not None:
        props["cov"] = cov
    if table.sensor[i]:
        props["sensor"] = str(table.sensor[i])
    for name, values in table.extra.items():
        value = _json_value(values[i])
        if value is not None and name not in props:
            props[name] = value
    return props


def _rounded_lonlat(lmap: LandmarkMap) -> Iterator[tuple[Kind, LandmarkTable, NDArray[Any]]]:
    frame = frame_of(lmap)
    for kind, table in lmap.tables.items():
        yield kind, table, np.round(table_lonlat(table, frame), COORD_DECIMALS)


def _warn_degenerate(lmap: LandmarkMap, where: str) -> None:
    """Log the DL/PL whose vertices all coincide after rounding (invalid lines for GIS)."""
    for kind, table, lonlat in _rounded_lonlat(lmap):
        if kind is Kind.PO or not len(table):
            continue
        moves = np.any(lonlat[1:] != lonlat[:-1], axis=1).astype(np.int64)
        moves[table.offsets[1:-1] - 1] = 0  # the step from one landmark to the next
        per_landmark = np.add.reduceat(np.append(moves, 0), table.offsets[:-1])
        bad = int(np.sum(per_landmark == 0))
        if bad:
            log.warning(
                "%s: %d %s landmarks have zero length (invalid in GIS)", where, bad, kind.value
            )


def _geometries(kind: Kind, table: LandmarkTable, lonlat: NDArray[Any]) -> NDArray[Any]:
    if kind is Kind.PO:
        return np.asarray(shapely.points(lonlat))
    if not len(table):
        return np.zeros(0, dtype=object)
    index = np.repeat(np.arange(len(table)), table.counts)
    return np.asarray(shapely.linestrings(lonlat, indices=index))


# --------------------------------------------------------------------------------------------
# GeoJSON


def dumps_geojson(lmap: LandmarkMap) -> str:
    """The map as one RFC 7946 GeoJSON FeatureCollection (one feature per line), stamped."""
    md = stamp_metadata(lmap.metadata)
    lines = []
    for kind, table, lonlat in _rounded_lonlat(lmap):
        for i in range(len(table)):
            coords = lonlat[table.offsets[i] : table.offsets[i + 1]].tolist()
            geometry = {
                "type": _GEOMETRY[kind],
                "coordinates": coords[0] if kind is Kind.PO else coords,
            }
            feature = {"type": "Feature", "geometry": geometry, "properties": _properties(table, i)}
            lines.append(_dumps(feature))
    head = f'{{"type":"FeatureCollection",\n"lbl_metadata":{_dumps(metadata_to_dict(md))},\n'
    return head + '"features":[\n' + ",\n".join(lines) + "\n]}\n"


def _dumps(value: Any) -> str:
    try:
        return json.dumps(value, separators=(",", ":"), ensure_ascii=False, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise FormatError(f"a property cannot be written as JSON: {exc}", where="GeoJSON") from None


def write_geojson(lmap: LandmarkMap, path: Path | str) -> None:
    """Write a map as GeoJSON, atomically."""
    _warn_degenerate(lmap, str(path))
    text = dumps_geojson(lmap)
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def read_geojson(path: Path | str) -> LandmarkMap:
    """Read a GeoJSON map: lbl's own or any FeatureCollection that follows §13.1.

    Raises:
        FormatError: not JSON, not a FeatureCollection, a CRS other than WGS84 lon/lat, or a
            feature that breaks the contract (``features[i]`` named).
    """
    p = Path(path)
    check_readable(p)
    where = str(p)
    try:
        doc = json_loads(p.read_bytes())
    except UnicodeDecodeError:
        raise FormatError("not a GeoJSON file: not UTF-8 text", where=where) from None
    except json.JSONDecodeError as exc:
        raise FormatError(f"not valid JSON: {exc.msg}", where=f"{p}:{exc.lineno}") from None
    except OSError as exc:
        raise FormatError(f"cannot read: {exc.strerror}", where=where) from None
    features = _features(doc, where)
    builder = MapBuilder()
    for i, feature in enumerate(features):
        fwhere = f"{where}: features[{i}]"
        if not isinstance(feature, dict) or feature.get("type") != "Feature":
            raise FormatError("not a GeoJSON Feature", where=fwhere)
        geom_type, lonlat = _geojson_geometry(feature.get("geometry"), fwhere)
        props = feature.get("properties") or {}
        if not isinstance(props, dict):
            raise FormatError("properties must be an object", where=fwhere)
        _add_feature(builder, fwhere, props, geom_type, lonlat)
    metadata = doc.get("lbl_metadata")
    if metadata is not None and not isinstance(metadata, dict):
        raise FormatError("lbl_metadata must be an object", where=where)
    return builder.build(metadata, where=where)


def _features(doc: Any, where: str) -> list[Any]:
    if not isinstance(doc, dict) or doc.get("type") not in ("FeatureCollection", "Feature"):
        raise FormatError("not a GeoJSON FeatureCollection", where=where)
    crs = doc.get("crs")
    if crs is not None:
        props = crs.get("properties") if isinstance(crs, dict) else None
        name = props.get("name") if isinstance(props, dict) else None
        if not isinstance(name, str):
            raise FormatError("GeoJSON crs without a name string", where=where)
        if name not in _CRS84 and not name.endswith(("EPSG::4326", "CRS84")):
            raise FormatError(f"GeoJSON in CRS {name!r}; lbl reads WGS84 lon/lat", where=where)
    if doc["type"] == "Feature":
        return [doc]
    features = doc.get("features")
    if not isinstance(features, list):
        raise FormatError("FeatureCollection without a features array", where=where)
    return features


def _geojson_geometry(geometry: Any, where: str) -> tuple[str | None, NDArray[np.float64]]:
    if not isinstance(geometry, dict):
        raise FormatError("feature without geometry", where=where)
    gtype = geometry.get("type")
    try:
        coords = np.asarray(geometry.get("coordinates"), dtype=np.float64)
    except (TypeError, ValueError):
        raise FormatError(f"{gtype} coordinates are not numbers", where=where) from None
    if gtype == "Point" and coords.ndim == 1 and coords.shape[0] in (2, 3):
        return gtype, coords[None, :2]
    if gtype == "LineString" and coords.ndim == 2 and coords.shape[1] in (2, 3):
        return gtype, coords[:, :2]
    if gtype in ("Point", "LineString"):
        raise FormatError(f"malformed {gtype} coordinates", where=where)
    return str(gtype), np.zeros((0, 2))


# --------------------------------------------------------------------------------------------
# CSV


def _csv_frame(lmap: LandmarkMap) -> pd.DataFrame:
    parts = []
    for kind, table, lonlat in _rounded_lonlat(lmap):
        if not len(table):
            continue
        wkt = shapely.to_wkt(_geometries(kind, table, lonlat), rounding_precision=COORD_DECIMALS)
        ids = pd.array(np.where(table.ids >= 0, table.ids, 0), dtype="Int64")
        ids[table.ids < 0] = pd.NA
        cols: dict[str, Any] = {
            "id": ids,
            "kind": kind.value,
            "subtype": table.subtype.astype(object),
            "wkt": wkt,
            "belief": table.belief,
            "timestamp_ns": table.timestamp_ns,
            "length": table.length,
            "width": table.width,
            "diameter": table.diameter,
            "height": table.height,
            "cov": [cov_text(table.cov[a:b]) for a, b in itertools.pairwise(table.offsets)],
            "sensor": table.sensor.astype(object),
        }
        for name, values in table.extra.items():
            if name not in cols:
                cols[name] = [_text_value(v) for v in values]
        parts.append(pd.DataFrame(cols))
    if not parts:
        return pd.DataFrame(
            {name: [] for name in ("id", "kind", "subtype", "wkt", *PROPERTIES[3:])}
        )
    frame = pd.concat(parts, ignore_index=True)
    if not (frame["sensor"] != "").any():
        frame = frame.drop(columns="sensor")
    return frame


def _text_value(value: Any) -> Any:
    value = _json_value(value)
    if value is None or isinstance(value, str | int | float):
        return value
    return json.dumps(value, default=str)


def dumps_csv(lmap: LandmarkMap) -> str:
    """The map as CSV text (one row per landmark, geometry as WKT in lon/lat).

    The metadata does not fit into a plain CSV: :func:`write_csv` writes it to the sidecar,
    on standard output it is lost (a warning says so).
    """
    return _csv_frame(lmap).to_csv(index=False, na_rep="", lineterminator="\n")


def write_csv(lmap: LandmarkMap, path: Path | str) -> None:
    """Write a map as CSV plus its metadata sidecar ``NAME.csv.meta.json``, each atomically.

    Two files cannot be renamed into place as one: the sidecar records the sha256 of the CSV
    it belongs to (``csv_sha256``), so that a pair a kill left half old, half new is told when
    read (a warning: a CSV edited by hand is told the same way, and keeps its metadata)."""
    _warn_degenerate(lmap, str(path))
    md = stamp_metadata(lmap.metadata)
    write_csv_with_sidecar(path, dumps_csv(lmap), {"lbl_metadata": metadata_to_dict(md)})


def read_csv(path: Path | str) -> LandmarkMap:
    """Read a CSV map: required columns ``kind``, ``subtype`` and ``wkt`` (lon/lat WKT).

    Raises:
        FormatError: not CSV, a required column missing, or a row that breaks the contract
            (``file:line`` named; the header is line 1).
    """
    p = Path(path)
    check_readable(p)
    where = str(p)
    try:
        df = pd.read_csv(p, dtype=str, keep_default_na=False, na_filter=False, encoding="utf-8")
    except pd.errors.EmptyDataError:
        raise FormatError("empty file, not a CSV map", where=where) from None
    except (pd.errors.ParserError, UnicodeDecodeError, ValueError) as exc:
        text, at = csv_problem(exc, p)
        raise FormatError(f"not a readable CSV file: {text}", where=at) from None
    df.columns = [str(c).strip() for c in df.columns]
    refuse_cut_csv(p)
    lower = {c.lower(): c for c in df.columns}
    wkt_col = next((lower[n] for n in WKT_COLUMNS if n in lower), None)
    missing = [c for c in ("kind", "subtype") if c not in df.columns]
    if wkt_col is None or missing:
        need = missing + ([] if wkt_col else ["wkt"])
        raise FormatError(f"CSV map lacks column(s) {', '.join(need)}", where=f"{p}:1")
    texts = df[wkt_col].to_numpy(dtype=object)
    geoms = shapely.from_wkt(texts, on_invalid="ignore")
    bad = np.flatnonzero(pd.isna(geoms))
    if bad.size:
        raise FormatError(f"bad WKT geometry {texts[bad[0]]!r}", where=f"{p}:{bad[0] + 2}")
    coords, index = shapely.get_coordinates(geoms, return_index=True)
    starts = np.searchsorted(index, np.arange(len(df) + 1))
    extras = [c for c in df.columns if c not in _KNOWN and c != wkt_col]
    typed = {c: _infer_column(df[c].to_numpy(dtype=object)) for c in extras}
    known = [c for c in df.columns if c in _KNOWN]
    records: list[dict[str, Any]] = df[known].to_dict("records")  # type: ignore[assignment]
    builder = MapBuilder()
    for i, props in enumerate(records):
        for c in extras:
            props[c] = typed[c][i]
        lonlat = coords[starts[i] : starts[i + 1]]
        _add_feature(builder, f"{p}:{i + 2}", props, geoms[i].geom_type, lonlat)
    return builder.build(_read_sidecar(p), where=where)


def _sidecar_matches(path: Path, doc: dict[str, Any]) -> None:
    """Warn about a sidecar that records the sha256 of another CSV than ``path``'s: a CSV
    edited by hand (its metadata is still the map's, mostly), or a write a kill interrupted
    between the two renames (the metadata of the other version). Its metadata is used."""
    if sidecar_is_stale(path, doc):
        log.warning(
            "%s: the metadata sidecar was written for another version of this CSV (edited by "
            "hand, or a write that was interrupted): its metadata is used as it is",
            sidecar_path(path),
        )


def _infer_column(values: NDArray[Any]) -> list[Any]:
    """Extra CSV columns: integers if every value is one, else numbers, else text."""
    filled = [v for v in values if v != ""]
    for convert in (int, float):
        try:
            converted = [convert(v) for v in filled]
        except ValueError:
            continue
        it = iter(converted)
        return [None if v == "" else next(it) for v in values]
    return [None if v == "" else v for v in values]


def _read_sidecar(path: Path) -> dict[str, Any] | None:
    side = sidecar_path(path)
    if not side.exists():
        return None
    try:
        doc = json_loads(side.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise FormatError(f"unreadable metadata sidecar: {exc}", where=str(side)) from None
    meta = doc.get("lbl_metadata") if isinstance(doc, dict) else None
    if not isinstance(meta, dict):
        raise FormatError("metadata sidecar has no lbl_metadata object", where=str(side))
    _sidecar_matches(path, doc)
    return meta


# --------------------------------------------------------------------------------------------
# GeoPackage


_META_FLOATS = ("lon0_deg", "lat0_deg", "registration_sigma_m")


def _gpkg_frame(kind: Kind, table: LandmarkTable, lonlat: NDArray[Any]) -> Any:
    import geopandas as gpd

    ids = pd.array(np.where(table.ids >= 0, table.ids, 0), dtype="Int64")
    ids[table.ids < 0] = pd.NA
    offsets = table.offsets
    cols: dict[str, Any] = {
        "kind": pd.array([kind.value] * len(table), dtype=object),
        "subtype": table.subtype.astype(object),
        "id": ids,
        "belief": table.belief,
        "timestamp_ns": table.timestamp_ns,
        "length": table.length,
        "width": table.width,
        "diameter": table.diameter,
        "height": table.height,
        "cov": pd.array(
            [cov_text(table.cov[a:b]) for a, b in itertools.pairwise(offsets)],
            dtype=object,
        ),
        "sensor": table.sensor.astype(object),
    }
    for name, values in table.extra.items():
        if name not in cols:
            cols[name] = _gpkg_extra(values)
    return gpd.GeoDataFrame(cols, geometry=_geometries(kind, table, lonlat), crs="EPSG:4326")


def _gpkg_extra(values: NDArray[Any]) -> Any:
    cells = [_json_value(v) for v in values]
    filled = [v for v in cells if v is not None]
    if filled and all(isinstance(v, int) and not isinstance(v, bool) for v in filled):
        return pd.array(cells, dtype="Int64")
    if filled and all(isinstance(v, int | float) and not isinstance(v, bool) for v in filled):
        return np.array([math.nan if v is None else float(v) for v in cells])
    return pd.array([_text_value(v) if not isinstance(v, str) else v for v in cells], dtype=object)


def write_gpkg(lmap: LandmarkMap, path: Path | str) -> None:
    """Write a map as a GeoPackage, atomically: layers PO, DL, PL and table lbl_metadata."""
    import pyogrio

    _warn_degenerate(lmap, str(path))
    md = stamp_metadata(lmap.metadata)
    frame = frame_of(lmap)
    # GDAL stamps gpkg_contents.last_change with the clock unless told the date
    date = {"OGR_CURRENT_DATE": md.created_utc.replace("Z", ".000Z")} if md.created_utc else {}
    pyogrio.set_gdal_config_options(date)
    with atomic_path(path) as tmp:
        try:
            for kind, table in lmap.tables.items():
                gdf = _gpkg_frame(kind, table, table_lonlat(table, frame))
                pyogrio.write_dataframe(
                    gdf, tmp, layer=kind.value, driver="GPKG", geometry_type=_GEOMETRY[kind]
                )
            pyogrio.write_dataframe(_metadata_frame(md), tmp, layer=METADATA_LAYER, driver="GPKG")
        except (pyogrio.errors.DataSourceError, pyogrio.errors.DataLayerError, OSError) as exc:
            raise FormatError(f"cannot write the GeoPackage: {exc}", where=str(path)) from None
        finally:
            pyogrio.set_gdal_config_options(dict.fromkeys(date))


def _metadata_frame(md: MapMetadata) -> pd.DataFrame:
    items = metadata_to_dict(md)
    values = [
        "" if v is None else (repr(v) if isinstance(v, float) else str(v)) for v in items.values()
    ]
    return pd.DataFrame({"key": list(items), "value": values})


def read_gpkg(path: Path | str) -> LandmarkMap:
    """Read a GeoPackage map: layers named PO, DL and/or PL (reprojected to EPSG:4326 if needed).

    Raises:
        FormatError: not a GeoPackage, no PO/DL/PL layer, or a feature that breaks the contract
            (layer and feature id named).
    """
    import pyogrio

    p = Path(path)
    check_readable(p)
    where = str(p)
    try:
        layers = {str(name) for name, _ in pyogrio.list_layers(p)}
    except (pyogrio.errors.DataSourceError, OSError) as exc:
        raise FormatError(f"not a GeoPackage: {str(exc).splitlines()[0]}", where=where) from None
    kinds = [k for k in Kind if k.value in layers]
    if not kinds:
        raise FormatError("GeoPackage has no PO, DL or PL layer", where=where)
    builder = MapBuilder()
    for kind in kinds:
        _read_gpkg_layer(p, kind, builder)
    metadata = _read_gpkg_metadata(p) if METADATA_LAYER in layers else None
    return builder.build(metadata, where=where)


def _read_gpkg_layer(path: Path, kind: Kind, builder: MapBuilder) -> None:
    import pyogrio

    lwhere = f"{path}: layer {kind.value}"
    try:
        gdf = pyogrio.read_dataframe(
            path,
            layer=kind.value,
            fid_as_index=True,
            use_arrow=True,
            arrow_to_pandas_kwargs={"types_mapper": pd.ArrowDtype},
        )
    except (pyogrio.errors.DataSourceError, pyogrio.errors.DataLayerError, OSError) as exc:
        raise FormatError(f"cannot read: {str(exc).splitlines()[0]}", where=lwhere) from None
    except shapely.errors.GEOSException as exc:  # a damaged geometry blob
        raise FormatError(f"damaged geometry: {str(exc).splitlines()[0]}", where=lwhere) from None
    if gdf.crs is None:
        log.warning("%s has no CRS; taken as EPSG:4326", lwhere)
    elif gdf.crs.to_epsg() != 4326:
        gdf = gdf.to_crs(4326)
    geoms = np.asarray(gdf.geometry.values)
    coords, index = shapely.get_coordinates(geoms, return_index=True)
    starts = np.searchsorted(index, np.arange(len(gdf) + 1))
    frame = pd.DataFrame(gdf.drop(columns=gdf.geometry.name))
    records: list[dict[str, Any]] = frame.to_dict("records")  # type: ignore[assignment]
    for i, (fid, props) in enumerate(zip(gdf.index, records, strict=True)):
        geom = geoms[i]
        gtype = None if geom is None else geom.geom_type
        lonlat = coords[starts[i] : starts[i + 1]]
        _add_feature(builder, f"{lwhere}, fid {fid}", props, gtype, lonlat, layer_kind=kind)


def _read_gpkg_metadata(path: Path) -> dict[str, Any]:
    import pyogrio

    where = f"{path}: table {METADATA_LAYER}"
    try:
        df = pyogrio.read_dataframe(path, layer=METADATA_LAYER)
    except (pyogrio.errors.DataSourceError, pyogrio.errors.DataLayerError) as exc:
        raise FormatError(f"cannot read: {str(exc).splitlines()[0]}", where=where) from None
    if not {"key", "value"} <= set(df.columns):
        raise FormatError("expected columns key, value", where=where)
    out: dict[str, Any] = {}
    for key, value in zip(df["key"], df["value"], strict=True):
        text = "" if _missing(value) else str(value)
        try:
            if key in _META_FLOATS:
                out[key] = float(text)
            elif key == "seed":
                out[key] = int(text) if text else None
            else:
                out[str(key)] = text
        except ValueError:
            raise FormatError(f"bad value {text!r} for {key}", where=where) from None
    return out
