"""Landmark records and vectorised landmark tables (spec §3).

Three kinds: PO (point: poles), DL (line of two points: dashes, arrows, stop lines) and PL
(polyline of n ≥ 2 points: solid lines). A single :class:`Landmark` is a frozen record, handy at the
edges and in tests; the hot paths work on :class:`LandmarkTable`, one per kind, which keeps all
vertices of all landmarks in one (P, 2) array with ragged offsets, so that PO and DL are plain
reshapes and PL slices.
"""

from __future__ import annotations

import enum
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lbl.errors import LblError, MapError

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


class Kind(enum.Enum):
    """Landmark kind (spec §3)."""

    PO = "PO"
    DL = "DL"
    PL = "PL"

    @property
    def min_points(self) -> int:
        """Fewest vertices a landmark of this kind has."""
        return 1 if self is Kind.PO else 2

    @property
    def max_points(self) -> int | None:
        """Most vertices a landmark of this kind has (None = unbounded)."""
        return {Kind.PO: 1, Kind.DL: 2, Kind.PL: None}[self]

    @classmethod
    def parse(cls, text: str) -> Kind:
        """Parse ``PO``/``DL``/``PL`` (case-insensitive) or the ROS codes ``0``/``1``/``2``."""
        t = str(text).strip().upper()
        codes = {"0": cls.PO, "1": cls.DL, "2": cls.PL}
        if t in codes:
            return codes[t]
        try:
            return cls(t)
        except ValueError:
            raise LblError(f"unknown landmark kind {text!r}", hint="use PO, DL or PL") from None


class Level(enum.IntEnum):
    """Processing level (spec §3): L1 measurement, L2 track, L3 map landmark."""

    MEASUREMENT = 1
    TRACK = 2
    MAP = 3


#: Subtypes that lbl knows by name; others are carried through unchanged.
SUBTYPES: dict[Kind, tuple[str, ...]] = {
    Kind.PO: ("pole", "sign", "traffic_light", "lamp", "pillar"),
    Kind.DL: ("dashed", "arrow", "stop"),
    Kind.PL: ("solid",),
}

_ATTRS = ("length", "width", "diameter", "height")


@dataclass(frozen=True, eq=False)
class Landmark:
    """One landmark of any level.

    Attributes:
        kind: PO, DL or PL.
        subtype: ``pole``, ``dashed``, ``arrow``, ``stop``, ``solid``, …
        xy: (n, 2) vertices in metres in the frame of the context (SRF, VRF or ENU).
        cov: (n, 2, 2) per-vertex covariances, m²; NaN where unknown.
        timestamp_ns: measurement time, nanoseconds on the drive clock.
        sensor: sensor name (level 1), empty otherwise.
        belief: log-likelihood ratio (levels 2–3).
        id: track/map id (levels 2–3), −1 for none.
        level: processing level.
        length, width, diameter, height: attributes in metres, NaN where unknown.
    """

    kind: Kind
    subtype: str
    xy: FloatArray
    cov: FloatArray | None = None
    timestamp_ns: int = 0
    sensor: str = ""
    belief: float = 0.0
    id: int = -1
    level: Level = Level.MEASUREMENT
    length: float = float("nan")
    width: float = float("nan")
    diameter: float = float("nan")
    height: float = float("nan")

    def __post_init__(self) -> None:
        xy = np.array(self.xy, dtype=np.float64).reshape(-1, 2)
        n = xy.shape[0]
        hi = self.kind.max_points
        if n < self.kind.min_points or (hi is not None and n > hi):
            raise LblError(f"a {self.kind.value} landmark cannot have {n} points")
        if not np.all(np.isfinite(xy)):
            raise LblError(f"{self.kind.value} landmark {self.id} has non-finite coordinates")
        cov = np.full((n, 2, 2), np.nan) if self.cov is None else np.array(self.cov, float)
        cov = cov.reshape(n, 2, 2)
        xy.setflags(write=False)
        cov.setflags(write=False)
        object.__setattr__(self, "xy", xy)
        object.__setattr__(self, "cov", cov)
        if self.kind is not Kind.PO and np.isnan(self.length):
            object.__setattr__(self, "length", polyline_length(xy))

    @property
    def covariance(self) -> FloatArray:
        """(n, 2, 2) per-vertex covariances (never None after construction)."""
        assert self.cov is not None
        return self.cov

    def with_(self, **changes: object) -> Landmark:
        """A copy with some fields replaced."""
        return replace(self, **changes)  # type: ignore[arg-type]


