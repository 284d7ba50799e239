"""A procedural German road: rural stretches, towns and villages, with their markings and poles.

:func:`generate_world` lays out one road of ``length_km`` (like the dissertation's 20 km
Lehre–Braunschweig drive): it starts in a city (``city_lanes_per_direction`` lanes each way),
then alternates rural stretches with settlements — towns, and villages whose high street has no
markings at all — and ends in a town. The geometry is a chain of straights and circular arcs
joined by clothoid-like curvature ramps; the direction stays within ``max_bearing_dev_deg`` of
``heading_deg`` so that the road never crosses itself.

Markings follow the usual German rules (see :mod:`lbl.markings` for the dash presets):

* centre line: Leitlinie 6 m / 12 m outside towns, 3 m / 6 m inside; solid (Fahrstreifen-
  begrenzung) on rural curves tighter than 400 m and 10–60 m before and after rural junctions; on
  the city's four-lane stretch a solid centre and 3 m / 6 m lane dividers; none on high streets;
* solid edge lines outside towns and on the city arterial, interrupted at side-road mouths;
* junctions (side-road stubs, one side or both) every 120–350 m in town and 0.7–2 km outside,
  with a stop line on the side road; signalised town junctions also get stop lines across the
  main road's approach lanes, two arrows per approach lane and traffic-light poles;
* poles: lamp posts every 30–40 m in town (one side, sometimes both), delineator posts every
  50 m on both sides outside towns, sign posts (junction signs, town entry/exit signs, random
  others), advertising pillars.

Solid lines are stored in pieces of at most ``solid_piece_m``, as an HD map splits them. The
driven lane's centreline comes back as a :class:`~lbl.simulation.route.RoutePath` (rightmost
lane, start → end), with speed limits, the urban flag, the lane half width and the offset to
the opposite lane for ``--reverse``.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.ndimage import gaussian_filter1d

from lbl.frames import FloatArray
from lbl.landmarks import Kind, Landmark, LandmarkMap, LandmarkTable, Level, MapMetadata
from lbl.markings import DashPattern
from lbl.simulation.params import WorldParams
from lbl.simulation.route import RoutePath

__all__ = ["ZONES", "World", "generate_world"]

#: Zone kinds along the road.
ZONES = ("rural", "town", "city", "village", "high_street")
_URBAN = {"town", "city", "village", "high_street"}
_DS = 1.0
_SIDE_W = 3.0  # side-road lane width, metres


@dataclass(frozen=True, eq=False)
class World:
    """A generated world.

    Attributes:
        map: the ground-truth landmark map (ENU of its origin).
        route: the driven lane's centreline (rightmost lane, start to end).
        zone_kind: (Z,) zone kind names (see :data:`ZONES`).
        zone_range_m: (Z, 2) their [start, end] distance along the road's centre line, metres.
        junctions_m: (J,) distances of the junctions along the road's centre line, metres.
        road_s_m: (N,) distance along the road's centre line of each route vertex, metres
            (the route is offset from the centre line, so on curves its own arc length differs).
    """

    map: LandmarkMap
    route: RoutePath
    zone_kind: NDArray[np.str_]
    zone_range_m: FloatArray
    junctions_m: FloatArray
    road_s_m: FloatArray


# --------------------------------------------------------------------------------------------
# Layout: zones and the road's centre line


def _zones(p: WorldParams, rng: np.random.Generator) -> list[tuple[str, float, float]]:
    total = p.length_km * 1000.0
    out: list[tuple[str, float, float]] = []
    s = 0.0
    kind = "city"
    while s < total:
        if kind == "city":
            length = rng.uniform(*p.town_length_km) * 1000.0
        elif kind == "rural":
            length = rng.uniform(*p.rural_length_km) * 1000.0
        elif kind == "village":
            length = rng.uniform(*p.village_length_km) * 1000.0
        else:
            length = rng.uniform(*p.town_length_km) * 1000.0
        length = min(length, total - s)
        if kind == "village":
            share = rng.uniform(*p.high_street_share)
            a = s + length * (1.0 - share) / 2.0
            out += [("village", s, a), ("high_street", a, a + length * share)]
            out.append(("village", a + length * share, s + length))
        else:
            out.append((kind, s, s + length))
        s += length
        if kind == "rural":
            villages = sum(z[0] == "high_street" for z in out)
            kind = "village" if (villages == 0 or rng.random() < p.village_share) else "town"
        else:
            kind = "rural"
    return [z for z in out if z[2] - z[1] > 1e-6]


def _curvature(
    p: WorldParams, zones: list[tuple[str, float, float]], n: int, rng: np.random.Generator
) -> FloatArray:
    """Curvature κ(s) on the 1 m grid: straights and arcs with 40 m linear ramps."""
    kappa = np.zeros(n)
    theta = 0.0
    max_dev = np.radians(p.max_bearing_dev_deg)
    s = 0
    ramp = 40
    while s < n:
        z = next((k for k, a, b in zones if a <= s * _DS < b), zones[-1][0])
        urban = z in _URBAN
        straight = int(rng.uniform(80, 300) if urban else rng.uniform(200, 900))
        s += straight
        if s >= n:
            break
        radius = rng.uniform(*(p.urban_radius_m if urban else p.rural_radius_m))
        angle = rng.uniform(np.radians(10), np.radians(45 if urban else 35))
        sign = rng.choice([-1.0, 1.0])
        if abs(theta + sign * angle) > max_dev:
            sign = -sign
        if abs(theta + sign * angle) > max_dev:
            angle = max(0.0, max_dev - abs(theta)) * 0.9
        arc = max(int(radius * angle) - ramp, 0)
        k = sign / radius
        prof = np.concatenate([np.linspace(0, k, ramp), np.full(arc, k), np.linspace(k, 0, ramp)])
        end = min(n, s + prof.shape[0])
        kappa[s:end] = prof[: end - s]
        theta += float(np.sum(prof[: end - s])) * _DS
        s = end
    return kappa


@dataclass
class _Road:
    s: FloatArray
    xy: FloatArray
    normal: FloatArray
    heading: FloatArray
    zone: NDArray[np.str_]
    lanes: FloatArray  # lanes per direction (smoothed at tapers)
    width: FloatArray  # lane width


def _road(p: WorldParams, rng: np.random.Generator) -> tuple[_Road, list[tuple[str, float, float]]]:
    zones = _zones(p, rng)
    total = zones[-1][2]
    n = int(np.ceil(total / _DS)) + 1
    s = np.arange(n) * _DS
    kappa = _curvature(p, zones, n, rng)
    base = np.radians(90.0 - p.heading_deg)
    heading = base + np.concatenate([[0.0], np.cumsum(kappa[:-1] * _DS)])
    xy = np.column_stack([np.cumsum(np.cos(heading)), np.cumsum(np.sin(heading))]) * _DS
    xy -= (xy.min(axis=0) + xy.max(axis=0)) / 2.0
    normal = np.column_stack([-np.sin(heading), np.cos(heading)])
    zone = np.empty(n, dtype="<U11")
    for kind, a, b in zones:
        zone[(s >= a) & (s <= b)] = kind
    lanes = np.where(zone == "city", float(p.city_lanes_per_direction), 1.0)
    width = np.where(np.isin(zone, list(_URBAN)), p.lane_width_urban_m, p.lane_width_rural_m)
    lanes = _taper(lanes, 100.0)
    width = _taper(width, 50.0)
    road = _Road(
        np.asarray(s, dtype=np.float64),
        xy,
        normal,
        np.asarray(heading, dtype=np.float64),
        zone,
        lanes,
        width,
    )
    return road, zones


def _taper(v: FloatArray, length_m: float) -> FloatArray:
    """Linear ramps of ``length_m`` instead of steps (a moving average)."""
    k = max(1, int(length_m / _DS))
    pad = np.concatenate([np.full(k, v[0]), v, np.full(k, v[-1])])
    c = np.cumsum(np.concatenate([[0.0], pad]))
    out = (c[k:] - c[:-k]) / k
    return np.asarray(out[k // 2 : k // 2 + v.shape[0]], dtype=np.float64)


# --------------------------------------------------------------------------------------------
# Collecting landmarks


@dataclass
class _Builder:
    road: _Road
    p: WorldParams
    rows: dict[Kind, list[Landmark]] = field(default_factory=lambda: {k: [] for k in Kind})

    def at(self, s: ArrayLike, offset: ArrayLike) -> FloatArray:
        """Points at distances ``s`` along the road, ``offset`` metres left of the centre."""
        ss = np.atleast_1d(np.asarray(s, dtype=np.float64))
        off = np.asarray(offset, dtype=np.float64)
        r = self.road
        x = np.interp(ss, r.s, r.xy[:, 0]) + np.interp(ss, r.s, r.normal[:, 0]) * off
        y = np.interp(ss, r.s, r.xy[:, 1]) + np.interp(ss, r.s, r.normal[:, 1]) * off
        return np.column_stack([x, y])

    def half(self, s: FloatArray | float) -> FloatArray:
        """Carriageway half width (lanes × lane width) at ``s``."""
        ss = np.atleast_1d(np.asarray(s, dtype=np.float64))
        r = self.road
        return np.asarray(np.interp(ss, r.s, r.lanes * r.width), dtype=np.float64)

    def add(self, kind: Kind, subtype: str, xy: FloatArray, **attrs: float) -> None:
        self.rows[kind].append(
            Landmark(kind=kind, subtype=subtype, xy=xy, level=Level.MAP, **attrs)  # type: ignore[arg-type]
        )

    def solid(self, s0: float, s1: float, offset: str | float, width: float) -> None:
        """A solid line from s0 to s1 in pieces of at most ``solid_piece_m``."""
        if s1 - s0 < 2.0:
            return
        pieces = int(np.ceil((s1 - s0) / self.p.solid_piece_m))
        edges = np.linspace(s0, s1, pieces + 1)
        for a, b in itertools.pairwise(edges):
            ss = np.linspace(a, b, max(2, int(np.ceil((b - a) / 5.0)) + 1))
            self.add(Kind.PL, "solid", self.at(ss, self._off(ss, offset)), width=width)

    def dashed(self, s0: float, s1: float, offset: str | float, pattern: DashPattern) -> None:
        """Dashes from s0 to s1, phase continuous along the road."""
        whole = DashPattern(pattern.dash_m, pattern.gap_m, pattern.name, min_fraction=1.0)
        for a, c in whole.intervals(s1 - s0, phase_m=s0 % pattern.period_m) + s0:
            ss = np.array([a, c])
            self.add(
                Kind.DL, "dashed", self.at(ss, self._off(ss, offset)), width=self.p.marking_width_m
            )

    def _off(self, ss: FloatArray, offset: str | float) -> FloatArray | float:
        if offset == "left_edge":
            return self.half(ss)
        if offset == "right_edge":
            return -self.half(ss)
        if offset == "left_divider":
            return np.interp(ss, self.road.s, self.road.width)
        if offset == "right_divider":
            return -np.interp(ss, self.road.s, self.road.width)
        return float(offset)

    def pole(self, subtype: str, xy: FloatArray, diameter: float, height: float) -> None:
        self.add(Kind.PO, subtype, xy.reshape(1, 2), diameter=diameter, height=height)


def _ranges(mask: NDArray[np.bool_], s: FloatArray) -> list[tuple[float, float]]:
    """[start, end] distances of the runs where ``mask`` holds."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1
    return [(float(s[a]), float(s[b])) for a, b in zip(starts, ends, strict=True) if b > a]


