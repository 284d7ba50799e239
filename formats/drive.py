"""The canonical drive dataset ``NAME.drive/`` (spec §5): what ``lbl ingest`` writes and every
later command reads.

A folder with one Parquet file per stream and a ``manifest.json``::

    NAME.drive/
      manifest.json       format, schema version, provenance, counts, per-file sha256
      gnss.parquet        t_ns, lon, lat, alt_m, heading_deg, speed_mps, sigma_m
      egomotion.parquet   t_ns, x, y, yaw_rad, speed_mps, yaw_rate_rps
      reference.parquet   as gnss (only if the drive has a reference)
      detections.parquet  one row per landmark (SRF): kind, level, t_ns, sensor, subtype, id,
                          belief, length, width, diameter, height, x, y (list<double>, one value
                          per vertex), cov (list<double>, 4 per vertex, row-major 2×2)
      cycles.parquet      t_ns, sensor: every sensor cycle, also those that reported nothing

Everything is stored losslessly (int64 nanoseconds, float64 values, NaN kept), so
``read_drive(write_drive(d))`` gives back exactly ``d``. ``docs/drive-format.md`` describes the
layout for other tools.
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from numpy.typing import NDArray

from formats.io import atomic_path, json_loads, sha256_file
from formats.maps import creation_stamp
from lbl import __version__
from lbl.config import VehicleConfig
from lbl.drive import Detections, Drive, EgoMotion, GnssTrack
from lbl.errors import FormatError, LblError
from lbl.landmarks import Kind, LandmarkTable, Level, MapMetadata

FORMAT = "lbl.drive"
SCHEMA_VERSION = 1
SUFFIX = ".drive"
MANIFEST = "manifest.json"

_TRACK_COLS = ("t_ns", "lon", "lat", "alt_m", "heading_deg", "speed_mps", "sigma_m")
_EGO_COLS = ("t_ns", "x", "y", "yaw_rad", "speed_mps", "yaw_rate_rps")
_ATTRS = ("belief", "length", "width", "diameter", "height")
_EXTRA = "extra."

__all__ = [
    "FORMAT",
    "SCHEMA_VERSION",
    "SUFFIX",
    "describe_drive",
    "drive_summary",
    "is_drive_dataset",
    "read_drive",
    "read_manifest",
    "read_placement_track",
    "write_drive",
]


# --------------------------------------------------------------------------------------------
# Summary (manifest counts, `lbl info`, the ingest report)


def drive_summary(drive: Drive) -> dict[str, Any]:
    """Counts and extent of a drive, JSON-ready.

    Returns:
        ``drive_id``, ``weather``, ``time_span_ns`` [first, last], ``duration_s``,
        ``distance_m`` (geodesic) with ``distance_from`` (``reference`` or ``gnss``), and
        ``counts``: rows per stream, detections ``by_kind`` and ``by_sensor`` (each sensor's
        ``cycles`` plus its count per kind).
    """
    det = drive.detections
    by_sensor: dict[str, dict[str, int]] = {
        s: {"cycles": c} for s, c in det.cycles_by_sensor().items()
    }
    for sensor, kinds in det.counts_by_sensor().items():
        by_sensor.setdefault(sensor, {"cycles": 0}).update(kinds)
    distance, source = drive.distance_m()
    return {
        "drive_id": drive.drive_id,
        "weather": drive.weather,
        "time_span_ns": list(drive.time_span_ns()),
        "duration_s": drive.duration_s(),
        "distance_m": distance,
        "distance_from": source,
        "counts": {
            "gnss": len(drive.gnss),
            "egomotion": len(drive.egomotion),
            "reference": len(drive.reference) if drive.reference is not None else 0,
            "detections": len(det),
            "cycles": int(det.cycle_t_ns.shape[0]),
            "by_kind": det.counts_by_kind(),
            "by_sensor": dict(sorted(by_sensor.items())),
        },
    }


# --------------------------------------------------------------------------------------------
# Writing


def _track_table(track: GnssTrack) -> pa.Table:
    return pa.table(
        {
            "t_ns": pa.array(track.t_ns, pa.int64()),
            "lon": track.lonlat_wgs84[:, 0],
            "lat": track.lonlat_wgs84[:, 1],
            "alt_m": track.alt_m,
            "heading_deg": track.heading_deg,
            "speed_mps": track.speed_mps,
            "sigma_m": track.sigma_m,
        }
    )


def _ego_table(ego: EgoMotion) -> pa.Table:
    return pa.table(
        {
            "t_ns": pa.array(ego.t_ns, pa.int64()),
            "x": ego.pose_occs[:, 0],
            "y": ego.pose_occs[:, 1],
            "yaw_rad": ego.pose_occs[:, 2],
            "speed_mps": ego.speed_mps,
            "yaw_rate_rps": ego.yaw_rate_rps,
        }
    )


def _list(offsets: NDArray[np.int64], values: NDArray[np.float64]) -> pa.Array:
    return pa.ListArray.from_arrays(pa.array(offsets.astype(np.int32)), pa.array(values))


def _kind_table(t: LandmarkTable) -> pa.Table:
    n = len(t)
    cols: dict[str, Any] = {
        "kind": pa.array([t.kind.value] * n, pa.string()),
        "level": pa.array(np.full(n, int(t.level), dtype=np.int8)),
        "t_ns": pa.array(t.timestamp_ns, pa.int64()),
        "sensor": pa.array(t.sensor.astype(str).tolist(), pa.string()),
        "subtype": pa.array(t.subtype.astype(str).tolist(), pa.string()),
        "id": pa.array(t.ids, pa.int64()),
        **{a: pa.array(getattr(t, a), pa.float64()) for a in _ATTRS},
        "x": _list(t.offsets, t.xy[:, 0].copy()),
        "y": _list(t.offsets, t.xy[:, 1].copy()),
        "cov": _list(t.offsets * 4, t.cov.reshape(-1)),
    }
    for name, values in t.extra.items():
        cols[_EXTRA + name] = pa.array(np.asarray(values).tolist())
    return pa.table(cols)


def _detections_table(det: Detections) -> tuple[pa.Table, dict[str, list[str]]]:
    parts = [_kind_table(det.tables[k]) for k in Kind]
    extras = {k.value: sorted(det.tables[k].extra) for k in Kind if det.tables[k].extra}
    try:
        table = pa.concat_tables(parts, promote_options="default")
    except (pa.ArrowInvalid, pa.ArrowTypeError) as exc:
        raise FormatError(f"detections: extra columns of different kinds clash: {exc}") from None
    return table, extras


def _sources(paths: Iterable[str | Path]) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    for p in map(Path, paths):
        files = sorted(f for f in p.rglob("*") if f.is_file()) if p.is_dir() else [p]
        for f in files:
            if not f.is_file():
                raise FormatError("source file does not exist", where=str(f))
            out.append({"path": str(f), "sha256": sha256_file(f), "bytes": f.stat().st_size})
    return out


def _vehicle(drive: Drive, config: VehicleConfig | None) -> dict[str, str]:
    """The manifest's record of the vehicle config: file name, name, sha256 and, for a config
    read from a file, that file's absolute path (``recorded_config`` looks there first)."""
    if config is None:
        return {"file": drive.config_name, "name": "", "sha256": drive.config_sha256}
    out = {
        "file": Path(config.source).name if config.source else drive.config_name,
        "name": config.name,
        "sha256": config.sha256 or drive.config_sha256,
    }
    if config.source and Path(config.source).is_file() and not _bundled(config.source):
        out["path"] = str(Path(config.source).resolve())
    return out


