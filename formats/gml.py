"""GML 2.0 landmark maps (spec §13), the dissertation's storage format.

A map is one ``lbl:LandmarkMap`` feature collection (application schema
``formats/schemas/lbl-map.xsd``, which imports the GML 2.1.2 subset ``gml2-subset.xsd``): the
WGS84 extent in ``gml:boundedBy``, one ``gml:featureMember`` per landmark — an ``lbl:Landmark``
with its attributes and a ``gml:Point`` (PO) or ``gml:LineString`` (DL, PL) in EPSG:4326,
``gml:coordinates`` "lon,lat lon,lat …" with 9 decimals (≤ 0.11 mm) — and ``lbl:metadata``.
Covariances are per vertex, ENU m², 4 values row-major; unknown values (NaN) are left out,
NaN inside a covariance list is written ``NaN``. Other numbers are written with the shortest
repr that reads back to the same double, so attributes survive a round trip exactly.

Everything written is validated against the schema before it reaches its file; everything read
is parsed by :mod:`formats.xmlsafe` (no entities, no network) and validated before use.
"""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from lxml import etree

from formats.io import atomic_path
from formats.maps import (
    COORD_DECIMALS,
    MapBuilder,
    frame_of,
    stamp_metadata,
    table_lonlat,
)
from formats.xmlsafe import parse_xml, safe_parser
from lbl.errors import FormatError
from lbl.landmarks import Kind, LandmarkMap, LandmarkTable, MapMetadata

GML_NS = "http://www.opengis.net/gml"
LBL_NS = "urn:x-lbl:map:1"
#: Format version written to and required from ``lbl:LandmarkMap/@version``.
FORMAT_VERSION = "1"
SRS_NAME = "EPSG:4326"
_SRS_ACCEPTED = frozenset({SRS_NAME, "http://www.opengis.net/gml/srs/epsg.xml#4326"})
SCHEMA_PATH = Path(__file__).with_name("schemas") / "lbl-map.xsd"

_NSMAP = {"gml": GML_NS, "lbl": LBL_NS}
_SHORT = {f"{{{GML_NS}}}": "gml:", f"{{{LBL_NS}}}": "lbl:"}
_ATTRS = ("length", "width", "diameter", "height")


def _g(name: str) -> str:
    return f"{{{GML_NS}}}{name}"


def _l(name: str) -> str:
    return f"{{{LBL_NS}}}{name}"


@functools.cache
def map_schema() -> etree.XMLSchema:
    """The compiled lbl map schema (loaded once, offline)."""
    try:
        doc = etree.parse(str(SCHEMA_PATH), safe_parser())
        return etree.XMLSchema(doc)
    except (OSError, etree.XMLSyntaxError, etree.XMLSchemaParseError) as exc:
        raise FormatError(f"cannot load the map schema: {exc}", where=str(SCHEMA_PATH)) from None


# --------------------------------------------------------------------------------------------
# Writing


def xsd_double(value: float) -> str:
    """A float as xs:double text that reads back to the same double.

    >>> [xsd_double(v) for v in (0.1, 1e-5, float("nan"), float("-inf"))]
    ['0.1', '1e-05', 'NaN', '-INF']
    """
    v = float(value)
    if math.isnan(v):
        return "NaN"
    if math.isinf(v):
        return "INF" if v > 0 else "-INF"
    return repr(v)


def coordinates_text(lonlat_wgs84: np.ndarray[Any, Any]) -> str:
    """``gml:coordinates`` text "lon,lat lon,lat …" with 9 decimals.

    >>> coordinates_text(np.array([[8.4, 49.0], [8.5, -1e-10]]))
    '8.400000000,49.000000000 8.500000000,-0.000000000'
    """
    d = COORD_DECIMALS
    return " ".join(f"{lon:.{d}f},{lat:.{d}f}" for lon, lat in lonlat_wgs84)


def dumps_gml(lmap: LandmarkMap) -> bytes:
    """The map as a GML document (UTF-8 bytes), metadata stamped, validated against the schema.

    Raises:
        FormatError: the map holds text XML cannot carry, or (a bug) the document is invalid.
    """
    md = stamp_metadata(lmap.metadata)
    try:
        root = _build(lmap, md)
    except ValueError as exc:  # lxml refuses control characters and the like
        raise FormatError(f"map text cannot be written as XML: {exc}", where="GML") from None
    data: bytes = etree.tostring(root, xml_declaration=True, encoding="UTF-8", pretty_print=True)
    tree = etree.ElementTree(etree.fromstring(data, safe_parser()))
    _validate(tree, where="GML output")
    return data


