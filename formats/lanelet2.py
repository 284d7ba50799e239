"""Lanelet2 OSM import: a public HD map as an lbl landmark map (spec §13).

Lanelet2 maps (JOSM/OSM XML, WGS84 nodes) describe road markings as linestrings ("ways") tagged
``type``/``subtype`` (Lanelet2's ``LinestringTagging.md``). The import maps them onto the three lbl
kinds:

===============================================  ============================================
Lanelet2 way                                     lbl landmarks
===============================================  ============================================
``line_thin``/``line_thick`` ``dashed``          one DL ``dashed`` per dash
``line_thin``/``line_thick`` ``solid``           one PL ``solid``
``… solid_dashed`` / ``dashed_solid``            one PL ``solid`` + DL ``dashed`` dashes, each
                                                 offset sideways from the way (see below)
``… solid_solid``                                two offset PL ``solid``
``stop_line``                                    one DL ``stop`` (first to last node)
``traffic_light`` / ``traffic_sign``             one PO ``traffic_light`` / ``sign`` at the
                                                 linestring's midpoint (polygon: centroid)
node ``type=pole|traffic_sign|traffic_light``    one PO ``pole`` / ``sign`` / ``traffic_light``
===============================================  ============================================

Everything else (curbstones, road borders, virtual lines, walls, fences, pedestrian and zebra
markings, zig-zag, bike markings, symbols, line markings without a known subtype, relations) is
ignored and counted in the :class:`Lanelet2Report`.

**Dashes.** Lanelet2 draws a dashed line as one polyline. Where the map marks single dashes with
tagged nodes (``type=start``/``begin`` … ``type=end`` along the way, Lanelet2's "individual
dashes") those dashes are used as they are. Everywhere else dashes are synthesised with
:mod:`lbl.markings` along the arc length. The pattern of a way is, in this order: the way's tags
``dash_length`` and ``gap_length`` (metres; an lbl convention, not a Lanelet2 one); the
``pattern`` argument; the German preset for the ``location`` of the lanelets the way bounds
(``nonurban`` → rural 6/12 m, ``urban`` → urban 3/6 m; Lanelet2 assumes ``urban`` when the tag is
missing, and so does this import). Consecutive dashed ways of the same type and pattern that meet
end to end at a node no third dashed way touches form one *run* and share one continuous pattern,
so the rhythm does not restart at every lanelet border. Within a run, a stretch without tagged
dashes is filled starting one gap after the last tagged dash (or at the run start, phase 0) and
ending one gap before the next tagged dash; a dash cut by the end of a stretch is kept if at least
half of it remains (``DashPattern.min_fraction``).

**Double lines.** A ``solid_dashed``/``dashed_solid`` way is the centre line of two parallel
markings. They are modelled as two lines offset by ± one line width (a gap between the two lines
equal to the line width). The side follows Lanelet2's lane-change rules (``dashed_solid``
permits changing from the left to the right of the way, so its dashed component is on the left),
not the contradicting prose of its documentation table.

**Widths and sizes.** ``line_thin`` 0.12 m and ``line_thick`` 0.25 m: the German Schmalstrich /
Breitstrich on roads other than motorways ("Andere Straßen: 0,12 m, 0,25 m", colliseum.eu
*Fahrbahnmarkierung*; VwV-StVO zu § 41 Abs. 3: Schmalstriche 10–15 cm, Breitstriche mindestens
25 cm). Stop line 0.50 m. A way's ``width`` tag overrides these. PO diameters: sign post 0.10 m,
traffic-light pole 0.20 m, other poles 0.10 m; a ``height`` tag becomes the PO height.

**Ids** are 53-bit integers hashed from the OSM element and the part (``way/43540/dash/3``), so
re-importing the same file gives the same ids and the ids survive JSON/float64 round trips. The
report maps every id back to its OSM origin. Ground truth has no covariances: they are NaN.
"""

from __future__ import annotations

import hashlib
from collections import Counter, defaultdict
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import shapely
from lxml import etree
from numpy.typing import NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from formats.io import sha256_file
from formats.xmlsafe import parse_xml
from lbl import __version__
from lbl.errors import FormatError, LblError
from lbl.frames import LocalFrame
from lbl.landmarks import Kind, Landmark, LandmarkMap, LandmarkTable, Level, MapMetadata
from lbl.markings import DashPattern, arc_length, as_polyline, offset_polyline, points_at

