"""The in-memory drive: the five streams of spec §5 as typed arrays.

``formats.drive`` reads and writes it as the canonical ``NAME.drive/`` dataset; ``lbl ingest``
builds it from bags or plain files; the simulator produces it. Positions stay in WGS84 here (as
logged); algorithms move them into a :class:`~lbl.frames.LocalFrame` themselves.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from lbl.errors import InputError
from lbl.frames import FloatArray
from lbl.landmarks import IntArray, Kind, LandmarkTable, Level

WEATHER = ("dry", "wet", "rain")


def _check_lengths(stream: str, n: int, **cols: NDArray[np.generic]) -> None:
    for name, col in cols.items():
        if col.shape[0] != n:
            raise InputError(f"{stream}: column {name} has {col.shape[0]} rows, t_ns has {n}")


def _check_monotonic(stream: str, t_ns: IntArray) -> None:
    bad = np.flatnonzero(np.diff(t_ns) <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        raise InputError(
            f"{stream}: stamps not strictly increasing at row {i} (t_ns {t_ns[i - 1]} → {t_ns[i]})"
        )


@dataclass(frozen=True, eq=False)
class GnssTrack:
    """GNSS fixes (or the reference, which has the same shape).

    Attributes:
        t_ns: (N,) int64 stamps, strictly increasing.
        lonlat_wgs84: (N, 2) degrees.
        alt_m: (N,) metres, NaN where unknown.
        heading_deg: (N,) compass bearing, degrees, NaN where unknown.
        speed_mps: (N,) m/s, NaN where unknown.
        sigma_m: (N,) reported horizontal σ, metres, NaN where unknown.
    """

    t_ns: IntArray
    lonlat_wgs84: FloatArray
    alt_m: FloatArray
    heading_deg: FloatArray
    speed_mps: FloatArray
    sigma_m: FloatArray

    def __post_init__(self) -> None:
        n = self.t_ns.shape[0]
        _check_lengths(
            "gnss",
            n,
            lonlat_wgs84=self.lonlat_wgs84,
            alt_m=self.alt_m,
            heading_deg=self.heading_deg,
            speed_mps=self.speed_mps,
            sigma_m=self.sigma_m,
        )
        _check_monotonic("gnss", self.t_ns)

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    @classmethod
    def build(
        cls,
        t_ns: NDArray[np.generic],
        lonlat_wgs84: NDArray[np.generic],
        *,
        alt_m: NDArray[np.generic] | None = None,
        heading_deg: NDArray[np.generic] | None = None,
        speed_mps: NDArray[np.generic] | None = None,
        sigma_m: NDArray[np.generic] | None = None,
    ) -> GnssTrack:
        """Build with optional columns filled with NaN."""
        n = np.asarray(t_ns).shape[0]

        def opt(a: NDArray[np.generic] | None) -> FloatArray:
            return np.full(n, np.nan) if a is None else np.asarray(a, dtype=np.float64)

        return cls(
            t_ns=np.asarray(t_ns, dtype=np.int64),
            lonlat_wgs84=np.asarray(lonlat_wgs84, dtype=np.float64).reshape(n, 2),
            alt_m=opt(alt_m),
            heading_deg=opt(heading_deg),
            speed_mps=opt(speed_mps),
            sigma_m=opt(sigma_m),
        )


@dataclass(frozen=True, eq=False)
class EgoMotion:
    """Odometry in the OCCS frame (spec §2, §5).

    Attributes:
        t_ns: (N,) int64 stamps, strictly increasing.
        pose_occs: (N, 3) x, y metres and yaw radians (CCW) in OCCS.
        speed_mps: (N,) m/s, NaN where unknown.
        yaw_rate_rps: (N,) rad/s, NaN where unknown.
    """

    t_ns: IntArray
    pose_occs: FloatArray
    speed_mps: FloatArray
    yaw_rate_rps: FloatArray

    def __post_init__(self) -> None:
        n = self.t_ns.shape[0]
        _check_lengths(
            "egomotion",
            n,
            pose_occs=self.pose_occs,
            speed_mps=self.speed_mps,
            yaw_rate_rps=self.yaw_rate_rps,
        )
        _check_monotonic("egomotion", self.t_ns)

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])


@dataclass(frozen=True, eq=False)
class Detections:
    """Landmark detections of all sensors, in each sensor's SRF (level 1).

    Attributes:
        tables: one table per kind; ``timestamp_ns`` is the *reception* stamp and ``sensor`` the
            frame id. Rows are sorted by stamp.
        cycle_t_ns: (C,) reception stamps of every sensor cycle, including cycles that reported
            nothing (the TFM needs them for SPRT misses).
        cycle_sensor: (C,) sensor name of each cycle.
    """

    tables: Mapping[Kind, LandmarkTable]
    cycle_t_ns: IntArray
    cycle_sensor: NDArray[np.str_]

    def __post_init__(self) -> None:
        full = {k: self.tables.get(k, LandmarkTable.empty(k, Level.MEASUREMENT)) for k in Kind}
        object.__setattr__(self, "tables", full)
        if self.cycle_t_ns.shape != self.cycle_sensor.shape:
            raise InputError("detections: cycle stamps and sensors differ in length")

    def __len__(self) -> int:
        return sum(len(t) for t in self.tables.values())

    @classmethod
    def empty(cls) -> Detections:
        """No detections and no cycles."""
        return cls({}, np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.str_))

    def counts_by_sensor(self) -> dict[str, dict[str, int]]:
        """``{sensor: {kind: count}}`` for every sensor that reported something."""
        out: dict[str, dict[str, int]] = {}
        for kind, table in self.tables.items():
            names, counts = np.unique(table.sensor, return_counts=True)
            for name, c in zip(names, counts, strict=True):
                out.setdefault(str(name), {})[kind.value] = int(c)
        return out


@dataclass(frozen=True, eq=False)
class Drive:
    """One drive: all streams plus metadata (spec §5).

    Attributes:
        drive_id: identifier.
        gnss: single-point GNSS fixes.
        egomotion: odometry.
        reference: the high-grade reference pose (None if the log has none).
        detections: landmark detections.
        weather: ``dry``, ``wet`` or ``rain``.
        config_name: vehicle config file name the drive was logged with.
        notes: free text.
        extra: further manifest entries (provenance, seed, …).
    """

    drive_id: str
    gnss: GnssTrack
    egomotion: EgoMotion
    reference: GnssTrack | None
    detections: Detections
    weather: str = "dry"
    config_name: str = ""
    notes: str = ""
    extra: Mapping[str, object] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.weather not in WEATHER:
            raise InputError(f"unknown weather {self.weather!r}", hint="use dry, wet or rain")

    def time_span_ns(self) -> tuple[int, int]:
        """Earliest and latest stamp over all streams."""
        stamps = [self.gnss.t_ns, self.egomotion.t_ns, self.detections.cycle_t_ns]
        if self.reference is not None:
            stamps.append(self.reference.t_ns)
        nonempty = [s for s in stamps if s.size]
        if not nonempty:
            return (0, 0)
        return (int(min(s[0] for s in nonempty)), int(max(s[-1] for s in nonempty)))