# --------------------------------------------------------------------------------------------
# Junctions


@dataclass(frozen=True)
class _Junction:
    s: float
    sides: tuple[int, ...]  # +1 left, −1 right
    signalised: bool
    urban: bool


def _junctions(road: _Road, p: WorldParams, rng: np.random.Generator) -> list[_Junction]:
    out: list[_Junction] = []
    total = float(road.s[-1])
    s = 80.0
    while True:
        i = min(int(s / _DS), road.s.shape[0] - 1)
        urban = road.zone[i] in _URBAN
        s += rng.uniform(*(p.urban_junction_spacing_m if urban else p.rural_junction_spacing_m))
        if s > total - 80.0:
            break
        i = int(s / _DS)
        zone = road.zone[i]
        near_edge = np.any(road.zone[max(0, i - 60) : i + 60] != zone)
        if near_edge or np.ptp(road.lanes[max(0, i - 80) : i + 80]) > 0:
            continue
        urban = zone in _URBAN
        r = rng.random()
        sides = (1, -1) if r < 0.4 else ((1,) if r < 0.7 else (-1,))
        sig = urban and zone != "high_street" and rng.random() < p.signalised_share
        out.append(_Junction(float(s), sides, sig, urban))
    return out


def _junction(b: _Builder, j: _Junction, rng: np.random.Generator) -> None:
    p, r = b.p, b.road
    i = int(j.s / _DS)
    nrm = r.normal[i]
    half = float(b.half(j.s)[0])
    mouth = 8.0
    for side in j.sides:
        u = nrm * side  # out along the side road
        base = b.at(j.s, side * half)[0]
        left_of_u = np.array([-u[1], u[0]])
        inbound = left_of_u  # the lane driving towards the main road lies left of "out"
        # stop line across the inbound lane, 2 m from the main road's edge
        a = base + u * 2.0
        b.add(Kind.DL, "stop", np.array([a, a + inbound * _SIDE_W]), width=p.stop_line_width_m)
        # centre line of the stub
        pattern = DashPattern.URBAN
        t = np.arange(mouth, p.side_road_length_m - pattern.dash_m, pattern.period_m)
        for t0 in t:
            b.add(
                Kind.DL,
                "dashed",
                np.array([base + u * t0, base + u * (t0 + pattern.dash_m)]),
                width=p.marking_width_m,
            )
        # the side road's give-way / stop sign and, if signalised, its light
        sign_at = base + u * 3.0 + inbound * (_SIDE_W + 1.2)
        b.pole("sign", sign_at, 0.08, 2.5)
        if j.signalised:
            b.pole("traffic_light", sign_at + u * 0.5, 0.15, 4.0)
    # priority sign on both approaches of the main road
    for direction in (1, -1):
        b.pole("sign", b.at(j.s - direction * 40.0, -direction * (half + 1.5))[0], 0.08, 2.5)
    if j.signalised:
        _signals(b, j, half, mouth)