def write_gml(lmap: LandmarkMap, path: Path | str) -> None:
    """Write a map as GML 2.0, atomically (validated before it is renamed into place)."""
    data = dumps_gml(lmap)
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def _build(lmap: LandmarkMap, md: MapMetadata) -> etree._Element:
    frame = frame_of(lmap)
    root = etree.Element(_l("LandmarkMap"), nsmap=_NSMAP)
    root.set("version", FORMAT_VERSION)
    lonlat = {k: table_lonlat(t, frame) for k, t in lmap.tables.items()}
    _bounded_by(root, np.concatenate(list(lonlat.values())))
    for kind, table in lmap.tables.items():
        for feature in _landmarks(table, lonlat[kind]):
            etree.SubElement(root, _g("featureMember")).append(feature)
    _metadata(root, md)
    return root


def _bounded_by(parent: etree._Element, lonlat: np.ndarray[Any, Any]) -> None:
    bounded = etree.SubElement(parent, _g("boundedBy"))
    if lonlat.shape[0] == 0:
        etree.SubElement(bounded, _g("null")).text = "inapplicable"
        return
    box = etree.SubElement(bounded, _g("Box"), srsName=SRS_NAME)
    corners = np.stack([lonlat.min(axis=0), lonlat.max(axis=0)])
    etree.SubElement(box, _g("coordinates")).text = coordinates_text(corners)


def _text(parent: etree._Element, name: str, text: str) -> None:
    etree.SubElement(parent, _l(name)).text = text


def _landmarks(table: LandmarkTable, lonlat: np.ndarray[Any, Any]) -> Iterator[etree._Element]:
    geometry = "Point" if table.kind is Kind.PO else "LineString"
    for i in range(len(table)):
        a, b = table.offsets[i], table.offsets[i + 1]
        el = etree.Element(_l("Landmark"))
        _text(el, "kind", table.kind.value)
        _text(el, "subtype", str(table.subtype[i]))
        if table.ids[i] >= 0:
            _text(el, "id", str(int(table.ids[i])))
        if not math.isnan(table.belief[i]):
            _text(el, "belief", xsd_double(table.belief[i]))
        _text(el, "timestampNs", str(int(table.timestamp_ns[i])))
        if table.sensor[i]:
            _text(el, "sensor", str(table.sensor[i]))
        for name in _ATTRS:
            value = float(getattr(table, name)[i])
            if not math.isnan(value):
                _text(el, name, xsd_double(value))
        prop = etree.SubElement(el, _l("geometry"))
        geom = etree.SubElement(prop, _g(geometry), srsName=SRS_NAME)
        etree.SubElement(geom, _g("coordinates")).text = coordinates_text(lonlat[a:b])
        cov = table.cov[a:b]
        if not np.all(np.isnan(cov)):
            _text(el, "covariance", " ".join(xsd_double(v) for v in cov.reshape(-1)))
        for name, values in table.extra.items():
            value = values[i].item() if isinstance(values[i], np.generic) else values[i]
            if value is not None:
                text = value if isinstance(value, str) else json.dumps(value, default=str)
                etree.SubElement(el, _l("property"), name=name).text = text
        yield el


def _metadata(parent: etree._Element, md: MapMetadata) -> None:
    el = etree.SubElement(parent, _l("metadata"))
    _text(el, "originLon", xsd_double(md.lon0_deg))
    _text(el, "originLat", xsd_double(md.lat0_deg))
    _text(el, "source", md.source)
    _text(el, "created", md.created_utc)
    _text(el, "lblVersion", md.lbl_version)
    _text(el, "configHash", md.config_hash)
    if md.seed is not None:
        _text(el, "seed", str(md.seed))
    _text(el, "notes", md.notes)
    if md.registration_sigma_m:
        _text(el, "registrationSigma", xsd_double(md.registration_sigma_m))


# --------------------------------------------------------------------------------------------
# Reading


def read_gml(path: Path | str) -> LandmarkMap:
    """Read a GML map written by :func:`write_gml` (or any document valid against its schema).

    Raises:
        FormatError: not well-formed, uses entities, does not match the schema, wrong format
            version, or a landmark whose geometry does not fit its kind (file and line named).
    """
    p = Path(path)
    tree = parse_xml(p, what="GML map")
    _validate(tree, where=str(p))
    root = tree.getroot()
    if root.get("version") != FORMAT_VERSION:
        raise FormatError(
            f"unsupported lbl GML map version {root.get('version')!r} "
            f"(this lbl reads {FORMAT_VERSION})",
            where=f"{p}:{root.sourceline}",
        )
    builder = MapBuilder()
    for member in root.iterchildren(_g("featureMember")):
        for feature in member.iterchildren(tag=etree.Element):
            if feature.tag != _l("Landmark"):
                raise FormatError(
                    f"unexpected feature {_short(str(feature.tag))}",
                    where=f"{p}:{feature.sourceline}",
                )
            _read_landmark(feature, builder, f"{p}:{feature.sourceline}")
    md_el = root.find(_l("metadata"))
    assert md_el is not None  # required by the schema
    return builder.build(_read_metadata(md_el), where=str(p))


