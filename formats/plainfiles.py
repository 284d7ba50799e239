"""The plain-file drive folder of spec §5.1: one CSV or Parquet table per stream.

::

    folder/
      gnss.csv        t_ns, lat, lon, [alt], [heading_deg], [speed_mps], [sigma_m]
      egomotion.csv   t_ns, x, y, yaw_rad, [speed_mps], [yaw_rate_rps]
      reference.csv   t_ns, lat, lon, heading_deg, [alt], [speed_mps], [sigma_m]   (optional)
      detections.csv  t_ns, sensor, kind, subtype, wkt, [cov], [length], [width], [diameter],
                      [height], [id], [belief]                                    (optional)
      drive.json      {"drive_id", "vehicle_config", "weather", "notes", "extra"}   (optional)

Each table may be ``.csv`` or ``.parquet``. Geometries are WKT in the sensor frame, metres
(``POINT`` for PO, ``LINESTRING`` for DL and PL); ``cov`` holds 4 space-separated values per
vertex (row-major 2×2, m²), empty for "use the error model". **Extension**: a detections row
with an empty ``kind`` and an empty or ``GEOMETRYCOLLECTION EMPTY`` geometry marks a sensor cycle
that reported nothing, so that cycles without detections survive (the TFM's SPRT needs them).

Empty cells in optional columns mean "unknown" (NaN). Every bad row is reported as
``file:line`` (CSV, the header is line 1) or ``file: row N`` (Parquet, 1-based).

:func:`write_plainfiles` writes the CSV form deterministically: equal drives give byte-identical
files (floats in Python's shortest round-trip ``repr``, so the files are also lossless).
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import shapely
from numpy.typing import NDArray

from formats.io import atomic_path, csv_problem, json_loads, refuse_cut_csv, refuse_special
from lbl.config import VehicleConfig
from lbl.drive import (
    WEATHER,
    Detections,
    Drive,
    EgoMotion,
    GnssTrack,
    StreamInput,
    check_finite,
    check_lonlat,
    check_sensor_kinds,
    check_stamps,
    first_decrease,
)
from lbl.errors import InputError
from lbl.landmarks import Kind, LandmarkTable

__all__ = [
    "TABLES",
    "drive_meta",
    "is_plainfiles",
    "load_plainfiles",
    "read_plainfiles",
    "write_plainfiles",
]

TABLES = ("gnss", "egomotion", "reference", "detections")
_INT = re.compile(r"[+-]?\d+")
_EMPTY_WKT = ("", "GEOMETRYCOLLECTION EMPTY")
_POINT, _LINESTRING = 0, 1  # shapely geometry type ids


# --------------------------------------------------------------------------------------------
# Column access with file:line errors


class _Table:
    """One table file (CSV read as text, Parquet typed) with checked column accessors."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.csv = path.suffix == ".csv"
        try:
            if self.csv:
                self.df = pd.read_csv(path, dtype=str, keep_default_na=False, na_filter=False)
            else:
                self._no_duplicate_columns(pq.read_schema(path).names)
                self.df = pq.read_table(path).to_pandas()
        except pd.errors.EmptyDataError:
            raise InputError("empty file (not even a header line)", where=str(path)) from None
        except (pd.errors.ParserError, UnicodeDecodeError, OSError, pa.ArrowException) as exc:
            text, where = csv_problem(exc, path)
            raise InputError(f"cannot read table: {text}", where=where) from None
        self.df.columns = [str(c).strip() for c in self.df.columns]
        if self.csv:
            with self.path.open(encoding="utf-8", newline="") as fh:
                self._no_duplicate_columns(next(csv.reader(fh), []))
            refuse_cut_csv(self.path, InputError)

    def _no_duplicate_columns(self, header: list[str]) -> None:
        """A column named twice is refused: which one holds the values? (pandas would rename
        the second ``lat.1`` and read the first.)"""
        seen: set[str] = set()
        for name in (str(c).strip() for c in header):
            if name in seen:
                raise InputError(
                    f"column {name!r} appears more than once in the header",
                    where=f"{self.path}:1" if self.csv else str(self.path),
                )
            seen.add(name)

    def __len__(self) -> int:
        return len(self.df)

    def where(self, i: int) -> str:
        """Name row i: ``file:line`` for CSV, ``file: row N`` for Parquet."""
        return f"{self.path}:{i + 2}" if self.csv else f"{self.path}: row {i + 1}"

    def has(self, name: str) -> bool:
        return name in self.df.columns

    def column(self, name: str) -> pd.Series[Any]:
        if name not in self.df.columns:
            raise InputError(
                f"missing column {name!r} (columns: {', '.join(self.df.columns) or 'none'})",
                where=str(self.path),
            )
        return self.df[name]

    def missing(self, mask: NDArray[np.bool_], name: str) -> None:
        rows = np.flatnonzero(mask)
        if rows.size:
            raise InputError(f"missing value in column {name!r}", where=self.where(int(rows[0])))

    def ints(self, name: str, default: int | None = None) -> NDArray[np.int64]:
        """An integer column (required unless ``default`` is given, which fills empty cells)."""
        if default is not None and not self.has(name):
            return np.full(len(self), default, dtype=np.int64)
        col = self.column(name)
        if self.csv:
            text = col.str.strip()
            empty = (text == "").to_numpy()
            if default is None:
                self.missing(empty, name)
            bad = np.flatnonzero(~empty & ~text.str.fullmatch(_INT.pattern).to_numpy())
            if bad.size:
                i = int(bad[0])
                raise InputError(
                    f"{name} {col.iloc[i]!r} is not an integer", where=self.where(i)
                ) from None
            try:
                values = np.array([int(v) if v else default for v in text], dtype=np.int64)
            except OverflowError:
                raise InputError(f"{name} overflows int64", where=str(self.path)) from None
            return values.reshape(len(self))
        if not pd.api.types.is_integer_dtype(col.dtype):
            raise InputError(
                f"column {name!r} must be integer, not {col.dtype}", where=str(self.path)
            )
        missing = col.isna().to_numpy()
        if default is None:
            self.missing(missing, name)
        return np.asarray(col.fillna(default or 0).to_numpy(), dtype=np.int64)

    def floats(self, name: str, *, required: bool) -> NDArray[np.float64] | None:
        """A float column; empty cells are NaN (an error in a required column)."""
        if not required and not self.has(name):
            return None
        col = self.column(name)
        if self.csv:
            text = col.str.strip()
            empty = (text == "").to_numpy()
            if required:
                self.missing(empty, name)
            values = pd.to_numeric(text.where(~empty, "nan"), errors="coerce").to_numpy(float)
            literal_nan = text.str.lower().isin(["nan", "+nan", "-nan"]).to_numpy()
            bad = np.flatnonzero(np.isnan(values) & ~empty & ~literal_nan)
            if bad.size:
                i = int(bad[0])
                raise InputError(f"{name} {col.iloc[i]!r} is not a number", where=self.where(i))
            return np.asarray(values, dtype=np.float64)
        if not pd.api.types.is_numeric_dtype(col.dtype) or pd.api.types.is_bool_dtype(col.dtype):
            raise InputError(
                f"column {name!r} must be numeric, not {col.dtype}", where=str(self.path)
            )
        values = np.asarray(col.to_numpy(dtype=float, na_value=np.nan), dtype=np.float64)
        if required:
            self.missing(col.isna().to_numpy(), name)
        return values

    def required(self, name: str) -> NDArray[np.float64]:
        """A required float column (empty cells are errors)."""
        values = self.floats(name, required=True)
        assert values is not None
        return values

    def strings(self, name: str, *, required: bool = True) -> NDArray[np.str_]:
        """A text column, stripped; missing cells are ""."""
        if not required and not self.has(name):
            return np.full(len(self), "", dtype=np.str_)
        col = self.column(name)
        if not self.csv and not (
            pd.api.types.is_string_dtype(col.dtype) or pd.api.types.is_object_dtype(col.dtype)
        ):
            raise InputError(f"column {name!r} must be text, not {col.dtype}", where=str(self.path))
        values = ["" if v is None or v is pd.NA else str(v).strip() for v in col.tolist()]
        return np.array(values, dtype=np.str_).reshape(len(self))