def _signals(b: _Builder, j: _Junction, half: float, mouth: float) -> None:
    """Stop lines, arrows and traffic-light poles on the main road's approaches."""
    p = b.p
    i = int(j.s / _DS)
    lanes = round(float(b.road.lanes[i]))
    w = float(b.road.width[i])
    for direction in (1, -1):  # +1 forward (lanes right of centre), −1 backward
        s_stop = j.s - direction * (mouth + 3.0)
        side = -direction
        b.add(
            Kind.DL, "stop", b.at([s_stop, s_stop], [0.0, side * half]), width=p.stop_line_width_m
        )
        for k in range(lanes):
            off = side * (k + 0.5) * w
            for back in (8.0, 28.0):
                s1 = s_stop - direction * back
                s0 = s1 - direction * p.arrow_length_m
                b.add(Kind.DL, "arrow", b.at([s0, s1], [off, off]), width=0.5)
        b.pole("traffic_light", b.at(s_stop, side * (half + 1.0))[0], 0.15, 4.0)
        b.pole(
            "traffic_light",
            b.at(s_stop + direction * (2 * mouth + 6.0), -side * (half + 1.0))[0],
            0.15,
            4.0,
        )


# --------------------------------------------------------------------------------------------
# Markings and furniture along the road


def _markings(b: _Builder, junctions: list[_Junction]) -> None:
    r, p = b.road, b.p
    s = r.s
    near_j = np.zeros(s.shape[0], dtype=bool)
    solid_centre = np.zeros(s.shape[0], dtype=bool)
    for j in junctions:
        near_j |= np.abs(s - j.s) < 8.0
        if not j.urban:
            solid_centre |= (np.abs(s - j.s) >= 10.0) & (np.abs(s - j.s) <= 60.0)
    curv = np.abs(np.gradient(np.unwrap(r.heading), s))
    tight = gaussian_filter1d((curv > 1.0 / 400.0).astype(float), 20.0) > 0.2
    rural = r.zone == "rural"
    multi = r.lanes > 1.5
    marked = r.zone != "high_street"
    solid_mask = marked & (multi | (rural & (solid_centre | tight)))
    for a, c in _ranges(solid_mask, s):
        b.solid(a, c, 0.0, p.marking_width_m)
    for zone, pattern in (("rural", DashPattern.RURAL), ("urban", DashPattern.URBAN)):
        zmask = rural if zone == "rural" else (~rural & marked)
        for a, c in _ranges(zmask & ~solid_mask, s):
            b.dashed(a, c, 0.0, pattern)
    full_multi = r.lanes > 1.99
    for side in ("left_divider", "right_divider"):
        for a, c in _ranges(full_multi, s):
            b.dashed(a, c, side, DashPattern.URBAN)
    edges = (rural | multi) & marked
    for side, sign in (("left_edge", 1), ("right_edge", -1)):
        gap = np.zeros(s.shape[0], dtype=bool)
        for j in junctions:
            if sign in j.sides:
                gap |= near_j & (np.abs(s - j.s) < 8.0)
        for a, c in _ranges(edges & ~gap, s):
            b.solid(a, c, side, p.marking_width_m)