FloatArray = NDArray[np.float64]

#: Line widths, metres, by Lanelet2 type (a ``width`` tag overrides them).
LINE_WIDTH_M: dict[str, float] = {"line_thin": 0.12, "line_thick": 0.25}
STOP_LINE_WIDTH_M = 0.50
#: PO diameters, metres, by lbl subtype.
POLE_DIAMETER_M: dict[str, float] = {"sign": 0.10, "traffic_light": 0.20, "pole": 0.10}
#: The pattern for untagged dashed ways when neither the map nor the caller gives one.
DEFAULT_PATTERN = DashPattern.URBAN

_WAY_POLES = {"traffic_sign": "sign", "traffic_light": "traffic_light"}
_NODE_POLES = {"pole": "pole", "traffic_sign": "sign", "traffic_light": "traffic_light"}
_DASH_MARKS = {"start": 1, "begin": 1, "end": -1}
#: Double lines: (left component, right component) in the direction of the way.
_DOUBLE = {
    "solid_dashed": ("solid", "dashed"),
    "dashed_solid": ("dashed", "solid"),
    "solid_solid": ("solid", "solid"),
}
_MIN_EXPLICIT_M = 0.01


# --------------------------------------------------------------------------------------------
# Results


@dataclass(frozen=True)
class DashedRun:
    """A run of dashed line: consecutive dashed ways (or one offset component), one pattern.

    Attributes:
        way_ids: the OSM ways in run order.
        length_m: run length along the line, metres.
        pattern: the pattern used for the synthesised dashes.
        from_map: dashes taken from the map's tagged dash nodes.
        synthesised: dashes synthesised with ``pattern``.
        synthesised_span_m: total length of the stretches that were filled by synthesis, metres.
    """

    way_ids: tuple[int, ...]
    length_m: float
    pattern: DashPattern
    from_map: int
    synthesised: int
    synthesised_span_m: float


@dataclass(frozen=True)
class Lanelet2Report:
    """What an import converted and what it ignored.

    Keys of the per-way counters are ``type/subtype`` (``type`` alone when there is no subtype).

    Attributes:
        source: the file's path as given.
        sha256: hex sha256 of the file.
        frame: the local ENU frame of the map.
        nodes, ways, relations: live elements in the file.
        deleted: elements marked ``action=delete`` (or ``visible=false``), skipped.
        converted: ways that gave landmarks, per type/subtype.
        ignored: ways that gave none, per type/subtype.
        degenerate: convertible ways with too few distinct points, per type/subtype (skipped).
        ignored_nodes: tagged nodes that are neither poles nor dash marks, per ``type`` tag.
        landmarks: landmarks made, per ``KIND/subtype``.
        runs: the dashed runs, in order of their first way id.
        dash_marks: tagged dash nodes (start/begin/end) on converted dashed ways.
        dash_marks_unmatched: of those, marks without a partner that were left unused.
        poles_merged: POs merged into others by ``merge_poles_m``.
        origin: landmark id → OSM origin (``way/43540/dash/3``, ``node/17/pole/0``).
    """

    source: str
    sha256: str
    frame: LocalFrame
    nodes: int
    ways: int
    relations: int
    deleted: int
    converted: Mapping[str, int]
    ignored: Mapping[str, int]
    degenerate: Mapping[str, int]
    ignored_nodes: Mapping[str, int]
    landmarks: Mapping[str, int]
    runs: tuple[DashedRun, ...]
    dash_marks: int
    dash_marks_unmatched: int
    poles_merged: int
    origin: Mapping[int, str] = field(repr=False)

    @property
    def dashes_from_map(self) -> int:
        """Dashes taken from tagged dash nodes."""
        return sum(r.from_map for r in self.runs)

    @property
    def dashes_synthesised(self) -> int:
        """Dashes synthesised from a pattern."""
        return sum(r.synthesised for r in self.runs)

    def patterns(self) -> dict[str, int]:
        """Runs per pattern label, e.g. ``{"urban 3/6 m": 80}``."""
        return dict(Counter(r.pattern.label() for r in self.runs))

    def lines(self) -> list[str]:
        """A human-readable summary, one fact per line."""
        out = [
            f"{Path(self.source).name}: {self.nodes} nodes, {self.ways} ways, "
            f"{self.relations} relations ({self.deleted} deleted elements skipped)",
            "landmarks: " + _fmt(self.landmarks),
            "converted ways: " + _fmt(self.converted),
            "ignored ways: " + _fmt(self.ignored),
            f"dashes: {self.dashes_from_map} from the map's dash nodes, "
            f"{self.dashes_synthesised} synthesised ({_fmt(self.patterns())}) in "
            f"{len(self.runs)} runs; {self.dash_marks_unmatched} of {self.dash_marks} dash marks "
            "unmatched",
        ]
        if self.degenerate:
            out.append("degenerate ways skipped: " + _fmt(self.degenerate))
        if self.ignored_nodes:
            out.append("ignored tagged nodes: " + _fmt(self.ignored_nodes))
        if self.poles_merged:
            out.append(f"poles merged: {self.poles_merged}")
        return out