def _find(folder: Path, name: str) -> Path | None:
    for p in (folder / f"{name}.csv", folder / f"{name}.parquet"):
        refuse_special(p, f"the {name} table", InputError)
    found = [p for p in (folder / f"{name}.csv", folder / f"{name}.parquet") if p.is_file()]
    if len(found) > 1:
        raise InputError(
            f"both {name}.csv and {name}.parquet exist: which one is the {name} table?",
            where=str(folder),
        )
    return found[0] if found else None


def is_plainfiles(folder: Path | str) -> bool:
    """Whether ``folder`` looks like a plain-file drive (has a gnss or egomotion table)."""
    p = Path(folder)
    return p.is_dir() and any(
        (p / f"{t}{ext}").is_file() for t in ("gnss", "egomotion") for ext in (".csv", ".parquet")
    )


# --------------------------------------------------------------------------------------------
# Streams


def _stamps(table: _Table) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    t = table.ints("t_ns")
    return t, check_stamps(t, table.where)


def _optional(table: _Table, name: str) -> NDArray[np.float64] | None:
    values = table.floats(name, required=False)
    if values is not None:
        check_finite(name, values, table.where, allow_nan=True)
    return values


def _read_track(table: _Table, stream: str) -> tuple[GnssTrack, StreamInput]:
    t, keep = _stamps(table)
    lonlat = np.column_stack([table.required("lon"), table.required("lat")]).reshape(-1, 2)
    check_lonlat(lonlat, table.where)
    if stream == "reference":
        table.column("heading_deg")  # a required column, though empty cells (unknown) are fine
    cols = {
        "alt_m": _optional(table, "alt"),
        "heading_deg": _optional(table, "heading_deg"),
        "speed_mps": _optional(table, "speed_mps"),
        "sigma_m": _optional(table, "sigma_m"),
    }
    track = GnssTrack.build(
        t[keep], lonlat[keep], **{k: None if v is None else v[keep] for k, v in cols.items()}
    )
    return track, StreamInput(stream, str(table.path), len(table), int((~keep).sum()))


