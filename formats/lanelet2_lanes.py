"""Lanelet2 lanes for routing: centrelines and the successor graph of a Lanelet2 OSM map.

``formats.lanelet2`` imports a map's *landmarks*; this module reads its *lanes* for the
simulator (``lbl simulate``): every drivable ``type=lanelet`` relation becomes one lane (two for a
lanelet with ``one_way=no``), as plain arrays in a :class:`lbl.simulation.lanes.LaneGraph`.

* **Drivable**: ``subtype`` road, highway, play_street, bus_lane or emergency_lane, or any lanelet
  tagged ``participant:vehicle=yes``; not when ``participant:vehicle=no``.
* **Orientation**: the right bound is flipped if its ends lie nearer the left bound's opposite
  ends; the lane then runs along the left bound, reversed as a whole if the left bound would lie
  on the right of that direction (Lanelet2's convention: left is left in driving direction).
* **Centreline**: both bounds resampled to the same number of points (≤ 1 m apart) by
  relative arc length and averaged; half width = half the distance between the two points. A
  bound whose end lies more than three lane widths from its partner's (a road border that runs
  on far beyond the marking it pairs with — the Karlsruhe map has such lanelets) is first cut
  at the foot point of the partner's end.
* **Successors**: lane j follows lane i where i's end nodes (left, right) are j's start nodes
  (shared nodes, Lanelet2's topology); in a map that does not share nodes, where both bound
  ends lie within 0.3 m of j's bound starts and the directions differ by < 30°.
* **Lane changes**: lane j is a neighbour of lane i when i's left (right) bound is j's right (left)
  bound and the marking may be crossed from i's side (dashed, virtual, or the dashed side of
  solid_dashed / dashed_solid).
* **Speed limit**: a lanelet's ``speed_limit`` tag (km/h), else a ``speed_limit`` regulatory
  element whose sign is ``de274…`` (``de274_1`` = zone 30, ``de274-60`` = 60), else unknown (NaN;
  the simulator then uses its urban / rural default by the ``location`` tag).
"""

from __future__ import annotations

import re
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from lxml import etree
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from formats.xmlsafe import parse_xml
from lbl.errors import FormatError
from lbl.frames import LocalFrame
from lbl.geometry import project_onto_polyline
from lbl.markings import arc_length, as_polyline, points_at, sub_polyline
from lbl.simulation.lanes import LaneGraph

__all__ = ["DRIVABLE_SUBTYPES", "read_lanelet2_lanes"]

FloatArray = NDArray[np.float64]

DRIVABLE_SUBTYPES = ("road", "highway", "play_street", "bus_lane", "emergency_lane")
_CENTRE_STEP_M = 1.0
_JOIN_M = 0.3
_JOIN_DEG = 30.0
_LENGTH_RATIO = 3.0  # bound ends this many lane widths apart: trim
_CROSSABLE = {  # marking subtype -> may be crossed from (way-left side, way-right side)
    "dashed": (True, True),
    "solid": (False, False),
    "solid_solid": (False, False),
    "solid_dashed": (False, True),
    "dashed_solid": (True, False),
}


@dataclass
class _Osm:
    path: Path
    lonlat: dict[int, tuple[float, float]] = field(default_factory=dict)
    ways: dict[int, tuple[tuple[int, ...], dict[str, str], int]] = field(default_factory=dict)
    relations: list[tuple[int, dict[str, str], list[tuple[str, int, str]], int]] = field(
        default_factory=list
    )


def _line(el: etree._Element) -> int:
    n = getattr(el, "sourceline", None)
    return n if isinstance(n, int) else 0


def _int(path: Path, el: etree._Element, name: str) -> int:
    try:
        return int(str(el.get(name)))
    except ValueError:
        raise FormatError(
            f"<{el.tag}> has no valid integer {name!r} (got {el.get(name)!r})",
            where=f"{path}:{_line(el)}",
        ) from None


def _tags(el: etree._Element) -> dict[str, str]:
    return {str(t.get("k")): str(t.get("v")) for t in el.iterchildren("tag")}