def _rural_posts(b: _Builder, a: float, c: float, clear: Callable[[float], bool]) -> None:
    """Delineator posts on both sides, station-aligned every ``delineator_spacing_m``."""
    step = b.p.delineator_spacing_m
    for s in np.arange(np.ceil(a / step) * step, c, step):
        if clear(s):
            for sign in (1, -1):
                b.pole("pole", b.at(s, sign * (b.half(s)[0] + 1.0))[0], 0.10, 1.0)


def _town_posts(
    b: _Builder, a: float, c: float, clear: Callable[[float], bool], rng: np.random.Generator
) -> None:
    """Lamp posts every 30–40 m (one side, sometimes both) and advertising pillars."""
    p = b.p
    both = rng.random() < p.lamp_both_sides_share
    for sign in (-1, 1) if both else (-1,):
        s = a + rng.uniform(0.0, p.lamp_spacing_m[1])
        while s < c:
            if clear(s):
                b.pole("lamp", b.at(s, sign * (b.half(s)[0] + 1.5))[0], 0.20, 8.0)
            s += rng.uniform(*p.lamp_spacing_m)
    for s in rng.uniform(a, c, rng.poisson(p.pillars_per_km_urban * (c - a) / 1000.0)):
        b.pole("pillar", b.at(s, -(b.half(s)[0] + 3.0))[0], 1.2, 3.0)