def _read_ego(table: _Table) -> tuple[EgoMotion, StreamInput]:
    t, keep = _stamps(table)
    pose = np.column_stack([table.required(c) for c in ("x", "y", "yaw_rad")])
    check_finite("pose (x, y, yaw_rad)", pose.reshape(-1, 3), table.where)
    speed = _optional(table, "speed_mps")
    rate = _optional(table, "yaw_rate_rps")
    ego = EgoMotion.build(
        t[keep],
        pose.reshape(-1, 3)[keep],
        speed_mps=None if speed is None else speed[keep],
        yaw_rate_rps=None if rate is None else rate[keep],
    )
    return ego, StreamInput("egomotion", str(table.path), len(table), int((~keep).sum()))


# --------------------------------------------------------------------------------------------
# Detections


def _kinds(table: _Table, text: NDArray[np.str_]) -> NDArray[np.str_]:
    upper = np.char.upper(text)
    codes = {"0": "PO", "1": "DL", "2": "PL", "PO": "PO", "DL": "DL", "PL": "PL", "": ""}
    bad = np.flatnonzero(~np.isin(upper, list(codes)))
    if bad.size:
        i = int(bad[0])
        raise InputError(
            f"unknown landmark kind {str(text[i])!r}", where=table.where(i), hint="use PO, DL or PL"
        )
    return np.array([codes[str(u)] for u in upper], dtype=np.str_).reshape(len(text))