@dataclass(frozen=True)
class Lanelet2Import:
    """A Lanelet2 import: the map and its report."""

    map: LandmarkMap
    report: Lanelet2Report


def _fmt(counts: Mapping[str, int]) -> str:
    return ", ".join(f"{k} {v}" for k, v in sorted(counts.items())) or "none"


# --------------------------------------------------------------------------------------------
# Parsing


@dataclass(frozen=True)
class _Way:
    id: int
    refs: tuple[int, ...]
    tags: Mapping[str, str]
    line: int

    @property
    def key(self) -> str:
        t, s = self.tags.get("type", "(no type)"), self.tags.get("subtype")
        return f"{t}/{s}" if s else t


@dataclass
class _Osm:
    path: Path
    node_ids: list[int] = field(default_factory=list)
    lonlat: list[tuple[float, float]] = field(default_factory=list)
    node_tags: dict[int, Mapping[str, str]] = field(default_factory=dict)
    node_line: dict[int, int] = field(default_factory=dict)
    ways: list[_Way] = field(default_factory=list)
    locations: dict[int, set[str]] = field(default_factory=lambda: defaultdict(set))
    relations: int = 0
    deleted: int = 0


def _lineno(el: etree._Element) -> int:
    n = getattr(el, "sourceline", None)
    return n if isinstance(n, int) else 0


def _where(osm: _Osm | Path, el: etree._Element) -> str:
    path = osm.path if isinstance(osm, _Osm) else osm
    return f"{path}:{_lineno(el)}"


def _int_attr(osm: _Osm, el: etree._Element, name: str) -> int:
    text = el.get(name)
    try:
        return int(str(text))
    except ValueError:
        raise FormatError(
            f"<{el.tag}> has no valid integer {name!r} (got {text!r})", where=_where(osm, el)
        ) from None


def _tags(osm: _Osm, el: etree._Element) -> dict[str, str]:
    out: dict[str, str] = {}
    for t in el.iterchildren("tag"):
        k, v = t.get("k"), t.get("v")
        if k is None or v is None:
            raise FormatError("<tag> without k or v", where=_where(osm, t))
        out[k] = v
    return out


def _node(osm: _Osm, el: etree._Element) -> None:
    nid = _int_attr(osm, el, "id")
    lat, lon = el.get("lat"), el.get("lon")
    try:
        la, lo = float(str(lat)), float(str(lon))
    except ValueError:
        raise FormatError(
            f"node {nid} has no valid lat/lon (lat={lat!r}, lon={lon!r})", where=_where(osm, el)
        ) from None
    if not (np.isfinite(la) and np.isfinite(lo) and abs(la) <= 90.0 and abs(lo) <= 180.0):
        raise FormatError(
            f"node {nid} has lat/lon out of range ({la}, {lo})", where=_where(osm, el)
        )
    if nid in osm.node_line:
        raise FormatError(
            f"node {nid} is defined twice (first on line {osm.node_line[nid]})",
            where=_where(osm, el),
        )
    osm.node_ids.append(nid)
    osm.lonlat.append((lo, la))
    osm.node_line[nid] = _lineno(el)
    tags = _tags(osm, el)
    if tags:
        osm.node_tags[nid] = tags


def _way(osm: _Osm, el: etree._Element) -> None:
    wid = _int_attr(osm, el, "id")
    refs = tuple(_int_attr(osm, nd, "ref") for nd in el.iterchildren("nd"))
    osm.ways.append(_Way(wid, refs, _tags(osm, el), _lineno(el)))