def _furniture(
    b: _Builder,
    zones: list[tuple[str, float, float]],
    junctions: list[_Junction],
    rng: np.random.Generator,
) -> None:
    p = b.p
    js = np.array([j.s for j in junctions]) if junctions else np.zeros(0)

    def clear(s: float) -> bool:
        return bool(js.size == 0 or np.min(np.abs(js - s)) > 12.0)

    for kind, a, c in zones:
        if kind == "rural":
            _rural_posts(b, a, c, clear)
        else:
            _town_posts(b, a, c, clear, rng)
        rate = p.signs_per_km_rural if kind == "rural" else p.signs_per_km_urban
        for s in rng.uniform(a, c, rng.poisson(rate * (c - a) / 1000.0)):
            side = rng.choice([-1.0, 1.0])
            b.pole("sign", b.at(s, side * (b.half(s)[0] + rng.uniform(1.5, 2.5)))[0], 0.08, 2.5)
    # town entry / exit signs where settlements begin and end
    for (k0, _a0, c0), (k1, _a1, _c1) in itertools.pairwise(zones):
        if (k0 == "rural") != (k1 == "rural"):
            b.pole("sign", b.at(c0 + 5.0, -(b.half(c0)[0] + 1.5))[0], 0.08, 2.5)
            b.pole("sign", b.at(c0 - 5.0, b.half(c0)[0] + 1.5)[0], 0.08, 2.5)


# --------------------------------------------------------------------------------------------
# The driven lane


def _route(road: _Road, p: WorldParams) -> RoutePath:
    off = -(road.lanes - 0.5) * road.width
    xy = road.xy + road.normal * off[:, None]
    limit = (
        np.select(
            [road.zone == "rural", road.zone == "high_street"],
            [p.rural_limit_kmh, p.village_limit_kmh],
            p.urban_limit_kmh,
        )
        / 3.6
    )
    return RoutePath(
        xy_enu=xy,
        speed_limit_mps=np.asarray(limit, dtype=np.float64),
        urban=road.zone != "rural",
        half_width_m=road.width / 2.0,
        mapped=np.ones(xy.shape[0], dtype=bool),
        opposite_offset_m=(2.0 * road.lanes - 1.0) * road.width,
    )


def generate_world(p: WorldParams, rng: np.random.Generator, *, source: str = "") -> World:
    """Generate a road, its landmark map and its driven lane.

    Args:
        p: world parameters.
        rng: random generator (the seed is the caller's to record).
        source: text for the map metadata's ``source``.

    Returns:
        The world.
    """
    road, zones = _road(p, rng)
    b = _Builder(road, p)
    junctions = _junctions(road, p, rng)
    _markings(b, junctions)
    for j in junctions:
        _junction(b, j, rng)
    _furniture(b, zones, junctions, rng)
    tables = {}
    next_id = 1
    for kind in Kind:
        t = LandmarkTable.from_landmarks(kind, b.rows[kind], level=Level.MAP)
        n = len(t)
        tables[kind] = t.with_columns(ids=np.arange(next_id, next_id + n, dtype=np.int64))
        next_id += n
    meta = MapMetadata(
        lon0_deg=p.origin_lon_deg,
        lat0_deg=p.origin_lat_deg,
        source=source or "lbl simulate world",
        notes=(
            f"procedural German road, {road.s[-1] / 1000.0:.2f} km: "
            + ", ".join(f"{k} {a / 1000:.2f}-{c / 1000:.2f} km" for k, a, c in zones)
        ),
    )
    return World(
        map=LandmarkMap(tables, meta),
        route=_route(road, p),
        zone_kind=np.array([z[0] for z in zones]),
        zone_range_m=np.array([[z[1], z[2]] for z in zones], dtype=np.float64).reshape(-1, 2),
        junctions_m=np.array([j.s for j in junctions], dtype=np.float64),
        road_s_m=road.s.copy(),
    )