def _check_cycle_order(table: _Table, t: NDArray[np.int64], sensor: NDArray[np.str_]) -> None:
    for name in np.unique(sensor):
        rows = np.flatnonzero(sensor == name)
        i = first_decrease(t[rows])
        if i is not None:
            raise InputError(
                f"stamp {t[rows[i]]} of sensor {str(name)!r} is earlier than its previous "
                f"cycle's ({t[rows[i - 1]]})",
                where=table.where(int(rows[i])),
                hint="sort the detections by time",
            )


def _geometry(
    table: _Table, wkt: NDArray[np.str_], kind: Kind, rows: NDArray[np.int64]
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Vertices (P, 2) and per-row vertex counts (n,) of the rows of one kind."""
    geoms = shapely.from_wkt(wkt[rows], on_invalid="ignore")
    bad = np.flatnonzero(pd.isna(geoms))
    if bad.size:
        i = int(rows[bad[0]])
        raise InputError(f"invalid WKT {str(wkt[i])[:60]!r}", where=table.where(i))
    want = _POINT if kind is Kind.PO else _LINESTRING
    bad = np.flatnonzero(shapely.get_type_id(geoms) != want)
    if bad.size:
        i = int(rows[bad[0]])
        name = "POINT" if kind is Kind.PO else "LINESTRING"
        raise InputError(
            f"a {kind.value} landmark needs a {name}, got {str(wkt[i])[:40]!r}",
            where=table.where(i),
        )
    xy, index = shapely.get_coordinates(geoms, return_index=True)
    counts = np.bincount(index, minlength=rows.shape[0]).astype(np.int64)
    hi = kind.max_points
    bad = np.flatnonzero((counts < kind.min_points) | (counts > (hi or np.iinfo(np.int64).max)))
    if bad.size:
        i = int(rows[bad[0]])
        raise InputError(
            f"a {kind.value} landmark cannot have {counts[bad[0]]} points", where=table.where(i)
        )
    check_finite("coordinates", xy, lambda j: table.where(int(rows[index[j]])))
    return np.asarray(xy, dtype=np.float64), counts


def _covariances(
    table: _Table, cov: NDArray[np.str_], rows: NDArray[np.int64], counts: NDArray[np.int64]
) -> NDArray[np.float64]:
    parts: list[NDArray[np.float64]] = []
    for i, n in zip(rows.tolist(), counts.tolist(), strict=True):
        text = str(cov[i])
        if not text:
            parts.append(np.full(4 * n, np.nan))
            continue
        try:
            values = np.array([float(v) for v in text.split()], dtype=np.float64)
        except ValueError:
            raise InputError(f"cov {text[:40]!r} is not numbers", where=table.where(i)) from None
        if values.shape[0] != 4 * n:
            raise InputError(
                f"cov has {values.shape[0]} values for {n} points (4 per point)",
                where=table.where(i),
            )
        if np.isinf(values).any():
            raise InputError(f"cov {text[:40]!r} is not finite", where=table.where(i))
        parts.append(values)
    flat = np.concatenate(parts) if parts else np.zeros(0)
    return flat.reshape(-1, 2, 2)


def _take(values: NDArray[np.float64] | None, rows: NDArray[np.int64]) -> NDArray[np.float64]:
    return np.full(rows.shape[0], np.nan) if values is None else values[rows]


def _read_detections(table: _Table, config: VehicleConfig | None) -> tuple[Detections, StreamInput]:
    t = table.ints("t_ns")
    sensor = table.strings("sensor")
    kind = _kinds(table, table.strings("kind"))
    wkt = table.strings("wkt")
    subtype = table.strings("subtype")
    self_where = table.where
    table.missing(sensor == "", "sensor")
    marker = kind == ""
    bad = np.flatnonzero(marker & ~np.isin(np.char.upper(wkt), _EMPTY_WKT))
    if bad.size:
        raise InputError(
            "a row without kind must have an empty geometry (it marks a cycle with no detections)",
            where=self_where(int(bad[0])),
        )
    _check_cycle_order(table, t, sensor)
    if config is not None:
        check_sensor_kinds(config, sensor, kind, self_where)
    cov_text = table.strings("cov", required=False)
    attrs = {a: _optional(table, a) for a in ("length", "width", "diameter", "height")}
    belief = _optional(table, "belief")
    ids = table.ints("id", default=-1)
    order = np.lexsort((sensor, t))
    tables = {}
    for k in Kind:
        rows = order[kind[order] == k.value].astype(np.int64)
        xy, counts = _geometry(table, wkt, k, rows)
        tables[k] = LandmarkTable(
            kind=k,
            xy=xy.reshape(-1, 2),
            cov=_covariances(table, cov_text, rows, counts),
            offsets=np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
            ids=ids[rows],
            subtype=subtype[rows],
            timestamp_ns=t[rows],
            sensor=sensor[rows],
            belief=np.zeros(rows.shape[0]) if belief is None else belief[rows],
            length=_take(attrs["length"], rows),
            width=_take(attrs["width"], rows),
            diameter=_take(attrs["diameter"], rows),
            height=_take(attrs["height"], rows),
        )
    first = np.ones(order.shape[0], dtype=bool)
    ts, ss = t[order], sensor[order]
    first[1:] = (ts[1:] != ts[:-1]) | (ss[1:] != ss[:-1])
    det = Detections(tables, ts[first], ss[first])
    return det, StreamInput("detections", str(table.path), int((~marker).sum()))


# --------------------------------------------------------------------------------------------
# Metadata


def _read_meta(path: Path) -> dict[str, Any]:
    try:
        meta = json_loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read: {exc}", where=str(path)) from None
    except json.JSONDecodeError as exc:
        raise InputError(f"invalid JSON: {exc.msg}", where=f"{path}:{exc.lineno}") from None
    if not isinstance(meta, dict):
        raise InputError("drive.json must hold one JSON object", where=str(path))
    weather = meta.get("weather", "dry")
    if weather not in WEATHER:
        raise InputError(
            f"unknown weather {weather!r}", where=str(path), hint="use dry, wet or rain"
        )
    return meta


def _metadata(meta: dict[str, Any], folder: Path) -> dict[str, Any]:
    m = dict(meta)

    def first(*keys: str, default: object) -> object:
        for key in keys:
            if key in m:
                return m.pop(key)
        return default

    config = first("vehicle_config", "config", "config_name", default="")
    extra = m.pop("extra", {})
    if not isinstance(extra, dict):
        extra = {"extra": extra}
    out: dict[str, Any] = {
        "drive_id": str(first("drive_id", "id", default=folder.name)),
        "weather": str(m.pop("weather", "dry")),
        "notes": str(m.pop("notes", "")),
        "config_name": str(config or ""),
        "config_sha256": str(m.pop("config_sha256", "")),
    }
    out["extra"] = {**m, **extra}  # unknown keys are kept, not lost
    return out


# --------------------------------------------------------------------------------------------
# Reading


def drive_meta(folder: Path | str) -> dict[str, Any]:
    """The metadata of a plain-file drive folder (its ``drive.json``; defaults without one):
    ``drive_id``, ``weather``, ``notes``, ``config_name``, ``config_sha256``, ``extra``."""
    root = Path(folder)
    meta_path = root / "drive.json"
    return _metadata(_read_meta(meta_path) if meta_path.is_file() else {}, root)


def load_plainfiles(
    folder: Path | str, *, config: VehicleConfig | None = None
) -> tuple[Drive, list[StreamInput]]:
    """Read a plain-file drive folder, validating every row.

    Args:
        folder: the folder with the tables.
        config: if given, detections of sensors it does not know, or of kinds a sensor cannot
            observe, are errors.

    Returns:
        The drive (streams in canonical order, duplicate stamps dropped) and how each stream
        was read (file, rows, duplicates); the drive.json entry is the ``metadata`` stream.

    Raises:
        InputError: a missing required table or column, an unparseable or out-of-range value,
            stamps going back, a non-finite value, an unknown sensor or an unobservable kind —
            one line naming the file and the line.
    """
    root = Path(folder)
    if not root.is_dir():
        raise InputError("not a folder of drive tables", where=str(root))
    inputs: list[StreamInput] = []
    paths = {name: _find(root, name) for name in TABLES}
    for required in ("gnss", "egomotion"):
        if paths[required] is None:
            raise InputError(
                f"no {required}.csv or {required}.parquet: the {required} stream is required",
                where=str(root),
            )

    def table(name: str) -> _Table:
        p = paths[name]
        assert p is not None
        tab = _Table(p)
        if name in ("gnss", "egomotion") and len(tab) == 0:
            raise InputError(f"no rows: the {name} stream is required", where=str(p))
        return tab

    gnss, info = _read_track(table("gnss"), "gnss")
    inputs.append(info)
    ego, info = _read_ego(table("egomotion"))
    inputs.append(info)
    reference = None
    if paths["reference"] is not None:
        reference, info = _read_track(table("reference"), "reference")
        inputs.append(info)
    detections = Detections.empty()
    if paths["detections"] is not None:
        detections, info = _read_detections(table("detections"), config)
        inputs.append(info)
    meta_path = root / "drive.json"
    meta = {}
    if meta_path.is_file():
        meta = _read_meta(meta_path)
        inputs.append(StreamInput("metadata", str(meta_path), 1))
    drive = Drive(
        gnss=gnss,
        egomotion=ego,
        reference=reference,
        detections=detections,
        **_metadata(meta, root),
    )
    return drive, inputs


def read_plainfiles(folder: Path | str, *, config: VehicleConfig | None = None) -> Drive:
    """Read a plain-file drive folder (see :func:`load_plainfiles`)."""
    return load_plainfiles(folder, config=config)[0]


# --------------------------------------------------------------------------------------------
# Writing


def _num(v: float) -> str:
    return "" if math.isnan(v) else repr(v)


def _csv(header: Sequence[str], rows: Iterable[Sequence[str]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows(rows)
    return buf.getvalue()


def _float_cols(cols: dict[str, NDArray[np.float64]], optional: Sequence[str]) -> dict[str, Any]:
    """Drop optional columns that are NaN throughout; format the rest."""
    return {
        k: [_num(x) for x in v.tolist()]
        for k, v in cols.items()
        if k not in optional or not np.isnan(v).all()
    }


def _track_csv(track: GnssTrack, reference: bool) -> str:
    cols = {
        "lat": track.lonlat_wgs84[:, 1],
        "lon": track.lonlat_wgs84[:, 0],
        "alt": track.alt_m,
        "heading_deg": track.heading_deg,
        "speed_mps": track.speed_mps,
        "sigma_m": track.sigma_m,
    }
    optional = (
        ("alt", "speed_mps", "sigma_m")
        if reference
        else ("alt", "heading_deg", "speed_mps", "sigma_m")
    )
    text = _float_cols(cols, optional)
    t = [str(x) for x in track.t_ns.tolist()]
    return _csv(["t_ns", *text], zip(t, *text.values(), strict=True))


def _ego_csv(ego: EgoMotion) -> str:
    cols = {
        "x": ego.pose_occs[:, 0],
        "y": ego.pose_occs[:, 1],
        "yaw_rad": ego.pose_occs[:, 2],
        "speed_mps": ego.speed_mps,
        "yaw_rate_rps": ego.yaw_rate_rps,
    }
    text = _float_cols(cols, ("speed_mps", "yaw_rate_rps"))
    t = [str(x) for x in ego.t_ns.tolist()]
    return _csv(["t_ns", *text], zip(t, *text.values(), strict=True))


def _wkt(kind: Kind, xy: NDArray[np.float64]) -> str:
    pts = ", ".join(f"{x!r} {y!r}" for x, y in xy.tolist())
    return f"POINT ({pts})" if kind is Kind.PO else f"LINESTRING ({pts})"


def _cov_text(cov: NDArray[np.float64]) -> str:
    return "" if np.isnan(cov).all() else " ".join(repr(v) for v in cov.reshape(-1).tolist())


def _detections_csv(det: Detections) -> str:
    with_ids = any((t.ids != -1).any() for t in det.tables.values())
    with_belief = any((t.belief != 0).any() for t in det.tables.values())
    header = (
        ["t_ns", "sensor", "kind", "subtype", "wkt", "cov", "length", "width", "diameter", "height"]
        + (["id"] if with_ids else [])
        + (["belief"] if with_belief else [])
    )
    keys: list[tuple[int, str, int, int]] = []
    rows: list[list[str]] = []
    for k_order, (k, tab) in enumerate(det.tables.items()):
        for i in range(len(tab)):
            t, s = int(tab.timestamp_ns[i]), str(tab.sensor[i])
            row = [
                str(t),
                s,
                k.value,
                str(tab.subtype[i]),
                _wkt(k, tab.vertices(i)),
                _cov_text(tab.vertex_cov(i)),
            ]
            row += [
                _num(float(getattr(tab, a)[i])) for a in ("length", "width", "diameter", "height")
            ]
            row += [str(int(tab.ids[i]))] if with_ids else []
            row += [repr(float(tab.belief[i]))] if with_belief else []
            keys.append((t, s, k_order, i))
            rows.append(row)
    seen = {(key[0], key[1]) for key in keys}
    for t_c, s_c in zip(det.cycle_t_ns.tolist(), det.cycle_sensor.tolist(), strict=True):
        if (t_c, str(s_c)) not in seen:
            seen.add((t_c, str(s_c)))
            keys.append((t_c, str(s_c), -1, 0))
            rows.append(
                [str(t_c), str(s_c), "", "", "GEOMETRYCOLLECTION EMPTY", ""]
                + [""] * (len(header) - 6)
            )
    order = sorted(range(len(rows)), key=keys.__getitem__)
    return _csv(header, (rows[i] for i in order))


def write_plainfiles(drive: Drive, folder: Path | str) -> Path:
    """Write a drive as a plain-file CSV folder, atomically and deterministically.

    Equal drives give byte-identical files. Detections are written in canonical order
    (stamp, sensor, kind, row), with a marker row for every cycle that has no detections;
    reading the folder back gives ``drive`` with its detections in canonical order
    (:meth:`lbl.drive.Detections.canonical`).

    Args:
        drive: the drive.
        folder: the output folder (replaced if it exists).

    Returns:
        The folder.
    """
    target = Path(folder)
    meta: dict[str, Any] = {
        "drive_id": drive.drive_id,
        "vehicle_config": drive.config_name,
        "weather": drive.weather,
        "notes": drive.notes,
    }
    if drive.config_sha256:
        meta["config_sha256"] = drive.config_sha256
    if drive.extra:
        meta["extra"] = dict(drive.extra)
    try:
        meta_text = json.dumps(meta, indent=2, sort_keys=True, ensure_ascii=False) + "\n"
    except (TypeError, ValueError) as exc:
        raise InputError(f"drive extra entries are not JSON-serialisable: {exc}") from None
    files = {
        "gnss.csv": _track_csv(drive.gnss, reference=False),
        "egomotion.csv": _ego_csv(drive.egomotion),
        "detections.csv": _detections_csv(drive.detections.canonical()),
        "drive.json": meta_text,
    }
    if drive.reference is not None:
        files["reference.csv"] = _track_csv(drive.reference, reference=True)
    with atomic_path(target, directory=True) as tmp:
        for name, text in files.items():
            with (tmp / name).open("w", encoding="utf-8", newline="") as fh:
                fh.write(text)
    return target