def _relation(osm: _Osm, el: etree._Element) -> None:
    osm.relations += 1
    tags = _tags(osm, el)
    if tags.get("type") != "lanelet":
        return
    location = tags.get("location", "urban")
    for m in el.iterchildren("member"):
        if m.get("type") == "way" and m.get("role") in ("left", "right"):
            osm.locations[_int_attr(osm, m, "ref")].add(location)


def _parse(path: Path) -> _Osm:
    tree = parse_xml(path, what="Lanelet2 OSM file")
    root = tree.getroot()
    if root.tag != "osm":
        raise FormatError(
            f"not an OSM file: the root element is <{root.tag}>, not <osm>",
            where=_where(path, root),
        )
    osm = _Osm(path)
    handlers = {"node": _node, "way": _way, "relation": _relation}
    for el in root.iterchildren():
        handler = handlers.get(el.tag) if isinstance(el.tag, str) else None
        if handler is None:
            continue
        if el.get("action") == "delete" or el.get("visible") == "false":
            osm.deleted += 1
            continue
        handler(osm, el)
    if not osm.node_ids:
        raise FormatError("the OSM file has no nodes", where=str(path))
    known = osm.node_line
    for w in osm.ways:
        for ref in w.refs:
            if ref not in known:
                raise FormatError(
                    f"way {w.id} references node {ref}, which the file does not define "
                    "(or deletes)",
                    where=f"{path}:{w.line}",
                )
    return osm


# --------------------------------------------------------------------------------------------
# Building landmarks


def stable_id(key: str) -> int:
    """A 53-bit id hashed from an OSM origin key such as ``way/43540/dash/3``.

    >>> stable_id("way/1/solid/0") == stable_id("way/1/solid/0") < 2**53
    True
    """
    digest = hashlib.blake2b(key.encode(), digest_size=8).digest()
    return int.from_bytes(digest, "big") >> 11


@dataclass
class _Builder:
    osm: _Osm
    xy: dict[int, FloatArray]
    pattern: DashPattern | None
    dash_nodes: bool
    rows: dict[Kind, list[Landmark]] = field(default_factory=lambda: {k: [] for k in Kind})
    osm_ids: dict[Kind, list[int]] = field(default_factory=lambda: {k: [] for k in Kind})
    origin: dict[int, str] = field(default_factory=dict)
    converted: Counter[str] = field(default_factory=Counter)
    ignored: Counter[str] = field(default_factory=Counter)
    degenerate: Counter[str] = field(default_factory=Counter)
    ignored_nodes: Counter[str] = field(default_factory=Counter)
    runs: list[DashedRun] = field(default_factory=list)
    mark_nodes: set[int] = field(default_factory=set)
    unmatched: int = 0

    def add(self, key: str, osm_id: int, lm: Landmark) -> None:
        lid = stable_id(key)
        if lid in self.origin:
            raise FormatError(f"landmark id collision between {self.origin[lid]} and {key}")
        self.origin[lid] = key
        self.rows[lm.kind].append(lm.with_(id=lid, level=Level.MAP))
        self.osm_ids[lm.kind].append(osm_id)

    def way_xy(self, w: _Way) -> FloatArray:
        return np.array([self.xy[r] for r in w.refs], dtype=np.float64).reshape(-1, 2)

    def width(self, w: _Way, default: float) -> float:
        return _positive_tag(self.osm, w, "width", default)

    # ---- pattern ----------------------------------------------------------------------------

    def way_pattern(self, w: _Way) -> DashPattern:
        if "dash_length" in w.tags or "gap_length" in w.tags:
            dash = _positive_tag(self.osm, w, "dash_length", float("nan"))
            gap = _positive_tag(self.osm, w, "gap_length", float("nan"), allow_zero=True)
            try:
                return DashPattern(dash, gap, "way tags")
            except LblError as exc:
                where = f"{self.osm.path}:{w.line}"
                raise FormatError(f"way {w.id}: {exc.message}", where=where) from None
        if self.pattern is not None:
            return self.pattern
        locations = self.osm.locations.get(w.id, set())
        if locations and locations <= {"nonurban", "rural"}:
            return DashPattern.RURAL
        return DEFAULT_PATTERN

    def marks(self, w: _Way, xy: FloatArray, scale: float = 1.0) -> tuple[_Mark, ...]:
        """The way's tagged dash nodes as (arc length · scale, +1 start / −1 end, node id)."""
        if not self.dash_nodes:
            return ()
        s = arc_length(xy) * scale
        out = []
        for r, sr in zip(w.refs, s, strict=True):
            m = _DASH_MARKS.get(self.osm.node_tags.get(r, {}).get("type", ""), 0)
            if m:
                out.append((float(sr), m, r))
                self.mark_nodes.add(r)
        return tuple(out)