def _bundled(source: str) -> bool:
    """Whether ``source`` is a package-data file (a temporary path of importlib.resources)."""
    return Path(source).resolve().parent == Path(__file__).resolve().parent / "schemas"


def recorded_config(path: Path | str) -> VehicleConfig | None:
    """The vehicle config the drive at ``path`` (a ``NAME.drive`` dataset or a plain-file
    folder) records, found again by its sha256 (:func:`recorded_vehicle_config`); None if it
    records none.

    Raises:
        ConfigError: it records one that is not to be found.
        FormatError: a damaged manifest or ``drive.json``.
    """
    from formats.plainfiles import drive_meta
    from formats.vehicle_config import recorded_vehicle_config

    root = Path(path)
    if (root / MANIFEST).is_file():
        record = read_manifest(root).get("vehicle_config") or {}
        if not isinstance(record, dict):
            return None
        file, sha, stored = (str(record.get(k, "")) for k in ("file", "sha256", "path"))
    else:
        meta = drive_meta(root)
        file, sha, stored = meta["config_name"], meta["config_sha256"], ""
    return recorded_vehicle_config(root, file, sha, stored)


def _json_extra(extra: Mapping[str, object]) -> dict[str, Any]:
    out = dict(extra)
    for key, value in out.items():
        try:
            json.dumps(value)
        except (TypeError, ValueError):
            raise FormatError(
                f"drive extra entry {key!r} is not JSON-serialisable ({type(value).__name__})"
            ) from None
    return out


