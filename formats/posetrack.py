"""The pose-track CSV of spec §13.1: what ``lbl localise`` (or any other localiser) writes and
the evaluation and ``lbl compare --trajectory`` read.

Columns ``t_ns, lat, lon, heading_deg`` (int64 nanoseconds, WGS84 degrees, compass bearing in
degrees clockwise from north) and optionally ``cov_xx, cov_xy, cov_yy`` (ENU position covariance,
m²) and ``cov_hh`` (heading variance, deg²). One row per pose, stamps strictly increasing. Extra
columns are ignored. Errors name the file and the line.
"""

from __future__ import annotations

import json
import logging
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from formats.io import (
    atomic_path,
    csv_problem,
    json_loads,
    sidecar_is_stale,
    sidecar_path,
    write_csv_with_sidecar,
)
from lbl.errors import FormatError, InputError, UsageError
from lbl.frames import FloatArray, LocalFrame, yaw_to_bearing
from lbl.landmarks import IntArray
from lbl.markings import arc_length
from lbl.simulation.route import RoutePath

__all__ = [
    "COV_COLUMNS",
    "DIAGNOSTIC_COLUMNS",
    "INTEGRITY_COLUMNS",
    "REQUIRED",
    "ROUTE_EXTRA",
    "PoseTrack",
    "pose_columns",
    "read_poses",
    "read_posetrack",
    "read_route_extras",
    "write_poses",
    "write_posetrack",
    "write_route_csv",
    "write_track_gpkg",
]

log = logging.getLogger(__name__)

REQUIRED = ("t_ns", "lat", "lon", "heading_deg")
COV_COLUMNS = ("cov_xx", "cov_xy", "cov_yy", "cov_hh")
#: Optional diagnostic columns a pose track may carry (``lbl localise`` writes them).
DIAGNOSTIC_COLUMNS = ("particles", "ess", "observations")
#: The integrity columns of `lbl localise` (spec §8 **[beyond]**), read when present.
INTEGRITY_COLUMNS = ("hpl_m", "supported")
_INT = re.compile(r"[+-]?\d+")


@dataclass(frozen=True, eq=False)
class PoseTrack:
    """Poses of a localiser output or any trajectory.

    Attributes:
        t_ns: (N,) int64 stamps, strictly increasing.
        lonlat_wgs84: (N, 2) longitude, latitude, degrees.
        heading_deg: (N,) compass bearing, degrees.
        cov: (N, 4) ``cov_xx, cov_xy, cov_yy`` (m², ENU) and ``cov_hh`` (deg²); NaN = unknown.
    """

    t_ns: IntArray
    lonlat_wgs84: FloatArray
    heading_deg: FloatArray
    cov: FloatArray

    def __post_init__(self) -> None:
        n = self.t_ns.shape[0]
        if self.lonlat_wgs84.shape != (n, 2) or self.heading_deg.shape != (n,):
            raise InputError(f"pose track: columns do not have {n} rows")
        if self.cov.shape != (n, 4):
            raise InputError(f"pose track: covariance must be ({n}, 4), got {self.cov.shape}")
        bad = np.flatnonzero(np.diff(self.t_ns) <= 0)
        if bad.size:
            i = int(bad[0]) + 1
            raise InputError(f"pose track: stamps not strictly increasing at row {i}")

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    @classmethod
    def build(
        cls,
        t_ns: NDArray[np.generic],
        lonlat_wgs84: NDArray[np.generic],
        heading_deg: NDArray[np.generic],
        cov: NDArray[np.generic] | None = None,
    ) -> PoseTrack:
        """Build with unknown covariances as NaN."""
        n = np.asarray(t_ns).shape[0]
        c = np.full((n, 4), np.nan) if cov is None else np.asarray(cov, dtype=np.float64)
        return cls(
            np.asarray(t_ns, dtype=np.int64).reshape(n),
            np.asarray(lonlat_wgs84, dtype=np.float64).reshape(n, 2),
            np.asarray(heading_deg, dtype=np.float64).reshape(n),
            c.reshape(n, 4),
        )


def _where(path: Path, i: int) -> str:
    return f"{path}:{i + 2}"  # line 1 is the header