def _positive_tag(
    osm: _Osm, w: _Way, name: str, default: float, *, allow_zero: bool = False
) -> float:
    text = w.tags.get(name)
    if text is None:
        return default
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (np.isfinite(value) and (value > 0.0 or (allow_zero and value == 0.0))):
        raise FormatError(
            f"way {w.id} has a bad {name!r} tag {text!r}", where=f"{osm.path}:{w.line}"
        )
    return value


def _distinct(xy: FloatArray) -> FloatArray:
    return as_polyline(xy) if xy.shape[0] else xy


# ---- dashed runs ----------------------------------------------------------------------------


_Mark = tuple[float, int, int]


@dataclass(frozen=True)
class _Piece:
    """A dashed way (or offset component) prepared for run building."""

    way: _Way
    xy: FloatArray  # (n, 2) vertices, may repeat points
    marks: tuple[_Mark, ...]  # (arc length along xy, +1 start / −1 end, OSM node id)
    pattern: DashPattern
    width: float
    chainable: bool


def _runs(pieces: list[_Piece]) -> list[list[tuple[_Piece, bool]]]:
    """Group pieces into runs of (piece, reversed) in run order."""
    ends: dict[int, list[tuple[int, int]]] = defaultdict(list)
    for i, p in enumerate(pieces):
        if p.chainable:
            ends[p.way.refs[0]].append((i, 0))
            ends[p.way.refs[-1]].append((i, 1))

    def partner(i: int, end: int) -> tuple[int, int] | None:
        p = pieces[i]
        if not p.chainable:
            return None
        node = p.way.refs[0] if end == 0 else p.way.refs[-1]
        here = ends[node]
        if len(here) != 2:
            return None
        j, jend = here[0] if here[1] == (i, end) else here[1]
        q = pieces[j]
        same = q.way.tags.get("type") == p.way.tags.get("type") and q.pattern == p.pattern
        return (j, jend) if j != i and same else None

    done: set[int] = set()
    out: list[list[tuple[_Piece, bool]]] = []
    for start in sorted(range(len(pieces)), key=lambda k: pieces[k].way.id):
        if start in done:
            continue
        head, head_end, seen = start, 0, {start}
        while (nxt := partner(head, head_end)) is not None and nxt[0] not in seen:
            head, head_end = nxt[0], 1 - nxt[1]
            seen.add(head)
        run: list[tuple[_Piece, bool]] = []
        cur, rev = head, head_end == 1
        while cur not in done:
            done.add(cur)
            run.append((pieces[cur], rev))
            nxt = partner(cur, 0 if rev else 1)
            if nxt is None:
                break
            cur, rev = nxt[0], nxt[1] == 1
        out.append(run)
    return out


def _explicit(
    marks: list[tuple[float, int]], length: float
) -> tuple[list[tuple[float, float]], int]:
    """Dash intervals from (arc length, ±1) marks along a run; also the unmatched marks."""
    out: list[tuple[float, float]] = []
    unmatched, first = 0, True
    pending: float | None = None
    for s, m in marks:
        if m > 0:
            if pending is not None:  # two starts in a row: the first one has no end
                unmatched += 1
            pending = s
        elif pending is not None:
            out.append((pending, s))
            pending = None
        elif first:
            out.append((0.0, s))
        else:
            unmatched += 1
        first = False
    if pending is not None:
        out.append((pending, length))
    kept = [(a, b) for a, b in out if b - a >= _MIN_EXPLICIT_M]
    return kept, unmatched + len(out) - len(kept)


def _fill(
    explicit: list[tuple[float, float]], length: float, pattern: DashPattern
) -> tuple[list[tuple[float, float]], float]:
    """Synthesised dash intervals for the stretches of a run without explicit dashes."""
    bounds = [(0.0, False)] + [b for a, z in explicit for b in ((a, True), (z, True))]
    bounds.append((length, False))
    out: list[tuple[float, float]] = []
    span = 0.0
    for (a, left_dash), (b, right_dash) in zip(bounds[0::2], bounds[1::2], strict=True):
        lo = a + pattern.gap_m if left_dash else a
        hi = b - pattern.gap_m if right_dash else b
        if hi - lo <= 0.0:
            continue
        iv = pattern.intervals(hi - lo)
        if right_dash and not left_dash:  # lead-in before a tagged dash: lay it backwards
            iv = (hi - lo) - iv[::-1, ::-1]
        out.extend((lo + float(x), lo + float(y)) for x, y in iv)
        span += hi - lo
    return out, span


