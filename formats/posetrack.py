"""The pose-track CSV of spec §13.1: what ``lbl localise`` (or any other localiser) writes and
the evaluation and ``lbl compare --trajectory`` read.

Columns ``t_ns, lat, lon, heading_deg`` (int64 nanoseconds, WGS84 degrees, compass bearing in
degrees clockwise from north) and optionally ``cov_xx, cov_xy, cov_yy`` (ENU position covariance,
m²) and ``cov_hh`` (heading variance, deg²). One row per pose, stamps strictly increasing. Extra
columns are ignored. Errors name the file and the line.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from formats.io import atomic_path
from lbl.errors import FormatError, InputError
from lbl.frames import FloatArray, LocalFrame, yaw_to_bearing
from lbl.landmarks import IntArray
from lbl.markings import arc_length
from lbl.simulation.route import RoutePath

__all__ = [
    "COV_COLUMNS",
    "REQUIRED",
    "ROUTE_EXTRA",
    "PoseTrack",
    "read_posetrack",
    "read_route_extras",
    "write_posetrack",
    "write_route_csv",
]

REQUIRED = ("t_ns", "lat", "lon", "heading_deg")
COV_COLUMNS = ("cov_xx", "cov_xy", "cov_yy", "cov_hh")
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
        text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise FormatError(f"cannot read pose track: {text}", where=str(p)) from None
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