def _created(drive: Drive) -> str:
    """The manifest's creation time: ``SOURCE_DATE_EPOCH`` if set, else the drive's last stamp
    (equal inputs give a byte-identical dataset)."""
    return creation_stamp(MapMetadata(0.0, 0.0, created_utc=drive.recorded_utc()))


def write_drive(
    drive: Drive,
    path: Path | str,
    *,
    sources: Iterable[str | Path] = (),
    config: VehicleConfig | None = None,
) -> Path:
    """Write a drive as the canonical dataset ``NAME.drive/``, atomically.

    Args:
        drive: the drive.
        path: the dataset folder; must end in ``.drive``. An existing dataset is replaced only
            once the new one is complete.
        sources: the input files (or folders) the drive was read from; each is recorded in the
            manifest with its sha256.
        config: the vehicle config the drive was validated with; its file name and sha256 go
            into the manifest (default: the drive's ``config_name``/``config_sha256``).

    Returns:
        The dataset path.

    Raises:
        FormatError: wrong suffix, unwritable folder, or extra entries that are not JSON.
    """
    target = Path(path)
    if target.suffix != SUFFIX:
        raise FormatError(
            "a drive dataset folder must end in .drive", where=str(target), hint="e.g. -o x.drive"
        )
    det_table, det_extra = _detections_table(drive.detections)
    tables: dict[str, pa.Table] = {
        "gnss": _track_table(drive.gnss),
        "egomotion": _ego_table(drive.egomotion),
        "detections": det_table,
        "cycles": pa.table(
            {
                "t_ns": pa.array(drive.detections.cycle_t_ns, pa.int64()),
                "sensor": pa.array(drive.detections.cycle_sensor.astype(str).tolist(), pa.string()),
            }
        ),
    }
    if drive.reference is not None:
        tables["reference"] = _track_table(drive.reference)
    summary = drive_summary(drive)
    manifest: dict[str, Any] = {
        "format": FORMAT,
        "schema_version": SCHEMA_VERSION,
        "drive_id": drive.drive_id,
        "weather": drive.weather,
        "notes": drive.notes,
        "vehicle_config": _vehicle(drive, config),
        "sources": _sources(sources),
        "created_utc": _created(drive),
        "lbl_version": __version__,
        "time_span_ns": summary["time_span_ns"],
        "duration_s": summary["duration_s"],
        "distance_m": summary["distance_m"],
        "distance_from": summary["distance_from"],
        "counts": summary["counts"],
        "detections_extra_columns": det_extra,
        "extra": _json_extra(drive.extra),
        "files": {},
    }
    with atomic_path(target, directory=True) as tmp:
        for stream, table in tables.items():
            name = f"{stream}.parquet"
            pq.write_table(table, tmp / name, compression="zstd")
            manifest["files"][name] = {
                "stream": stream,
                "rows": table.num_rows,
                "sha256": sha256_file(tmp / name),
            }
        text = json.dumps(manifest, indent=2, sort_keys=True, ensure_ascii=False)
        (tmp / MANIFEST).write_text(text + "\n", encoding="utf-8")
    return target