def _run_dashes(b: _Builder, run: list[tuple[_Piece, bool]]) -> None:
    xy_parts, owners = [], []  # owners: (run arc length where the way starts, way id)
    marks: dict[int, tuple[float, int]] = {}  # node → (run arc length, ±1); a joint counts once
    offset = 0.0
    for k, (piece, rev) in enumerate(run):
        xy = piece.xy[::-1] if rev else piece.xy
        length = float(arc_length(xy)[-1])
        xy_parts.append(xy[1:] if k else xy)
        owners.append((offset, piece.way.id))
        for s, m, node in piece.marks:
            if node not in marks:
                marks[node] = (offset + (length - s if rev else s), -m if rev else m)
        offset += length
    line = np.concatenate(xy_parts)
    pattern, width = run[0][0].pattern, run[0][0].width
    explicit, unmatched = _explicit(sorted(marks.values()), offset)
    synth, span = _fill(explicit, offset, pattern)
    b.unmatched += unmatched
    counters: Counter[int] = Counter()
    starts = np.array([o for o, _ in owners])
    for a, z in sorted(explicit + synth):
        wid = owners[int(np.searchsorted(starts, a, side="right")) - 1][1]
        ends = points_at(line, [a, z])
        key = f"way/{wid}/dash/{counters[wid]}"
        counters[wid] += 1
        b.add(key, wid, Landmark(Kind.DL, "dashed", ends, width=width))
    b.runs.append(
        DashedRun(
            way_ids=tuple(p.way.id for p, _ in run),
            length_m=offset,
            pattern=pattern,
            from_map=len(explicit),
            synthesised=len(synth),
            synthesised_span_m=span,
        )
    )


# ---- per way --------------------------------------------------------------------------------


def _line_way(b: _Builder, w: _Way, pieces: list[_Piece]) -> bool:
    subtype = w.tags.get("subtype", "")
    if subtype not in ("solid", "dashed", *_DOUBLE):
        return False
    width = b.width(w, LINE_WIDTH_M[w.tags["type"]])
    xy = b.way_xy(w)
    if _distinct(xy).shape[0] < 2:
        b.degenerate[w.key] += 1
        return True
    if subtype == "solid":
        b.add(f"way/{w.id}/solid/0", w.id, Landmark(Kind.PL, "solid", _distinct(xy), width=width))
    elif subtype == "dashed":
        pieces.append(_Piece(w, xy, b.marks(w, xy), b.way_pattern(w), width, True))
    else:
        _double_way(b, w, xy, width, pieces)
    b.converted[w.key] += 1
    return True


def _double_way(b: _Builder, w: _Way, xy: FloatArray, width: float, pieces: list[_Piece]) -> None:
    left, right = _DOUBLE[w.tags["subtype"]]
    centre = _distinct(xy)
    try:
        sides = [(left, offset_polyline(centre, width)), (right, offset_polyline(centre, -width))]
    except LblError as exc:
        raise FormatError(f"way {w.id}: {exc.message}", where=f"{b.osm.path}:{w.line}") from None
    n_solid = 0
    for kind, line in sides:
        if kind == "solid":
            key = f"way/{w.id}/solid/{n_solid}"
            b.add(key, w.id, Landmark(Kind.PL, "solid", line, width=width))
            n_solid += 1
        else:
            # the way's dash marks carried over by proportional arc length
            scale = float(arc_length(line)[-1] / arc_length(xy)[-1])
            marks = b.marks(w, xy, scale)
            pieces.append(_Piece(w, line, marks, b.way_pattern(w), width, False))