def _floats(df: pd.DataFrame, name: str, path: Path, *, required: bool) -> FloatArray:
    text = df[name].str.strip()
    empty = (text == "").to_numpy()
    if required and empty.any():
        i = int(np.flatnonzero(empty)[0])
        raise InputError(f"missing value in column {name!r}", where=_where(path, i))
    values = pd.to_numeric(text.where(~empty, "nan"), errors="coerce").to_numpy(float)
    bad = np.flatnonzero(~empty & ~np.isfinite(values))
    if bad.size:
        i = int(bad[0])
        raise InputError(
            f"{name} {df[name].iloc[i]!r} is not a finite number", where=_where(path, i)
        )
    return np.asarray(values, dtype=np.float64)


def _frame(p: Path) -> pd.DataFrame:
    if not p.is_file():
        raise InputError("no such pose-track file", where=str(p))
    try:
        df = pd.read_csv(p, dtype=str, keep_default_na=False, na_filter=False)
    except pd.errors.EmptyDataError:
        raise InputError("empty file (not even a header line)", where=str(p)) from None
    except (pd.errors.ParserError, UnicodeDecodeError, OSError) as exc:
        text, where = csv_problem(exc, p)
        raise FormatError(f"cannot read pose track: {text}", where=where) from None
    df.columns = [str(c).strip() for c in df.columns]
    missing = [c for c in REQUIRED if c not in df.columns]
    if missing:
        raise InputError(
            f"missing column(s) {', '.join(missing)} (a pose track has {', '.join(REQUIRED)})",
            where=str(p),
        )
    if len(df) == 0:
        raise InputError("pose track has no rows", where=str(p))
    return df


def _stamps(df: pd.DataFrame, p: Path) -> IntArray:
    t_text = df["t_ns"].str.strip()
    bad = np.flatnonzero(~t_text.str.fullmatch(_INT.pattern).to_numpy())
    if bad.size:
        i = int(bad[0])
        raise InputError(f"t_ns {df['t_ns'].iloc[i]!r} is not an integer", where=_where(p, i))
    try:
        t_ns = np.array([int(v) for v in t_text], dtype=np.int64)
    except OverflowError:
        raise InputError("t_ns overflows int64", where=str(p)) from None
    step = np.flatnonzero(np.diff(t_ns) <= 0)
    if step.size:
        i = int(step[0]) + 1
        raise InputError(
            f"stamps not strictly increasing (t_ns {t_ns[i - 1]} → {t_ns[i]})",
            where=_where(p, i),
        )
    return t_ns


def read_posetrack(path: Path | str) -> PoseTrack:
    """Read a pose-track CSV (spec §13.1).

    Raises:
        InputError: missing file or column, a value that is not a number, lat/lon out of range,
            negative variances, stamps not strictly increasing — with ``file:line``.
        FormatError: the file is not CSV.
    """
    p = Path(path)
    df = _frame(p)
    t_ns = _stamps(df, p)
    lat = _floats(df, "lat", p, required=True)
    lon = _floats(df, "lon", p, required=True)
    out = np.flatnonzero((np.abs(lat) > 90.0) | (np.abs(lon) > 180.0))
    if out.size:
        i = int(out[0])
        raise InputError(f"lat/lon ({lat[i]}, {lon[i]}) out of range", where=_where(p, i))
    heading = _floats(df, "heading_deg", p, required=True)
    cov = np.full((len(df), 4), np.nan)
    for j, name in enumerate(COV_COLUMNS):
        if name in df.columns:
            cov[:, j] = _floats(df, name, p, required=False)
    neg = np.flatnonzero((cov[:, [0, 2, 3]] < 0).any(axis=1))
    if neg.size:
        i = int(neg[0])
        raise InputError("negative variance in cov_xx, cov_yy or cov_hh", where=_where(p, i))
    return PoseTrack(t_ns, np.column_stack([lon, lat]), heading, cov)


def write_posetrack(track: PoseTrack, path: Path | str) -> None:
    """Write a pose-track CSV atomically; covariance columns only if some are known."""
    lon, lat = track.lonlat_wgs84[:, 0], track.lonlat_wgs84[:, 1]
    data: dict[str, object] = {
        "t_ns": track.t_ns,
        "lat": lat,
        "lon": lon,
        "heading_deg": track.heading_deg,
    }
    if np.isfinite(track.cov).any():
        for j, name in enumerate(COV_COLUMNS):
            data[name] = track.cov[:, j]
    with atomic_path(path) as tmp:
        pd.DataFrame(data).to_csv(tmp, index=False, na_rep="", float_format="%.17g")


#: The extra columns of a world's route CSV (:func:`write_route_csv`).
ROUTE_EXTRA = ("speed_limit_mps", "urban", "half_width_m", "opposite_offset_m")