def polyline_length(xy: ArrayLike) -> float:
    """Length of a polyline (n, 2) in metres.

    >>> polyline_length([[0, 0], [3, 4], [3, 5]])
    6.0
    """
    p = np.asarray(xy, dtype=np.float64)
    return float(np.sum(np.hypot(*np.diff(p, axis=0).T))) if p.shape[0] > 1 else 0.0


def _frozen(a: NDArray[np.generic]) -> NDArray[np.generic]:
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class LandmarkTable:
    """All landmarks of one kind as arrays (the vectorised container of the hot paths).

    Vertices of landmark i are ``xy[offsets[i]:offsets[i+1]]``. For PO the offsets are
    ``0..N``; for DL ``0, 2, 4, …`` so that :attr:`ends` is a reshape.

    Attributes:
        kind: the one kind in this table.
        xy: (P, 2) all vertices, metres, in the frame of the context.
        cov: (P, 2, 2) per-vertex covariances, m²; NaN where unknown.
        offsets: (N + 1,) int64 vertex offsets.
        ids: (N,) int64 ids (−1 for none).
        subtype: (N,) str subtypes.
        timestamp_ns: (N,) int64.
        sensor: (N,) str sensor names ("" for none).
        belief: (N,) float LLR.
        length, width, diameter, height: (N,) float, metres, NaN where unknown.
        level: the level of every row.
    """

    kind: Kind
    xy: FloatArray
    cov: FloatArray
    offsets: IntArray
    ids: IntArray
    subtype: NDArray[np.str_]
    timestamp_ns: IntArray
    sensor: NDArray[np.str_]
    belief: FloatArray
    length: FloatArray
    width: FloatArray
    diameter: FloatArray
    height: FloatArray
    level: Level = Level.MEASUREMENT
    extra: Mapping[str, NDArray[np.generic]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = self.ids.shape[0]
        if self.offsets.shape != (n + 1,) or self.offsets[0] != 0:
            raise LblError(f"{self.kind.value} table: offsets do not match {n} rows")
        if self.offsets[-1] != self.xy.shape[0] or self.cov.shape != (self.xy.shape[0], 2, 2):
            raise LblError(f"{self.kind.value} table: vertex arrays do not match the offsets")
        counts = np.diff(self.offsets)
        hi = self.kind.max_points
        if n and (counts.min() < self.kind.min_points or (hi is not None and counts.max() > hi)):
            raise LblError(f"{self.kind.value} table: a row has the wrong number of points")
        for name in ("subtype", "timestamp_ns", "sensor", "belief", *_ATTRS):
            if getattr(self, name).shape != (n,):
                raise LblError(f"{self.kind.value} table: column {name} has the wrong length")
        for name in ("xy", "cov", "offsets", "ids", "subtype", "timestamp_ns", "sensor", "belief"):
            _frozen(getattr(self, name))
        for name in _ATTRS:
            _frozen(getattr(self, name))

    # ---- construction ---------------------------------------------------------------------

    @classmethod
    def empty(cls, kind: Kind, level: Level = Level.MEASUREMENT) -> LandmarkTable:
        """A table with no rows."""
        return cls.from_landmarks(kind, [], level=level)

    @classmethod
    def from_landmarks(
        cls, kind: Kind, landmarks: Iterable[Landmark], level: Level | None = None
    ) -> LandmarkTable:
        """Stack records of one kind into a table (records of other kinds are an error)."""
        rows = list(landmarks)
        for lm in rows:
            if lm.kind is not kind:
                raise LblError(f"a {lm.kind.value} landmark in a {kind.value} table")
        counts = np.array([lm.xy.shape[0] for lm in rows], dtype=np.int64)
        offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        xy = np.concatenate([lm.xy for lm in rows]) if rows else np.zeros((0, 2))
        cov = np.concatenate([lm.covariance for lm in rows]) if rows else np.zeros((0, 2, 2))
        lvl = level if level is not None else (rows[0].level if rows else Level.MEASUREMENT)

        def col(name: str, dtype: type | str) -> NDArray[np.generic]:
            return np.array([getattr(lm, name) for lm in rows], dtype=dtype).reshape(len(rows))

        return cls(
            kind=kind,
            xy=np.array(xy, dtype=np.float64),
            cov=np.array(cov, dtype=np.float64),
            offsets=offsets,
            ids=col("id", np.int64),  # type: ignore[arg-type]
            subtype=col("subtype", np.str_),  # type: ignore[arg-type]
            timestamp_ns=col("timestamp_ns", np.int64),  # type: ignore[arg-type]
            sensor=col("sensor", np.str_),  # type: ignore[arg-type]
            belief=col("belief", np.float64),  # type: ignore[arg-type]
            length=col("length", np.float64),  # type: ignore[arg-type]
            width=col("width", np.float64),  # type: ignore[arg-type]
            diameter=col("diameter", np.float64),  # type: ignore[arg-type]
            height=col("height", np.float64),  # type: ignore[arg-type]
            level=lvl,
        )

    # ---- access ---------------------------------------------------------------------------

    def __len__(self) -> int:
        return int(self.ids.shape[0])

    def __iter__(self) -> Iterator[Landmark]:
        for i in range(len(self)):
            yield self.row(i)

    @property
    def counts(self) -> IntArray:
        """(N,) number of vertices per landmark."""
        return np.diff(self.offsets)

    @property
    def ends(self) -> FloatArray:
        """(N, 2, 2) first and last vertex of every landmark (for DL: the two ends)."""
        return np.stack([self.xy[self.offsets[:-1]], self.xy[self.offsets[1:] - 1]], axis=1)

    @property
    def ends_cov(self) -> FloatArray:
        """(N, 2, 2, 2) covariances of the first and last vertex of every landmark."""
        return np.stack([self.cov[self.offsets[:-1]], self.cov[self.offsets[1:] - 1]], axis=1)

    @property
    def anchor(self) -> FloatArray:
        """(N, 2) one representative point per landmark: the point (PO), the midpoint of the
        two ends (DL), the vertex mean (PL)."""
        if self.kind is Kind.PL:
            sums = np.add.reduceat(self.xy, self.offsets[:-1], axis=0) if len(self) else self.xy
            return np.asarray(sums / self.counts[:, None], dtype=np.float64)
        return np.asarray(self.ends.mean(axis=1), dtype=np.float64)

    @property
    def row_of_vertex(self) -> IntArray:
        """(P,) the row each vertex belongs to."""
        return np.repeat(np.arange(len(self), dtype=np.int64), self.counts)

    def geometric_length(self) -> FloatArray:
        """(N,) length of every row's polyline, metres (0 for PO)."""
        n = len(self)
        if self.xy.shape[0] < 2:
            return np.zeros(n)
        row = self.row_of_vertex
        seg = np.hypot(*np.diff(self.xy, axis=0).T)
        same = row[:-1] == row[1:]
        return np.bincount(row[:-1][same], weights=seg[same], minlength=n).astype(np.float64)

    def vertices(self, i: int) -> FloatArray:
        """(n, 2) vertices of row i."""
        return self.xy[self.offsets[i] : self.offsets[i + 1]]

    def vertex_cov(self, i: int) -> FloatArray:
        """(n, 2, 2) covariances of row i."""
        return self.cov[self.offsets[i] : self.offsets[i + 1]]

    def row(self, i: int) -> Landmark:
        """Row i as a record."""
        return Landmark(
            kind=self.kind,
            subtype=str(self.subtype[i]),
            xy=self.vertices(i).copy(),
            cov=self.vertex_cov(i).copy(),
            timestamp_ns=int(self.timestamp_ns[i]),
            sensor=str(self.sensor[i]),
            belief=float(self.belief[i]),
            id=int(self.ids[i]),
            level=self.level,
            length=float(self.length[i]),
            width=float(self.width[i]),
            diameter=float(self.diameter[i]),
            height=float(self.height[i]),
        )

    def take(self, index: ArrayLike) -> LandmarkTable:
        """The rows at ``index`` (int indices or a boolean mask), in that order."""
        idx = np.asarray(index)
        if idx.dtype == bool:
            idx = np.flatnonzero(idx)
        idx = idx.astype(np.int64).reshape(-1)
        counts = self.counts[idx]
        offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        # the vertex rows of every taken row, in order (a ragged arange)
        vert = np.repeat(self.offsets[idx] - offsets[:-1], counts) + np.arange(offsets[-1])
        return LandmarkTable(
            kind=self.kind,
            xy=self.xy[vert].copy(),
            cov=self.cov[vert].copy(),
            offsets=offsets,
            ids=self.ids[idx].copy(),
            subtype=self.subtype[idx].copy(),
            timestamp_ns=self.timestamp_ns[idx].copy(),
            sensor=self.sensor[idx].copy(),
            belief=self.belief[idx].copy(),
            length=self.length[idx].copy(),
            width=self.width[idx].copy(),
            diameter=self.diameter[idx].copy(),
            height=self.height[idx].copy(),
            level=self.level,
            extra={k: v[idx].copy() for k, v in self.extra.items()},
        )

    def with_vertices(self, xy: ArrayLike, cov: ArrayLike | None = None) -> LandmarkTable:
        """The same rows with all vertices (and optionally covariances) replaced, e.g. after a
        frame change. ``xy`` is (P, 2), ``cov`` (P, 2, 2)."""
        new_xy = np.array(xy, dtype=np.float64).reshape(self.xy.shape)
        new_cov = self.cov.copy() if cov is None else np.array(cov, dtype=np.float64)
        return replace(self, xy=new_xy, cov=new_cov.reshape(self.cov.shape))

    def with_columns(self, **columns: ArrayLike) -> LandmarkTable:
        """The same rows with some per-row columns replaced (``ids``, ``belief``, …)."""
        changes: dict[str, object] = {k: np.array(v).copy() for k, v in columns.items()}
        return replace(self, **changes)  # type: ignore[arg-type]

    @staticmethod
    def concat(tables: Sequence[LandmarkTable]) -> LandmarkTable:
        """Stack tables of the same kind (the level of the first is kept)."""
        if not tables:
            raise LblError("nothing to concatenate")
        kind = tables[0].kind
        if any(t.kind is not kind for t in tables):
            raise LblError("cannot concatenate tables of different kinds")
        shift = np.cumsum([0] + [t.xy.shape[0] for t in tables[:-1]])
        offsets = np.concatenate(
            [[0]] + [t.offsets[1:] + s for t, s in zip(tables, shift, strict=True)]
        ).astype(np.int64)

        def cat(name: str) -> NDArray[np.generic]:
            return np.concatenate([getattr(t, name) for t in tables])

        return LandmarkTable(
            kind=kind,
            xy=cat("xy").astype(np.float64),
            cov=cat("cov").astype(np.float64),
            offsets=offsets,
            ids=cat("ids").astype(np.int64),
            subtype=cat("subtype").astype(np.str_),
            timestamp_ns=cat("timestamp_ns").astype(np.int64),
            sensor=cat("sensor").astype(np.str_),
            belief=cat("belief").astype(np.float64),
            length=cat("length").astype(np.float64),
            width=cat("width").astype(np.float64),
            diameter=cat("diameter").astype(np.float64),
            height=cat("height").astype(np.float64),
            level=tables[0].level,
        )


@dataclass(frozen=True)
class MapMetadata:
    """What every map file carries (spec §13): origin, source, creation time, versions, and
    how well the map as a whole is placed.

    ``registration_sigma_m`` is the per-axis σ, metres, of the error that the map's
    landmarks share with respect to WGS84 — all of them, or all those near one another — and
    that their covariances, which describe their errors against one another, leave out: for
    a map fused from several drives the error of the drives' mean
    (:func:`lbl.fleet.consensus_sigma`: 0.2–0.3 m for twenty GNSS-placed drives, millimetres
    for reference-placed ones); for a map of one drive placed by GNSS the receiver's σ (its
    error wanders along the drive, and every landmark in view at once shares it); 0 for a
    map placed by a reference (its share is in the localiser's systematic σ already). The
    localiser adds it to the systematic σ of every pose it reports
    (:func:`lbl.localisation.with_map_registration`), the comparison to both maps' gates.
    """

    lon0_deg: float
    lat0_deg: float
    source: str = ""
    created_utc: str = ""
    lbl_version: str = ""
    config_hash: str = ""
    seed: int | None = None
    notes: str = ""
    registration_sigma_m: float = 0.0

    def __post_init__(self) -> None:
        r = self.registration_sigma_m
        if not 0.0 <= r <= MAX_REGISTRATION_SIGMA_M:  # NaN fails too
            raise MapError(
                f"map metadata registration_sigma_m = {r} m is not in "
                f"[0, {MAX_REGISTRATION_SIGMA_M:g}]"
            )


#: Largest registration σ a map may claim, metres: a map placed worse than that is no map to
#: localise in (and its square must stay finite in every covariance).
MAX_REGISTRATION_SIGMA_M = 1000.0


#: The evidence columns of a map fused from several drives (``LandmarkTable.extra``;
#: :mod:`lbl.fleet`, docs/fleet.md).
EVIDENCE_COLUMNS = (
    "drives_in_view",
    "drives_seen",
    "first_seen_ns",
    "last_seen_ns",
    "pass_belief",
)


@dataclass(frozen=True, eq=False)
class LandmarkMap:
    """A level-3 landmark map: one table per kind in the ENU frame of ``metadata``'s origin.

    Attributes:
        tables: one :class:`LandmarkTable` per kind (missing kinds are empty).
        metadata: origin and provenance.
    """

    tables: Mapping[Kind, LandmarkTable]
    metadata: MapMetadata

    def __post_init__(self) -> None:
        full = {k: self.tables.get(k, LandmarkTable.empty(k, Level.MAP)) for k in Kind}
        for k, t in full.items():
            if t.kind is not k:
                raise LblError(f"map table for {k.value} holds {t.kind.value} landmarks")
        object.__setattr__(self, "tables", full)

    def __getitem__(self, kind: Kind) -> LandmarkTable:
        return self.tables[kind]

    def __len__(self) -> int:
        return sum(len(t) for t in self.tables.values())

    def counts(self) -> dict[str, int]:
        """Landmarks per kind, e.g. ``{"PO": 21, "DL": 310, "PL": 61}``."""
        return {k.value: len(t) for k, t in self.tables.items()}

    def all_xy(self) -> FloatArray:
        """(P, 2) every vertex of every kind, metres ENU."""
        return np.concatenate([t.xy for t in self.tables.values()])


@dataclass(frozen=True, eq=False)
class TrackArrays:
    """Level-2 tracks of one kind as plain arrays in the vehicle frame.

    Attributes:
        xy: (V, 2) vertices, metres; ``cov`` (V, 2, 2) their covariances, m².
        offsets: (n + 1,) vertex offsets of the n tracks; ``belief`` (n,) their LLR.
    """

    xy: FloatArray
    cov: FloatArray
    offsets: IntArray
    belief: FloatArray