def _point_way(b: _Builder, w: _Way) -> bool:
    t = w.tags.get("type", "")
    xy = _distinct(b.way_xy(w))
    if xy.shape[0] == 0:
        b.degenerate[w.key] += 1
        return True
    if t == "stop_line":
        if xy.shape[0] < 2:
            b.degenerate[w.key] += 1
            return True
        width = b.width(w, STOP_LINE_WIDTH_M)
        b.add(f"way/{w.id}/stop/0", w.id, Landmark(Kind.DL, "stop", xy[[0, -1]], width=width))
    else:
        subtype = _WAY_POLES[t]
        where = f"{b.osm.path}:{w.line}"
        pole = _pole(w.tags, subtype, _anchor(w, xy), f"way {w.id}", where)
        b.add(f"way/{w.id}/pole/0", w.id, pole)
    b.converted[w.key] += 1
    return True


def _anchor(w: _Way, xy: FloatArray) -> FloatArray:
    closed = len(w.refs) > 3 and w.refs[0] == w.refs[-1]
    if closed or w.tags.get("area") == "yes":
        poly = shapely.Polygon(xy)
        if poly.is_valid and poly.area > 0.0:
            c = poly.centroid
            return np.array([c.x, c.y], dtype=np.float64)
    return np.asarray(points_at(xy, [arc_length(xy)[-1] / 2.0])[0], dtype=np.float64)


def _pole(tags: Mapping[str, str], subtype: str, xy: FloatArray, what: str, where: str) -> Landmark:
    height = float("nan")
    if "height" in tags:
        try:
            height = float(tags["height"])
        except ValueError:
            height = float("nan")
        if not (np.isfinite(height) and height >= 0.0):
            raise FormatError(f"{what} has a bad 'height' tag {tags['height']!r}", where=where)
    return Landmark(
        Kind.PO, subtype, xy.reshape(1, 2), diameter=POLE_DIAMETER_M[subtype], height=height
    )


def _ways(b: _Builder) -> None:
    pieces: list[_Piece] = []
    for w in b.osm.ways:
        t = w.tags.get("type", "")
        if t in LINE_WIDTH_M:
            handled = _line_way(b, w, pieces)
        elif t == "stop_line" or t in _WAY_POLES:
            handled = _point_way(b, w)
        else:
            handled = False
        if not handled:
            b.ignored[w.key] += 1
    for run in _runs(pieces):
        _run_dashes(b, run)


def _nodes(b: _Builder) -> None:
    for nid in b.osm.node_ids:
        tags = b.osm.node_tags.get(nid)
        if not tags or "type" not in tags:
            continue
        t = tags["type"]
        if t in _NODE_POLES:
            where = f"{b.osm.path}:{b.osm.node_line[nid]}"
            pole = _pole(tags, _NODE_POLES[t], b.xy[nid], f"node {nid}", where)
            b.add(f"node/{nid}/pole/0", nid, pole)
        elif t not in _DASH_MARKS or nid not in b.mark_nodes:
            b.ignored_nodes[t] += 1


def _merge_poles(b: _Builder, radius_m: float) -> int:
    """Merge POs closer than ``radius_m`` (e.g. a sign mounted on a traffic-light pole)."""
    rows = b.rows[Kind.PO]
    if radius_m <= 0.0 or len(rows) < 2:
        return 0
    xy = np.array([lm.xy[0] for lm in rows])
    pairs = cKDTree(xy).query_pairs(radius_m, output_type="ndarray")
    if pairs.shape[0] == 0:
        return 0
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(rows),) * 2)
    _n, label = connected_components(graph, directed=False)
    merged, ids = [], []
    groups, first = np.unique(label, return_index=True)
    for group in groups[np.argsort(first)]:  # in the order of their first pole
        index = np.flatnonzero(label == group)
        members = [rows[i] for i in index]
        osm = [b.osm_ids[Kind.PO][i] for i in index]
        if len(members) == 1:
            merged.append(members[0])
            ids.append(osm[0])
            continue
        keys = sorted(b.origin.pop(m.id) for m in members)
        subtypes = {m.subtype for m in members}
        lm = members[0].with_(
            xy=np.mean([m.xy[0] for m in members], axis=0).reshape(1, 2),
            subtype="traffic_light" if "traffic_light" in subtypes else members[0].subtype,
            diameter=max(m.diameter for m in members),
            height=float(np.nanmax([m.height for m in members]))
            if any(np.isfinite(m.height) for m in members)
            else float("nan"),
            id=stable_id("+".join(keys)),
        )
        b.origin[lm.id] = "+".join(keys)
        merged.append(lm)
        ids.append(min(osm))
    b.rows[Kind.PO], b.osm_ids[Kind.PO] = merged, ids
    return len(rows) - len(merged)