def write_route_csv(route: RoutePath, frame: LocalFrame, path: Path | str, t0_ns: int) -> None:
    """A world's driven lane as a pose-track CSV (spec §13.1) with extra columns, atomically.

    ``t_ns`` is a nominal time at the speed limit, ``heading_deg`` the lane's bearing; the
    extra columns ``speed_limit_mps, urban, half_width_m, opposite_offset_m`` let
    ``lbl simulate --route`` drive it as the world meant (other readers ignore them).
    """
    xy = route.xy_enu
    ds = np.diff(arc_length(xy))
    v = np.maximum(np.nan_to_num(route.speed_limit_mps, nan=50 / 3.6), 1.0)
    t = t0_ns + np.concatenate([[0], np.cumsum(np.round(ds / v[:-1] * 1e9))]).astype(np.int64)
    d = np.gradient(xy, axis=0)
    ll = frame.to_wgs84(xy)
    df = pd.DataFrame(
        {
            "t_ns": t,
            "lat": ll[:, 1],
            "lon": ll[:, 0],
            "heading_deg": yaw_to_bearing(np.arctan2(d[:, 1], d[:, 0])),
            "speed_limit_mps": route.speed_limit_mps,
            "urban": route.urban.astype(int),
            "half_width_m": route.half_width_m,
            "opposite_offset_m": route.opposite_offset_m,
        }
    )
    with atomic_path(path) as tmp:
        df.to_csv(tmp, index=False, float_format="%.10f")


def read_route_extras(path: Path | str) -> dict[str, FloatArray]:
    """The :data:`ROUTE_EXTRA` columns a pose-track CSV has (non-numbers as NaN)."""
    p = Path(path)
    cols = pd.read_csv(p, nrows=0).columns
    wanted = [c for c in ROUTE_EXTRA if c in cols]
    if not wanted:
        return {}
    df = pd.read_csv(p, usecols=wanted)
    return {c: pd.to_numeric(df[c], errors="coerce").to_numpy(dtype=np.float64) for c in wanted}


# --- the localiser's output: the pose track with its diagnostics, metadata and GeoPackage ---


def pose_columns(result: Any) -> dict[str, Any]:
    """The pose-track columns (spec §13.1) plus the filter's diagnostics of a
    :class:`lbl.localisation.LocalisationResult`."""
    cov = result.cov
    ll = result.lonlat_wgs84
    pl = result.pred_lonlat_wgs84
    return {
        "t_ns": result.t_ns,
        "lat": ll[:, 1],
        "lon": ll[:, 0],
        "heading_deg": result.heading_deg,
        "cov_xx": cov[:, 0, 0],
        "cov_xy": cov[:, 0, 1],
        "cov_yy": cov[:, 1, 1],
        "cov_hh": cov[:, 2, 2] * (180.0 / math.pi) ** 2,
        "particles": result.particles,
        "ess": result.ess,
        "observations": result.observations,
        "gnss_used": result.gnss_used.astype(np.int8),
        "gnss_rejected": result.gnss_rejected.astype(np.int8),
        "hpl_m": result.hpl_m,
        "supported": result.supported.astype(np.int8),
        "pred_t_ns": result.pred_t_ns,
        "pred_lat": pl[:, 1],
        "pred_lon": pl[:, 0],
        "pred_heading_deg": yaw_to_bearing(result.pred_pose_enu[:, 2]),
    }