def _short(text: str) -> str:
    for long, short in _SHORT.items():
        text = text.replace(long, short)
    return text


def _validate(tree: etree._ElementTree, *, where: str) -> None:
    schema = map_schema()
    if schema.validate(tree):
        return
    err = next(iter(schema.error_log))  # type: ignore[call-overload]
    message = _short(err.message).rstrip(".")
    raise FormatError(f"not an lbl GML map: {message}", where=f"{where}:{err.line}")


def _read_landmark(el: etree._Element, builder: MapBuilder, where: str) -> None:
    children: dict[str, etree._Element] = {}
    extra: dict[str, object] = {}
    for child in el.iterchildren(tag=etree.Element):
        name = etree.QName(child).localname
        if name == "property":
            extra[child.get("name", "")] = child.text or ""
        else:
            children[name] = child

    def text(name: str) -> str | None:
        c = children.get(name)
        return None if c is None else (c.text or "")

    def number(name: str) -> float:
        t = text(name)
        return math.nan if t is None else float(t)

    kind = Kind(text("kind"))
    lonlat = _read_geometry(children["geometry"], kind, where)
    cov_text = text("covariance")
    cov = None if cov_text is None else np.array([float(v) for v in cov_text.split()])
    id_text = text("id")
    builder.add(
        kind,
        lonlat,
        where=where,
        subtype=text("subtype") or "",
        cov=cov,
        id=-1 if id_text is None else int(id_text),
        timestamp_ns=int(text("timestampNs") or 0),
        sensor=text("sensor") or "",
        belief=number("belief"),
        length=number("length"),
        width=number("width"),
        diameter=number("diameter"),
        height=number("height"),
        extra=extra,
    )


def _read_geometry(prop: etree._Element, kind: Kind, where: str) -> np.ndarray[Any, Any]:
    geoms = list(prop.iterchildren(tag=etree.Element))
    if not geoms:
        raise FormatError(f"{kind.value} landmark without geometry", where=where)
    geom = geoms[0]
    expected = "Point" if kind is Kind.PO else "LineString"
    if geom.tag != _g(expected):
        raise FormatError(
            f"a {kind.value} landmark needs a gml:{expected}, not {_short(str(geom.tag))}",
            where=where,
        )
    srs = geom.get("srsName")
    if srs is not None and srs not in _SRS_ACCEPTED:
        raise FormatError(f"geometry in {srs!r}; lbl maps are in {SRS_NAME}", where=where)
    coords = geom.find(_g("coordinates"))
    assert coords is not None  # required by the schema
    return parse_coordinates(coords, where=where)


def parse_coordinates(el: etree._Element, *, where: str) -> np.ndarray[Any, Any]:
    """(n, 2) lon, lat of a ``gml:coordinates`` element, honouring decimal/cs/ts (z dropped)."""
    dec, cs, ts = el.get("decimal", "."), el.get("cs", ","), el.get("ts", " ")
    body = (el.text or "").strip()
    tuples = body.split() if ts.isspace() else [t.strip() for t in body.split(ts) if t.strip()]
    rows: list[tuple[float, float]] = []
    for t in tuples:
        parts = t.split() if cs.isspace() else t.split(cs)
        if dec != ".":
            parts = [v.replace(dec, ".") for v in parts]
        try:
            if len(parts) not in (2, 3):
                raise ValueError
            rows.append((float(parts[0]), float(parts[1])))
        except ValueError:
            raise FormatError(f"bad coordinate tuple {t!r}", where=where) from None
    return np.array(rows, dtype=np.float64).reshape(-1, 2)


def _read_metadata(el: etree._Element) -> dict[str, Any]:
    values = {etree.QName(c).localname: (c.text or "") for c in el.iterchildren(etree.Element)}
    seed, reg = values.get("seed"), values.get("registrationSigma")
    return {
        "lon0_deg": float(values["originLon"]),
        "lat0_deg": float(values["originLat"]),
        "source": values.get("source", ""),
        "created_utc": values.get("created", ""),
        "lbl_version": values.get("lblVersion", ""),
        "config_hash": values.get("configHash", ""),
        "seed": None if seed is None else int(seed),
        "notes": values.get("notes", ""),
        **({} if reg is None else {"registration_sigma_m": float(reg)}),
    }