# --------------------------------------------------------------------------------------------
# Entry points


def import_lanelet2(
    path: Path | str,
    *,
    pattern: DashPattern | None = None,
    frame: LocalFrame | None = None,
    dash_nodes: bool = True,
    merge_poles_m: float = 0.0,
) -> Lanelet2Import:
    """Import a Lanelet2 OSM map as an lbl landmark map, with a report of what was converted.

    Args:
        path: the ``.osm`` file.
        pattern: dash pattern for dashed ways without their own ``dash_length``/``gap_length``
            tags; None = the German preset for the lanelets' ``location`` (urban 3/6 m unless
            ``nonurban``).
        frame: the local ENU frame of the result; None = a frame at the centre of the bounding
            box of all nodes.
        dash_nodes: use the map's tagged dash nodes (``type=start|begin|end``) as real dashes.
        merge_poles_m: merge POs closer than this, metres (0 = keep every pole).

    Returns:
        The map (level 3, ENU of ``frame``, NaN covariances) and the import report.

    Raises:
        FormatError: unreadable or unsafe XML, not OSM, a node without valid lat/lon, a way
            referencing a missing node, a bad ``width``/``dash_length``/``gap_length`` tag.
    """
    p = Path(path)
    osm = _parse(p)
    lonlat = np.array(osm.lonlat, dtype=np.float64)
    local = frame if frame is not None else LocalFrame.around(lonlat)
    enu = local.to_enu(lonlat)
    b = _Builder(osm, dict(zip(osm.node_ids, enu, strict=True)), pattern, dash_nodes)
    _ways(b)
    _nodes(b)
    merged = _merge_poles(b, merge_poles_m)
    sha = sha256_file(p)
    tables = {k: _table(k, b.rows[k], b.osm_ids[k]) for k in Kind}
    counts = Counter(f"{lm.kind.value}/{lm.subtype}" for rows in b.rows.values() for lm in rows)
    report = Lanelet2Report(
        source=str(p),
        sha256=sha,
        frame=local,
        nodes=len(osm.node_ids),
        ways=len(osm.ways),
        relations=osm.relations,
        deleted=osm.deleted,
        converted=dict(b.converted),
        ignored=dict(b.ignored),
        degenerate=dict(b.degenerate),
        ignored_nodes=dict(b.ignored_nodes),
        landmarks=dict(counts),
        runs=tuple(b.runs),
        dash_marks=len(b.mark_nodes),
        dash_marks_unmatched=b.unmatched,
        poles_merged=merged,
        origin=dict(b.origin),
    )
    meta = MapMetadata(
        lon0_deg=local.lon0_deg,
        lat0_deg=local.lat0_deg,
        source=f"{p.name} sha256:{sha}",
        lbl_version=__version__,
        notes=_notes(report, pattern),
    )
    return Lanelet2Import(LandmarkMap(tables, meta), report)


def read_lanelet2(
    path: Path | str,
    *,
    pattern: DashPattern | None = None,
    frame: LocalFrame | None = None,
    dash_nodes: bool = True,
    merge_poles_m: float = 0.0,
) -> LandmarkMap:
    """Read a Lanelet2 OSM map as an lbl landmark map (see :func:`import_lanelet2`)."""
    return import_lanelet2(
        path, pattern=pattern, frame=frame, dash_nodes=dash_nodes, merge_poles_m=merge_poles_m
    ).map


def _table(kind: Kind, rows: Iterable[Landmark], osm_ids: list[int]) -> LandmarkTable:
    table = LandmarkTable.from_landmarks(kind, rows, level=Level.MAP)
    return replace(table, extra={"osm_id": np.array(osm_ids, dtype=np.int64)})


def _notes(r: Lanelet2Report, pattern: DashPattern | None) -> str:
    given = pattern.label() if pattern is not None else "from the lanelets' location"
    return (
        f"Lanelet2 import; dashes: {r.dashes_from_map} from the map's dash nodes, "
        f"{r.dashes_synthesised} synthesised ({_fmt(r.patterns())}; pattern {given}); widths: "
        f"line_thin {LINE_WIDTH_M['line_thin']} m, line_thick {LINE_WIDTH_M['line_thick']} m, "
        f"stop_line {STOP_LINE_WIDTH_M} m; PO at traffic_light/traffic_sign midpoints; "
        "covariances NaN (ground truth)"
    )