def write_poses(result: Any, path: Path, meta: dict[str, Any]) -> None:
    """The pose track as CSV (+ ``NAME.csv.meta.json``) or Parquet (metadata in the schema),
    atomically.

    Two files cannot be renamed into place as one: the CSV's sidecar records the sha256 of
    the CSV it belongs to (``csv_sha256``), so that :func:`read_poses` tells a pair a kill left
    half old, half new, or a CSV edited since."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    df = pd.DataFrame(pose_columns(result))
    if path.suffix.lower() == ".parquet":
        table = pa.Table.from_pandas(df, preserve_index=False)
        table = table.replace_schema_metadata({"lbl": json.dumps(meta, sort_keys=True)})
        with atomic_path(path) as tmp:
            pq.write_table(table, tmp)
        return
    text = df.to_csv(index=False, float_format="%.17g")
    write_csv_with_sidecar(path, text, meta, sort_keys=True, ensure_ascii=True)


def write_track_gpkg(result: Any, path: Path, meta: dict[str, Any]) -> None:
    """A GeoPackage with the track as one LineString (layer ``track``), every pose as a point
    with its attributes (layer ``poses``) and the metadata (table ``lbl_metadata``)."""
    import geopandas as gpd
    import pyogrio
    import shapely

    ll = result.lonlat_wgs84
    cols = pose_columns(result)
    points = gpd.GeoDataFrame(
        {k: v for k, v in cols.items() if k not in ("lat", "lon")},
        geometry=shapely.points(ll),
        crs="EPSG:4326",
    )
    line = shapely.linestrings(ll) if ll.shape[0] >= 2 else shapely.points(ll[:1])
    track = gpd.GeoDataFrame(
        {"drive": [meta["drive"]], "poses": [len(result)], "seed": [meta["seed"]]},
        geometry=[line],
        crs="EPSG:4326",
    )
    md = pd.DataFrame({"key": list(meta), "value": [str(v) for v in meta.values()]})
    with atomic_path(path) as tmp:
        try:
            pyogrio.write_dataframe(track, tmp, layer="track", driver="GPKG")
            pyogrio.write_dataframe(points, tmp, layer="poses", driver="GPKG")
            pyogrio.write_dataframe(md, tmp, layer="lbl_metadata", driver="GPKG")
        except (pyogrio.errors.DataSourceError, pyogrio.errors.DataLayerError, OSError) as exc:
            raise FormatError(f"cannot write the GeoPackage: {exc}", where=str(path)) from None


def read_poses(path: Path) -> tuple[PoseTrack, dict[str, NDArray[np.float64]]]:
    """A pose track (CSV or Parquet) and its diagnostic and integrity columns, if any.

    A CSV's sidecar, where there is one, is checked: if it records the sha256 of another CSV
    (edited since, or a write a kill interrupted between the two renames) a warning names it.

    Raises:
        InputError: see :func:`read_posetrack`; an unknown extension.
        FormatError: a file that is not CSV / Parquet, a sidecar that is not JSON.
    """
    suffix = path.suffix.lower()
    if suffix == ".csv":
        track = read_posetrack(path)
        _check_pose_sidecar(path)
        header = pd.read_csv(path, nrows=0).columns
        cols = [c for c in DIAGNOSTIC_COLUMNS + INTEGRITY_COLUMNS if c in header]
        df = pd.read_csv(path, usecols=cols) if cols else pd.DataFrame()
    elif suffix == ".parquet":
        track, df = _read_parquet_poses(path)
    else:
        raise UsageError(
            f"unknown pose-track extension {path.suffix!r}",
            where=str(path),
            hint="use .csv or .parquet",
        )
    extras = {
        c: df[c].to_numpy(float) for c in DIAGNOSTIC_COLUMNS + INTEGRITY_COLUMNS if c in df.columns
    }
    return track, extras


def _read_parquet_poses(path: Path) -> tuple[PoseTrack, pd.DataFrame]:
    try:
        df = pd.read_parquet(path)
    except (OSError, ValueError) as exc:
        raise FormatError(f"cannot read pose track: {exc}", where=str(path)) from None
    missing = [c for c in REQUIRED if c not in df.columns]
    if missing:
        raise InputError(f"missing column(s) {', '.join(missing)}", where=str(path))
    cov = np.column_stack(
        [
            df[c].to_numpy(float) if c in df.columns else np.full(len(df), np.nan)
            for c in COV_COLUMNS
        ]
    )
    track = PoseTrack.build(
        df["t_ns"].to_numpy(np.int64),
        np.column_stack([df["lon"].to_numpy(float), df["lat"].to_numpy(float)]),
        df["heading_deg"].to_numpy(float),
        cov,
    )
    if not np.all(np.isfinite(track.lonlat_wgs84)):
        raise InputError("non-finite lat/lon in the pose track", where=str(path))
    return track, df


def _check_pose_sidecar(path: Path) -> None:
    """Warn if the sidecar beside a pose CSV was written for another version of it."""
    side = sidecar_path(path)
    if not side.is_file():
        return
    try:
        doc = json_loads(side.read_bytes())
    except (OSError, ValueError) as exc:
        text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise FormatError(f"the metadata sidecar is not JSON: {text}", where=str(side)) from None
    if sidecar_is_stale(path, doc):
        log.warning(
            "%s: the metadata sidecar was written for another version of this pose track "
            "(edited since, or a write that was interrupted)",
            side,
        )