def _parse(path: Path) -> _Osm:
    root = parse_xml(path, what="Lanelet2 OSM file").getroot()
    if root.tag != "osm":
        raise FormatError(f"not an OSM file: root element <{root.tag}>", where=f"{path}:1")
    osm = _Osm(path)
    for el in root.iterchildren():
        if not isinstance(el.tag, str) or el.get("action") == "delete":
            continue
        if el.get("visible") == "false":
            continue
        if el.tag == "node":
            try:
                lat, lon = float(str(el.get("lat"))), float(str(el.get("lon")))
            except ValueError:
                raise FormatError(
                    f"node {el.get('id')} has no valid lat/lon", where=f"{path}:{_line(el)}"
                ) from None
            osm.lonlat[_int(path, el, "id")] = (lon, lat)
        elif el.tag == "way":
            refs = tuple(_int(path, nd, "ref") for nd in el.iterchildren("nd"))
            osm.ways[_int(path, el, "id")] = (refs, _tags(el), _line(el))
        elif el.tag == "relation":
            members = [
                (str(m.get("type")), _int(path, m, "ref"), str(m.get("role")))
                for m in el.iterchildren("member")
            ]
            osm.relations.append((_int(path, el, "id"), _tags(el), members, _line(el)))
    return osm


def _kmh(text: str | None) -> float:
    if not text:
        return float("nan")
    m = re.search(r"(\d+(?:\.\d+)?)", text)
    return float(m.group(1)) if m else float("nan")


def _sign_limit(subtype: str) -> float:
    """Speed of a German speed-limit sign subtype (``de274_1`` zone 30, ``de274-60``)."""
    if subtype.startswith("de274_1"):
        return 30.0
    m = re.match(r"de274[-_](\d+)", subtype)
    return float(m.group(1)) if m else float("nan")


@dataclass
class _Lane:
    rel_id: int
    left: tuple[int, ...]
    right: tuple[int, ...]
    left_way: int
    right_way: int
    left_inverted: bool
    right_inverted: bool
    urban: bool
    limit_kmh: float
    reverse: bool = False
    centre: FloatArray = field(default_factory=lambda: np.zeros((0, 2)))
    half_width: FloatArray = field(default_factory=lambda: np.zeros(0))
    left_xy: FloatArray = field(default_factory=lambda: np.zeros((0, 2)))
    right_xy: FloatArray = field(default_factory=lambda: np.zeros((0, 2)))


def _drivable(tags: dict[str, str]) -> bool:
    vehicle = tags.get("participant:vehicle")
    if vehicle == "no":
        return False
    return vehicle == "yes" or tags.get("subtype", "road") in DRIVABLE_SUBTYPES


def _speed_limits(osm: _Osm) -> dict[int, float]:
    """Speed limit (km/h) of each speed_limit regulatory element."""
    out: dict[int, float] = {}
    for rid, tags, members, _line_no in osm.relations:
        if tags.get("type") != "regulatory_element" or tags.get("subtype") != "speed_limit":
            continue
        v = _kmh(tags.get("sign_type") or tags.get("speed_limit"))
        for mtype, ref, role in members:
            if mtype == "way" and role == "refers" and ref in osm.ways:
                v = v if np.isfinite(v) else _sign_limit(osm.ways[ref][1].get("subtype", ""))
        out[rid] = v
    return out


def _xy(osm: _Osm, refs: tuple[int, ...], enu: dict[int, FloatArray], where: str) -> FloatArray:
    try:
        return np.array([enu[r] for r in refs], dtype=np.float64)
    except KeyError as exc:
        raise FormatError(
            f"lanelet bound references missing node {exc.args[0]}", where=where
        ) from None


def _lane(
    osm: _Osm,
    rel: tuple[int, dict[str, str], list[tuple[str, int, str]], int],
    enu: dict[int, FloatArray],
    limits: dict[int, float],
) -> _Lane | None:
    rid, tags, members, line = rel
    where = f"{osm.path}:{line}"
    bounds = {
        role: ref for mtype, ref, role in members if mtype == "way" and role in ("left", "right")
    }
    if "left" not in bounds or "right" not in bounds:
        raise FormatError(f"lanelet {rid} lacks a left or right bound", where=where)
    for side in ("left", "right"):
        if bounds[side] not in osm.ways:
            raise FormatError(
                f"lanelet {rid}: {side} bound way {bounds[side]} is missing", where=where
            )
    lrefs, rrefs = osm.ways[bounds["left"]][0], osm.ways[bounds["right"]][0]
    if len(lrefs) < 2 or len(rrefs) < 2:
        return None
    lxy, rxy = _xy(osm, lrefs, enu, where), _xy(osm, rrefs, enu, where)
    same = np.hypot(*(lxy[0] - rxy[0])) + np.hypot(*(lxy[-1] - rxy[-1]))
    flipped = np.hypot(*(lxy[0] - rxy[-1])) + np.hypot(*(lxy[-1] - rxy[0]))
    r_inv = bool(flipped < same)
    if r_inv:
        rrefs, rxy = rrefs[::-1], rxy[::-1]
    limit = _kmh(tags.get("speed_limit"))
    for mtype, ref, role in members:
        if mtype == "relation" and role == "regulatory_element" and ref in limits:
            limit = limits[ref] if np.isfinite(limits[ref]) else limit
    lane = _Lane(
        rid,
        lrefs,
        rrefs,
        bounds["left"],
        bounds["right"],
        False,
        r_inv,
        tags.get("location", "urban") != "nonurban",
        limit,
    )
    _centre(lane, lxy, rxy)
    d = lane.centre[-1] - lane.centre[0]
    lmid, rmid = (
        points_at(lxy, [arc_length(lxy)[-1] / 2])[0],
        points_at(rxy, [arc_length(rxy)[-1] / 2])[0],
    )
    side = d[0] * (lmid - rmid)[1] - d[1] * (lmid - rmid)[0]
    if side < 0:  # the "left" bound lies on the right: the lanelet runs the other way
        lane = _Lane(
            rid,
            rrefs[::-1],
            lrefs[::-1],
            bounds["right"],
            bounds["left"],
            not r_inv,
            True,
            lane.urban,
            limit,
        )
        _centre(lane, rxy[::-1], lxy[::-1])
    return lane