# --------------------------------------------------------------------------------------------
# Reading


def is_drive_dataset(path: Path | str) -> bool:
    """Whether ``path`` is a folder with a drive manifest."""
    return (Path(path) / MANIFEST).is_file()


def read_manifest(path: Path | str) -> dict[str, Any]:
    """Read and check the manifest of a drive dataset.

    Raises:
        FormatError: no dataset there, unreadable or foreign manifest, or a schema version this
            lbl cannot read.
    """
    root = Path(path)
    where = str(root / MANIFEST)
    if not root.exists():
        raise FormatError("no such drive dataset", where=str(root))
    if not root.is_dir():
        raise FormatError("a drive dataset is a folder (NAME.drive/)", where=str(root))
    if not (root / MANIFEST).is_file():
        raise FormatError(
            "manifest.json is missing: not a drive dataset, or a damaged one",
            where=str(root),
            hint="re-run lbl ingest",
        )
    try:
        manifest = json_loads((root / MANIFEST).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise FormatError(f"damaged manifest: {exc}", where=where) from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise FormatError(f"not a drive manifest (format is not {FORMAT!r})", where=where)
    version = manifest.get("schema_version")
    if not isinstance(version, int) or version < 1:
        raise FormatError(f"damaged manifest: schema_version {version!r}", where=where)
    if version > SCHEMA_VERSION:
        raise FormatError(
            f"schema version {version} is newer than this lbl reads ({SCHEMA_VERSION})",
            where=where,
            hint="upgrade lbl",
        )
    if not isinstance(manifest.get("files"), dict) or "gnss.parquet" not in manifest["files"]:
        raise FormatError("damaged manifest: no file list", where=where)
    return manifest


class _Reader:
    """Reads the stream files of one dataset, checking each against the manifest."""

    def __init__(self, root: Path, manifest: Mapping[str, Any]) -> None:
        self.root = root
        self.files: Mapping[str, Any] = manifest["files"]

    def has(self, name: str) -> bool:
        return name in self.files

    def table(self, name: str, columns: Iterable[str]) -> pa.Table:
        path = self.root / name
        if name not in self.files:
            raise FormatError(f"damaged dataset: manifest does not list {name}", where=str(path))
        if not path.is_file():
            raise FormatError("file is missing from the drive dataset", where=str(path))
        entry = self.files[name]
        if sha256_file(path) != entry.get("sha256"):
            raise FormatError(
                "damaged file: sha256 differs from manifest.json", where=str(path), hint="re-ingest"
            )
        try:
            table = pq.read_table(path)
        except (OSError, pa.ArrowException) as exc:
            raise FormatError(f"damaged Parquet file: {exc}", where=str(path)) from None
        missing = [c for c in columns if c not in table.column_names]
        if missing or table.num_rows != entry.get("rows"):
            raise FormatError(
                f"damaged file: missing columns {missing} or wrong row count", where=str(path)
            )
        return table

    def where(self, name: str) -> str:
        return str(self.root / name)


def _np(table: pa.Table, name: str, dtype: type) -> NDArray[Any]:
    col = table.column(name)
    if col.null_count:
        raise FormatError(f"damaged file: nulls in column {name}")
    return np.asarray(col.to_numpy(), dtype=dtype)


def _strings(table: pa.Table, name: str) -> NDArray[np.str_]:
    values = table.column(name).to_pylist()
    if any(v is None for v in values):
        raise FormatError(f"damaged file: nulls in column {name}")
    return np.array(values, dtype=np.str_).reshape(len(values))


def _read_track(reader: _Reader, name: str) -> GnssTrack:
    t = reader.table(name, _TRACK_COLS)
    return GnssTrack(
        t_ns=_np(t, "t_ns", np.int64),
        lonlat_wgs84=np.column_stack([_np(t, "lon", np.float64), _np(t, "lat", np.float64)]),
        alt_m=_np(t, "alt_m", np.float64),
        heading_deg=_np(t, "heading_deg", np.float64),
        speed_mps=_np(t, "speed_mps", np.float64),
        sigma_m=_np(t, "sigma_m", np.float64),
    )


def _read_ego(reader: _Reader) -> EgoMotion:
    t = reader.table("egomotion.parquet", _EGO_COLS)
    pose = np.column_stack([_np(t, c, np.float64) for c in ("x", "y", "yaw_rad")])
    return EgoMotion(
        t_ns=_np(t, "t_ns", np.int64),
        pose_occs=pose.reshape(-1, 3),
        speed_mps=_np(t, "speed_mps", np.float64),
        yaw_rate_rps=_np(t, "yaw_rate_rps", np.float64),
    )


def _lists(table: pa.Table, name: str) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    col = table.column(name).combine_chunks()
    if col.null_count:
        raise FormatError(f"damaged file: nulls in column {name}")
    counts = np.asarray(col.value_lengths().to_numpy(), dtype=np.int64)
    values = np.asarray(col.flatten().to_numpy(), dtype=np.float64)
    return counts, values


def _read_kind(table: pa.Table, kind: Kind, extra_cols: list[str]) -> LandmarkTable:
    if table.num_rows == 0:
        return LandmarkTable.empty(kind)
    nx, x = _lists(table, "x")
    ny, y = _lists(table, "y")
    nc, cov = _lists(table, "cov")
    if not (np.array_equal(nx, ny) and np.array_equal(nc, 4 * nx)):
        raise FormatError(f"damaged file: {kind.value} vertex lists differ in length")
    levels = np.unique(_np(table, "level", np.int64))
    if levels.size != 1:
        raise FormatError(f"damaged file: {kind.value} rows of several levels")
    extra = {}
    for name in extra_cols:
        if _EXTRA + name not in table.column_names:
            raise FormatError(f"damaged file: extra column {name!r} is missing")
        extra[name] = np.asarray(table.column(_EXTRA + name).to_numpy(zero_copy_only=False))
    return LandmarkTable(
        kind=kind,
        xy=np.column_stack([x, y]).reshape(-1, 2),
        cov=cov.reshape(-1, 2, 2),
        offsets=np.concatenate([[0], np.cumsum(nx)]).astype(np.int64),
        ids=_np(table, "id", np.int64),
        subtype=_strings(table, "subtype"),
        timestamp_ns=_np(table, "t_ns", np.int64),
        sensor=_strings(table, "sensor"),
        belief=_np(table, "belief", np.float64),
        length=_np(table, "length", np.float64),
        width=_np(table, "width", np.float64),
        diameter=_np(table, "diameter", np.float64),
        height=_np(table, "height", np.float64),
        level=Level(int(levels[0])),
        extra=extra,
    )


def _read_detections(reader: _Reader, manifest: Mapping[str, Any]) -> Detections:
    cols = ("kind", "level", "t_ns", "sensor", "subtype", "id", *_ATTRS, "x", "y", "cov")
    table = reader.table("detections.parquet", cols)
    kinds = _strings(table, "kind")
    unknown = set(np.unique(kinds).tolist()) - {k.value for k in Kind}
    if unknown:
        raise FormatError(f"damaged file: unknown kinds {sorted(unknown)}")
    extras = manifest.get("detections_extra_columns") or {}
    tables = {
        k: _read_kind(table.filter(pa.array(kinds == k.value)), k, list(extras.get(k.value, [])))
        for k in Kind
    }
    cycles = reader.table("cycles.parquet", ("t_ns", "sensor"))
    return Detections(tables, _np(cycles, "t_ns", np.int64), _strings(cycles, "sensor"))


@contextlib.contextmanager
def _reading(where: str) -> Iterator[None]:
    """Anything that goes wrong reading the file at ``where`` is one FormatError naming it."""
    try:
        yield
    except FormatError as exc:
        if exc.where:
            raise
        raise FormatError(exc.message, where=where, hint=exc.hint) from None
    except LblError as exc:
        raise FormatError(f"damaged dataset: {exc.one_line()}", where=where) from None
    except (TypeError, ValueError, AttributeError, KeyError, pa.ArrowException) as exc:
        raise FormatError(f"damaged dataset: {exc}", where=where) from None


def read_drive(path: Path | str) -> Drive:
    """Read a canonical drive dataset.

    Args:
        path: the ``NAME.drive`` folder.

    Returns:
        The drive, exactly as it was written.

    Raises:
        FormatError: missing or damaged dataset/file (one line naming the file), or a schema
            version this lbl cannot read.
    """
    root = Path(path)
    manifest = read_manifest(root)
    reader = _Reader(root, manifest)
    with _reading(reader.where("gnss.parquet")):
        gnss = _read_track(reader, "gnss.parquet")
    with _reading(reader.where("egomotion.parquet")):
        ego = _read_ego(reader)
    reference = None
    if reader.has("reference.parquet"):
        with _reading(reader.where("reference.parquet")):
            reference = _read_track(reader, "reference.parquet")
    with _reading(reader.where("detections.parquet")):
        detections = _read_detections(reader, manifest)
    with _reading(reader.where(MANIFEST)):
        vehicle = manifest.get("vehicle_config") or {}
        extra = manifest.get("extra") or {}
        return Drive(
            drive_id=str(manifest.get("drive_id", root.stem)),
            gnss=gnss,
            egomotion=ego,
            reference=reference,
            detections=detections,
            weather=str(manifest.get("weather", "dry")),
            config_name=str(vehicle.get("file", "")),
            notes=str(manifest.get("notes", "")),
            extra=dict(extra),
            config_sha256=str(vehicle.get("sha256", "")),
        )


def read_placement_track(path: Path | str) -> GnssTrack:
    """The track that places a drive on the earth — its reference if it has a non-empty one,
    else its GNSS, as :func:`lbl.mapping.frame_for` takes — reading only that file (a fleet's
    ENU frame is its first drive's, which the drive's own task reads whole).

    Raises:
        FormatError: as :func:`read_drive`.
    """
    root = Path(path)
    reader = _Reader(root, read_manifest(root))
    if reader.has("reference.parquet"):
        with _reading(reader.where("reference.parquet")):
            reference = _read_track(reader, "reference.parquet")
        if len(reference):
            return reference
    with _reading(reader.where("gnss.parquet")):
        return _read_track(reader, "gnss.parquet")


def describe_drive(path: Path | str) -> dict[str, Any]:
    """What ``lbl info NAME.drive`` shows: metadata, counts by stream/kind/sensor, time span,
    distance, and the size on disk in total and per km driven. Reads (and so checks) the
    whole dataset.

    Raises:
        FormatError: a missing or damaged dataset.
    """
    root = Path(path)
    drive = read_drive(root)
    manifest = read_manifest(root)
    summary = drive_summary(drive)
    size = sum(f.stat().st_size for f in root.iterdir() if f.is_file())
    km = summary["distance_m"] / 1000.0
    counts = summary["counts"]
    return {
        "file": str(root),
        "drive_id": drive.drive_id,
        "weather": drive.weather,
        "notes": drive.notes,
        "vehicle_config": manifest.get("vehicle_config", {}),
        "schema_version": manifest["schema_version"],
        "created_utc": manifest.get("created_utc", ""),
        "time_span_ns": summary["time_span_ns"],
        "duration_s": summary["duration_s"],
        "distance_m": summary["distance_m"],
        "distance_from": summary["distance_from"],
        "streams": {k: counts[k] for k in ("gnss", "egomotion", "reference", "detections")},
        "cycles": counts["cycles"],
        "by_kind": counts["by_kind"],
        "by_sensor": counts["by_sensor"],
        "size_bytes": size,
        "bytes_per_km": size / km if km > 0 else None,
        "sources": len(manifest.get("sources", [])),
        "extra": dict(drive.extra),
    }