def _trim(lxy: FloatArray, rxy: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Cut a bound that runs on far beyond its partner (a real map's quirk: a road border 100 m
    long beside a 25 m marking) back to the foot point of the partner's end."""
    width = float(np.hypot(*(lxy[0] - rxy[0])))
    for end in (-1, 0):
        gap = float(np.hypot(*(lxy[end] - rxy[end])))
        if gap <= _LENGTH_RATIO * max(width, 3.0):
            continue
        len_l, len_r = arc_length(lxy)[-1], arc_length(rxy)[-1]
        longer, shorter = (lxy, rxy) if len_l > len_r else (rxy, lxy)
        s, _f, _d = project_onto_polyline(
            shorter[end : end + 1] if end == 0 else shorter[-1:], longer
        )
        cut = (
            sub_polyline(longer, 0.0, float(s[0]))
            if end == -1
            else sub_polyline(longer, float(s[0]), float(arc_length(longer)[-1]))
        )
        lxy, rxy = (cut, rxy) if longer is lxy else (lxy, cut)
    return lxy, rxy


def _centre(lane: _Lane, lxy: FloatArray, rxy: FloatArray) -> None:
    ll, rl = as_polyline(lxy), as_polyline(rxy)
    if ll.shape[0] < 2 or rl.shape[0] < 2:
        ll = ll if ll.shape[0] > 1 else np.repeat(ll, 2, axis=0)
        rl = rl if rl.shape[0] > 1 else np.repeat(rl, 2, axis=0)
    else:
        ll, rl = _trim(ll, rl)
    len_l, len_r = float(arc_length(ll)[-1]), float(arc_length(rl)[-1])
    n = max(2, int(np.ceil(max(len_l, len_r) / _CENTRE_STEP_M)) + 1)
    u = np.linspace(0.0, 1.0, n)
    lp, rp = points_at(ll, u * len_l), points_at(rl, u * len_r)
    lane.centre = (lp + rp) / 2.0
    lane.half_width = np.hypot(*(lp - rp).T) / 2.0
    lane.left_xy, lane.right_xy = ll, rl


def _reversed(lane: _Lane) -> _Lane:
    out = _Lane(
        lane.rel_id,
        lane.right[::-1],
        lane.left[::-1],
        lane.right_way,
        lane.left_way,
        not lane.right_inverted,
        not lane.left_inverted,
        lane.urban,
        lane.limit_kmh,
        True,
    )
    out.centre = lane.centre[::-1].copy()
    out.half_width = lane.half_width[::-1].copy()
    out.left_xy, out.right_xy = lane.right_xy[::-1].copy(), lane.left_xy[::-1].copy()
    return out


def _heading(xy: FloatArray, end: bool) -> float:
    d = xy[-1] - xy[-2] if end else xy[1] - xy[0]
    return float(np.arctan2(d[1], d[0]))


def _successors(
    lanes: list[_Lane], bounds: list[tuple[FloatArray, FloatArray]]
) -> NDArray[np.int64]:
    """Lane j follows lane i if i ends where j starts: both bound nodes shared, or (a map that
    does not share its nodes) both bound ends within 0.3 m and directions within 30°."""
    starts: dict[tuple[int, int], list[int]] = defaultdict(list)
    for j, b in enumerate(lanes):
        starts[(b.left[0], b.right[0])].append(j)
    first = np.array([[lb[0], rb[0]] for lb, rb in bounds])  # (n, 2 bounds, 2)
    tree = cKDTree(first[:, 0])
    edges: set[tuple[int, int]] = set()
    for i, a in enumerate(lanes):
        cands = set(starts[(a.left[-1], a.right[-1])])
        lb, rb = bounds[i]
        for j in tree.query_ball_point(lb[-1], _JOIN_M):
            near_r = np.hypot(*(first[j, 1] - rb[-1])) < _JOIN_M
            turn = abs(
                (_heading(lanes[j].centre, False) - _heading(a.centre, True) + np.pi) % (2 * np.pi)
                - np.pi
            )
            if near_r and turn < np.radians(_JOIN_DEG):
                cands.add(int(j))
        edges |= {(i, j) for j in cands if j != i and lanes[j].rel_id != a.rel_id}
    return np.array(sorted(edges), dtype=np.int64).reshape(-1, 2)


def _neighbours(osm: _Osm, lanes: list[_Lane]) -> NDArray[np.int64]:
    by_bound: dict[tuple[int, str], list[int]] = defaultdict(list)
    for i, ln in enumerate(lanes):
        by_bound[(ln.left_way, "left")].append(i)
        by_bound[(ln.right_way, "right")].append(i)
    edges: set[tuple[int, int]] = set()
    for i, a in enumerate(lanes):
        for way, inverted, other in (
            (a.left_way, a.left_inverted, "right"),
            (a.right_way, a.right_inverted, "left"),
        ):
            sub = osm.ways[way][1].get("subtype", "")
            typ = osm.ways[way][1].get("type", "")
            # lane a lies on the way's right if the way runs with a (a's left bound), …
            a_on_right = (other == "right") != inverted
            ok = typ == "virtual" or _CROSSABLE.get(sub, (False, False))[1 if a_on_right else 0]
            if not ok:
                continue
            for j in by_bound[(way, other)]:
                if lanes[j].rel_id != a.rel_id:
                    edges.add((i, j))
    return np.array(sorted(edges), dtype=np.int64).reshape(-1, 2)


def read_lanelet2_lanes(path: Path | str, *, frame: LocalFrame | None = None) -> LaneGraph:
    """Read the drivable lanes of a Lanelet2 OSM map.

    Args:
        path: the ``.osm`` file.
        frame: the ENU frame of the result (use the landmark map's origin so that lanes and
            landmarks agree); None = the centre of the bounding box of all nodes, as
            ``formats.lanelet2`` does.

    Returns:
        The lane graph (centrelines in ENU, metres).

    Raises:
        FormatError: unreadable or unsafe XML, not OSM, a lanelet without bounds, a bound that
            references a missing way or node, or no drivable lanelet at all.
    """
    p = Path(path)
    osm = _parse(p)
    if not osm.lonlat:
        raise FormatError("the OSM file has no nodes", where=str(p))
    ids = list(osm.lonlat)
    lonlat = np.array([osm.lonlat[i] for i in ids], dtype=np.float64)
    local = frame if frame is not None else LocalFrame.around(lonlat)
    enu = dict(zip(ids, local.to_enu(lonlat), strict=True))
    limits = _speed_limits(osm)
    lanes: list[_Lane] = []
    for rel in osm.relations:
        tags = rel[1]
        if tags.get("type") != "lanelet" or not _drivable(tags):
            continue
        lane = _lane(osm, rel, enu, limits)
        if lane is None or arc_length(lane.centre)[-1] < 0.1:
            continue
        lanes.append(lane)
        if tags.get("one_way", "yes") in ("no", "false"):
            lanes.append(_reversed(lane))
    if not lanes:
        raise FormatError("the map has no drivable lanelet", where=str(p))
    counts = np.array([ln.centre.shape[0] for ln in lanes], dtype=np.int64)
    return LaneGraph(
        xy_enu=np.concatenate([ln.centre for ln in lanes]),
        offsets=np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
        half_width_m=np.concatenate([ln.half_width for ln in lanes]),
        speed_limit_mps=np.array([ln.limit_kmh / 3.6 for ln in lanes], dtype=np.float64),
        urban=np.array([ln.urban for ln in lanes], dtype=bool),
        source_id=np.array([ln.rel_id for ln in lanes], dtype=np.int64),
        reverse=np.array([ln.reverse for ln in lanes], dtype=bool),
        successors=_successors(lanes, [(ln.left_xy, ln.right_xy) for ln in lanes]),
        neighbours=_neighbours(osm, lanes),
    )
