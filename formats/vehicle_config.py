"""Read and write the vehicle configuration XML (spec §4.3, dissertation App. C.4.2).

The file is parsed by the hardened parser of :mod:`formats.xmlsafe`, validated against the
shipped schema ``formats/schemas/vehicle.xsd`` and turned into the frozen dataclasses of
:mod:`lbl.config`. What XSD 1.0 cannot say (a counter-clockwise convex FOV, which limits belong to
which kind, bin counts, min ≤ max) is checked here. Every error is one :class:`ConfigError` line
naming the file, the line and the element, e.g.
``test.xml:12: element sprt: attribute P_D 1.7 not in (0, 1]``.

:func:`write_vehicle_config` writes every setting explicitly (defaults filled in), valid against
the same schema, so that ``load(write(c))`` is equivalent to ``c``.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import importlib.resources
import itertools
import math
import re
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from lxml import etree

from formats.io import atomic_path, refuse_special, sha256_file
from formats.xmlsafe import parse_xml, safe_parser
from lbl import __version__
from lbl.config import (
    AssociationConfig,
    CovarianceMode,
    ErrorModel,
    FovRule,
    GateType,
    KindConfig,
    PassCheckConfig,
    PlmConfig,
    PlMergeConfig,
    PositionUpdate,
    SensorConfig,
    SprtConfig,
    SprtParams,
    StaticLimits,
    TfmConfig,
    VehicleConfig,
    check_fov,
)
from lbl.errors import ConfigError, FormatError
from lbl.frames import Mounting
from lbl.landmarks import Kind

__all__ = [
    "FORMAT_VERSION",
    "default_vehicle_config",
    "load_vehicle_config",
    "recorded_vehicle_config",
    "schema_path",
    "vehicle_config_to_xml",
    "vehicle_schema",
    "write_vehicle_config",
]

#: The version of the file format this module reads and writes.
FORMAT_VERSION = "1"

_T = TypeVar("_T")
_XS = "{http://www.w3.org/2001/XMLSchema}"
_SCHEMA = "schemas/vehicle.xsd"


# --------------------------------------------------------------------------------------------
# How attributes map onto dataclass fields (one table serves the reader and the writer)


def _fmt_float(v: float) -> str:
    """Shortest text that reads back to exactly ``v``.

    >>> _fmt_float(3.0), _fmt_float(0.1), _fmt_float(1e-5)
    ('3', '0.1', '1e-05')
    """
    text = repr(float(v))
    return text[:-2] if text.endswith(".0") else text


def _parse_bool(text: str) -> bool:
    return text.strip() in ("true", "1")


def _fmt_bool(v: bool) -> str:
    return "true" if v else "false"


@dataclass(frozen=True)
class _Attr:
    """One XML attribute and the dataclass field it fills."""

    xml: str
    field: str
    parse: Callable[[str], Any] = float
    show: Callable[[Any], str] = _fmt_float


def _enum_attr(xml: str, name: str, enum_type: Any) -> _Attr:
    return _Attr(xml, name, lambda t: enum_type(t.strip()), lambda v: str(v.value))


def _bool_attr(xml: str, name: str) -> _Attr:
    return _Attr(xml, name, _parse_bool, _fmt_bool)


def _int_attr(xml: str, name: str) -> _Attr:
    return _Attr(xml, name, int, str)


_POSITION = (
    _Attr("x", "x"),
    _Attr("y", "y"),
    _Attr("z", "z"),
    _Attr("roll", "roll_deg"),
    _Attr("pitch", "pitch_deg"),
    _Attr("yaw", "yaw_deg"),
)
_ERROR_MODEL = {
    "lidar": (
        _Attr("sigma_d", "sigma_d_m"),
        _Attr("sigma_alpha_deg", "sigma_alpha_deg"),
        _Attr("sigma_extra", "sigma_extra_m"),
    ),
    "camera": (
        _Attr("focal_px", "focal_px"),
        _Attr("height", "height_m"),
        _Attr("sigma_px", "sigma_px"),
        _Attr("sigma_extra", "sigma_extra_m"),
    ),
}
_LIMITS = {
    Kind.PO: (
        _Attr("minDiameter", "po_min_diameter"),
        _Attr("maxDiameter", "po_max_diameter"),
    ),
    Kind.DL: (
        _Attr("minLength", "dl_min_length"),
        _Attr("maxLength", "dl_max_length"),
        _Attr("minWidth", "dl_min_width"),
        _Attr("maxWidth", "dl_max_width"),
    ),
    Kind.PL: (
        _Attr("minLength", "pl_min_length"),
        _Attr("minWidth", "pl_min_width"),
        _Attr("maxWidth", "pl_max_width"),
    ),
}
_KIND_SPRT = (
    _Attr("P_D", "p_d"),
    _Attr("P_G", "p_g"),
    _Attr("beta_NT", "beta_nt"),
    _Attr("beta_FA", "beta_fa"),
)
_BIN_LISTS = (("P_D", "p_d_bins"), ("beta_NT", "beta_nt_bins"), ("beta_FA", "beta_fa_bins"))
#: (minimum, maximum) attribute pairs that must be in order.
_ORDERED = (
    ("fMin", "fMax"),
    ("epsMin", "epsMax"),
    ("minDiameter", "maxDiameter"),
    ("minLength", "maxLength"),
    ("minWidth", "maxWidth"),
)
_SPRT = (
    _Attr("alpha", "alpha"),
    _Attr("beta", "beta"),
    _Attr("l0", "l0_from_rates", lambda t: t.strip() == "rates", lambda v: "rates" if v else "1"),
    _Attr("llrMaxFactor", "llr_max_factor"),
    _bool_attr("distanceDependent", "distance_dependent"),
)
_ASSOCIATION = (
    _enum_attr("gate", "gate", GateType),
    _Attr("P_G", "p_g"),
    _Attr("rectX", "rect_lx_m"),
    _Attr("rectY", "rect_ly_m"),
    _enum_attr("covariance", "covariance", CovarianceMode),
    _bool_attr("optimal", "optimal"),
    _Attr("plGate", "pl_gate_m"),
    _Attr("plWidthGate", "pl_width_gate_m"),
)
_TFM = (
    _Attr("horizon", "horizon_x_m"),
    _Attr("rdpTolerance", "rdp_tolerance_m"),
    _enum_attr("missRule", "miss_rule", FovRule),
)
_TFM_UPDATE = (
    _enum_attr("PO", "update_po", PositionUpdate),
    _enum_attr("DL", "update_dl", PositionUpdate),
    _enum_attr("PL", "update_pl", PositionUpdate),
    _Attr("exponentialAlpha", "exponential_alpha"),
)
_TFM_NOISE = (
    _Attr("sigmaPerMetre", "q_sigma_m_per_m"),
    _Attr("degPerDegree", "q_deg_per_deg"),
)
_TFM_PL_MERGE = (
    _bool_attr("enabled", "enabled"),
    _Attr("maxGap", "max_gap_m"),
    _Attr("maxAngleDeg", "max_angle_deg"),
    _Attr("maxLateral", "max_lateral_m"),
    _Attr("maxOffset", "max_offset_m"),
    _Attr("tangent", "tangent_m"),
    _Attr("minLength", "min_length_m"),
    _Attr("chainMaxAngleDeg", "chain_max_angle_deg"),
    _Attr("maxWidthDiff", "max_width_diff_m"),
)
_TFM_PASS_CHECK = (
    _bool_attr("enabled", "enabled"),
    _int_attr("minVisits", "min_visits"),
    _int_attr("minConfirmed", "min_confirmed"),
    _Attr("minShare", "min_share"),
    _Attr("visitGap", "visit_gap_s"),
    _Attr("minInFov", "min_in_fov_s"),
    _Attr("plMaxLength", "pl_max_length_m"),
)
_PLM = (
    _int_attr("fMin", "f_min"),
    _int_attr("fMax", "f_max"),
    _Attr("epsMin", "eps_min_m"),
    _Attr("epsMax", "eps_max_m"),
    _Attr("kappa", "kappa"),
    _Attr("smoothingAlpha", "smoothing_alpha"),
    _Attr("nu", "nu"),
    _Attr("s0", "s0_m"),
    _Attr("kS", "k_s"),
    _Attr("psi0Deg", "psi0_deg"),
    _Attr("kPsi", "k_psi"),
    _Attr("initHeadingSigmaDeg", "init_heading_sigma_deg"),
    _Attr("mapRadius", "map_radius_m"),
    _Attr("sampler", "sampler", lambda t: t.strip(), str),
    _Attr("rate", "rate_hz"),
    _bool_attr("beliefWeighting", "belief_weighting"),
)


# --------------------------------------------------------------------------------------------
# The schema


def schema_path() -> Path:
    """Where the vehicle-config XSD is installed."""
    return Path(str(importlib.resources.files("formats").joinpath(_SCHEMA)))


@functools.cache
def _schema_doc() -> etree._ElementTree:
    return etree.ElementTree(etree.fromstring(schema_path().read_bytes(), safe_parser()))


@functools.cache
def vehicle_schema() -> etree.XMLSchema:
    """The compiled vehicle-config schema (cached)."""
    return etree.XMLSchema(_schema_doc())


def _range_of(types: Mapping[str | None, etree._Element], name: str | None) -> str | None:
    """The interval a named simple type allows, as text (``[0, ∞)``), or None if unbounded."""
    bounds: dict[str, tuple[str, bool]] = {}
    st = types.get(name)
    while st is not None and (r := st.find(f"{_XS}restriction")) is not None:
        item = r.find(f"{_XS}simpleType/{_XS}list")
        if item is not None:
            return _range_of(types, item.get("itemType"))
        for facet in r:
            tag = etree.QName(facet).localname
            if tag[3:] in ("Inclusive", "Exclusive"):  # the derived type's facet wins
                bounds.setdefault(tag[:3], (str(facet.get("value")), tag.endswith("Inclusive")))
        st = types.get(r.get("base"))
    if not bounds:
        return None
    lo, hi = bounds.get("min"), bounds.get("max")
    left = (("[" if lo[1] else "(") + lo[0]) if lo else "(−∞"
    right = (hi[0] + ("]" if hi[1] else ")")) if hi else "∞)"
    return f"{left}, {right}"


@functools.cache
def _simple_types() -> Mapping[str | None, etree._Element]:
    return {st.get("name"): st for st in _schema_doc().getroot().iterfind(f"{_XS}simpleType")}


@functools.cache
def _attribute_types() -> Mapping[tuple[str, str], str]:
    """(element, attribute) → the attribute's type name in the XSD.

    Pairs whose attribute has different types in different places are left out.
    """
    seen: dict[tuple[str, str], str | None] = {}
    for att in _schema_doc().getroot().iter(f"{_XS}attribute"):
        owner = next(a for a in att.iterancestors(f"{_XS}element") if a.get("name"))
        key = (str(owner.get("name")), str(att.get("name")))
        tname = str(att.get("type"))
        seen[key] = tname if seen.get(key, tname) == tname else None
    return {key: t for key, t in seen.items() if t is not None}


def _attribute_range(el: str, att: str) -> str | None:
    """The allowed range of an attribute as text, e.g. ``(0, 1]``, read from the XSD."""
    return _range_of(_simple_types(), _attribute_types().get((el, att)))


# --------------------------------------------------------------------------------------------
# Error messages


_CONSTRAINTS = {"sensorNameKey": "sensor name", "sensorIdUnique": "sensor id", "uniqueKind": "kind"}
_TYPE_WORDS = {
    "xs:boolean": "true or false",
    "xs:nonNegativeInteger": "a whole number ≥ 0",
    "xs:positiveInteger": "a whole number ≥ 1",
}


def _describe(el: str, att: str, value: str, rest: str) -> str:
    facet = re.match(r"\[facet '(\w+)'\] The value '[^']*' (.*)", rest)
    kind = facet.group(1) if facet else ""
    tname = _attribute_types().get((el, att), "")
    if kind.startswith(("min", "max")) and kind.endswith(("Inclusive", "Exclusive")):
        span = _attribute_range(el, att)
        if span:
            return f"attribute {att} {value} not in {span}"
    if kind == "pattern":
        if tname == "sensorName":
            return f"attribute {att} {value!r} is not a valid name (letters, digits, _ . / -)"
        return f"attribute {att} {value!r} is not a finite number"
    if kind == "enumeration":
        options = re.findall(r"'([^']*)'", rest.split("set", 1)[-1])
        return f"attribute {att} {value!r} is not one of {', '.join(options)}"
    if kind == "minLength":
        if tname.endswith("List"):
            return f"attribute {att} {value!r} has too few values"
        return f"attribute {att} must not be empty"
    if facet:
        return f"attribute {att} {value!r} {facet.group(2).rstrip('.')}"
    return f"attribute {att} {value!r}: {rest.rstrip('.')}"


def _friendly(message: str) -> str:
    """Turn one libxml2 schema message into ``element E: what is wrong``."""
    m = re.match(r"Element '([^']+)'(?:, attribute '([^']+)')?: (.*)", message, re.S)
    if not m:
        return message.rstrip(".")
    el, att, rest = m.group(1), m.group(2), m.group(3).strip()
    el = etree.QName(el).localname if el.startswith("{") else el
    if att:
        value = re.search(r"The value '([^']*)'|^'([^']*)' is not a valid value", rest)
        if "is not allowed" in rest:
            return f"element {el}: unknown attribute {att}"
        if "fixed value constraint" in rest:
            return f"element {el}: attribute {att}: only format version {FORMAT_VERSION} is known"
        typed = re.match(r"'([^']*)' is not a valid value of the \w+ type '([^']+)'", rest)
        if typed and typed.group(2) in _TYPE_WORDS:
            return (
                f"element {el}: attribute {att} {typed.group(1)!r} is not "
                + (_TYPE_WORDS[typed.group(2)])
            )
        if typed:
            span = _attribute_range(el, att)
            what = f"a number in {span}" if span else "a number"
            return f"element {el}: attribute {att} {typed.group(1)!r} is not {what}"
        text = value.group(1) or value.group(2) if value else ""
        return f"element {el}: {_describe(el, att, text or '', rest)}"
    if el == "fov" and rest.startswith("Missing child element"):
        return "element fov: a field of view needs at least 3 points"
    return f"element {el}: {_element_problem(rest)}"


def _element_problem(rest: str) -> str:
    expected = re.search(r"Expected is (?:one of )?\( ?(.*?) ?\)", rest)
    wanted = " or ".join(x.strip() for x in expected.group(1).split(",")) if expected else ""
    if m := re.match(r"The attribute '([^']+)' is required but missing", rest):
        return f"attribute {m.group(1)} is required but missing"
    if rest.startswith("This element is not expected"):
        return "not expected here" + (f" (expected {wanted})" if wanted else "")
    if rest.startswith("Missing child element"):
        return f"missing child element {wanted}" if wanted else "missing child elements"
    if m := re.match(r"Duplicate key-sequence \[(.*?)\] in \w+ identity-constraint '(\w+)'", rest):
        return f"duplicate {_CONSTRAINTS.get(m.group(2), m.group(2))} {m.group(1)}"
    if m := re.match(r"'([^']*)' is not a valid value of the \w+ type '([^']+)'", rest):
        return f"value {m.group(1)!r} is not {_TYPE_WORDS.get(m.group(2), m.group(2))}"
    if "Character content" in rest:
        return "text is not allowed here"
    return rest.rstrip(".")


# --------------------------------------------------------------------------------------------
# Reading


class _Reader:
    """Builds the dataclasses from a validated tree; every failure names file, line, element."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def fail(self, el: etree._Element, message: str, hint: str | None = None) -> ConfigError:
        tag = etree.QName(el).localname
        where = f"{self.path}:{_start_line(self.path, _line(el), tag)}"
        return ConfigError(f"element {tag}: {message}", where=where, hint=hint)

    def build(self, el: etree._Element, cls: Callable[..., _T], **kwargs: Any) -> _T:
        try:
            return cls(**kwargs)
        except ConfigError as exc:
            raise self.fail(el, exc.message, exc.hint) from None

    @staticmethod
    def values(el: etree._Element | None, table: Iterable[_Attr]) -> dict[str, Any]:
        if el is None:
            return {}
        return {a.field: a.parse(str(el.get(a.xml))) for a in table if el.get(a.xml) is not None}

    def vehicle(self, root: etree._Element) -> VehicleConfig:
        seed_el = root.find("seed")
        tfm_el = root.find("tfm")
        tfm_kw = self.values(tfm_el, _TFM)
        if tfm_el is not None:
            tfm_kw |= self.values(tfm_el.find("positionUpdate"), _TFM_UPDATE)
            tfm_kw |= self.values(tfm_el.find("motionNoise"), _TFM_NOISE)
            merge_el = tfm_el.find("plMerge")
            if merge_el is not None:
                tfm_kw["pl_merge"] = self.build(
                    merge_el, PlMergeConfig, **self.values(merge_el, _TFM_PL_MERGE)
                )
            check_el = tfm_el.find("passCheck")
            if check_el is not None:
                tfm_kw["pass_check"] = self.build(
                    check_el, PassCheckConfig, **self.values(check_el, _TFM_PASS_CHECK)
                )
        plm_kw = self.values(root.find("plm"), _PLM)
        self.check_order(root.find("plm"), _PLM, PlmConfig(), plm_kw)
        sections: dict[str, Any] = {}
        for tag, cls, kw in (
            ("sprt", SprtConfig, self.values(root.find("sprt"), _SPRT)),
            ("association", AssociationConfig, self.values(root.find("association"), _ASSOCIATION)),
            ("tfm", TfmConfig, tfm_kw),
            ("plm", PlmConfig, plm_kw),
        ):
            el = root.find(tag)
            sections[tag] = self.build(el if el is not None else root, cls, **kw)
        return self.build(
            root,
            VehicleConfig,
            name=root.get("name") or self.path.stem,
            sensors=tuple(self.sensor(s) for s in root.iterfind("sensor")),
            seed=int(seed_el.text or 0) if seed_el is not None else 0,
            **sections,
        )

    def sensor(self, el: etree._Element) -> SensorConfig:
        name = str(el.get("name")).strip()
        pos_el, fov_el, em_el = el.find("position"), el.find("fov"), el.find("errorModel")
        assert pos_el is not None and fov_el is not None and em_el is not None  # the XSD says so
        mounting = self.build(pos_el, Mounting, **self.values(pos_el, _POSITION))
        fov = np.array(
            [[float(str(p.get("x"))), float(str(p.get("y")))] for p in fov_el.iterfind("point")]
        )
        self.build(fov_el, check_fov, name=name, fov=fov)
        error_model = self.error_model(em_el, mounting)
        kinds: dict[Kind, KindConfig] = {}
        limits: dict[str, float] = {}
        for kind_el in el.iterfind("landmarks/kind"):
            kind = Kind(str(kind_el.get("name")).strip())
            kinds[kind] = KindConfig(kind, self.sprt_params(kind_el))
            limits |= self.limits(kind_el, kind)
        limits_el = el.find("landmarks")
        return self.build(
            el,
            SensorConfig,
            id=int(str(el.get("id"))),
            name=name,
            latency_s=float(el.get("latency", "0")),
            rate_hz=float(str(el.get("rate"))),
            mounting=mounting,
            fov_vrf=fov,
            error_model=error_model,
            kinds=kinds,
            limits=self.build(limits_el if limits_el is not None else el, StaticLimits, **limits),
            enabled=_parse_bool(el.get("enabled", "true")),
        )

    def error_model(self, el: etree._Element, mounting: Mounting) -> ErrorModel:
        model = str(el.get("type"))
        allowed = {a.xml for a in _ERROR_MODEL[model]} | {"type"}
        for att in map(str, el.attrib):
            if att not in allowed:
                raise self.fail(
                    el,
                    f"attribute {att} does not apply to a {model} error model",
                    hint=f"a {model} model takes {', '.join(sorted(allowed - {'type'}))}",
                )
        em = self.build(el, ErrorModel, model=model, **self.values(el, _ERROR_MODEL[model]))
        if model == "camera" and em.height_m is None and mounting.z <= 0.0:
            raise self.fail(
                el,
                f"camera height defaults to the position's z = {mounting.z} m, which is not > 0",
                hint="give the camera's height above the road as attribute height",
            )
        return em

    def sprt_params(self, kind_el: etree._Element) -> SprtParams:
        el = kind_el.find("sprt")
        assert el is not None  # the XSD says so
        kw = self.values(el, _KIND_SPRT)
        bins = el.find("bins")
        if bins is not None:
            kw |= self.bins(bins)
        return self.build(bins if bins is not None else el, SprtParams, **kw)

    def bins(self, el: etree._Element) -> dict[str, tuple[float, ...]]:
        edges = tuple(float(v) for v in str(el.get("edges")).split())
        if any(b <= a for a, b in itertools.pairwise(edges)):
            raise self.fail(el, f"attribute edges {el.get('edges')!r} must increase strictly")
        kw: dict[str, tuple[float, ...]] = {"distance_bins_m": edges}
        for xml, name in _BIN_LISTS:
            kw[name] = tuple(float(v) for v in (el.get(xml) or "").split())
            if kw[name] and len(kw[name]) != len(edges) - 1:
                raise self.fail(
                    el,
                    f"attribute {xml} has {len(kw[name])} values for {len(edges) - 1} bins",
                    hint="I + 1 edges need I values per rate",
                )
        if not any(el.get(xml) for xml, _ in _BIN_LISTS):
            raise self.fail(
                el, "bin edges without per-bin values", hint="give P_D, beta_NT or beta_FA"
            )
        return kw

    def check_order(
        self,
        el: etree._Element | None,
        table: Iterable[_Attr],
        defaults: Any,
        values: Mapping[str, Any],
    ) -> None:
        """Raise if an attribute pair (minimum, maximum) is in the wrong order."""
        if el is None:
            return
        by_xml = {a.xml: a.field for a in table}
        for lo, hi in _ORDERED:
            if lo in by_xml and hi in by_xml and (el.get(lo) is not None or el.get(hi) is not None):
                a = values.get(by_xml[lo], getattr(defaults, by_xml[lo]))
                b = values.get(by_xml[hi], getattr(defaults, by_xml[hi]))
                if a > b:
                    raise self.fail(
                        el, f"attribute {lo} {_fmt_float(a)} exceeds {hi} {_fmt_float(b)}"
                    )

    def limits(self, kind_el: etree._Element, kind: Kind) -> dict[str, float]:
        el = kind_el.find("limits")
        if el is None:
            return {}
        table = _LIMITS[kind]
        allowed = {a.xml for a in table}
        for att in map(str, el.attrib):
            if att not in allowed:
                raise self.fail(
                    el,
                    f"attribute {att} does not apply to kind {kind.value}",
                    hint=f"{kind.value} limits are {', '.join(a.xml for a in table)}",
                )
        values = self.values(el, table)
        self.check_order(el, table, StaticLimits(), values)
        self.build(el, StaticLimits, **values)
        return values


def _schema_problem(tree: etree._ElementTree) -> tuple[int, str, str] | None:
    """The first schema violation as (line, element, friendly message), or None if valid."""
    schema = vehicle_schema()
    if schema.validate(tree):
        return None
    log: Any = schema.error_log  # lxml-stubs leave _ErrorLog empty
    first = log[0]
    message = str(first.message)
    m = re.match(r"Element '(?:\{[^}]*\})?([^']+)'", message)
    return int(first.line), m.group(1) if m else "", _friendly(message)


def _line(el: etree._Element) -> int:
    value: Any = el.sourceline  # lxml-stubs type it oddly
    return int(value or 0)


def _start_line(path: Path, line: int, tag: str) -> int:
    """The line where the start tag of ``tag`` reported at ``line`` begins.

    libxml2 reports the line on which a start tag *ends*; for a tag spread over several lines the
    user wants the one where it opens.
    """
    try:
        lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError:
        return line
    pattern = re.compile(rf"<{re.escape(tag)}(\s|/|>|$)")
    for i in range(min(line, len(lines)), max(line - 100, 0), -1):
        if pattern.search(lines[i - 1]):
            return i
    return line


def _parse_file(path: Path) -> etree._ElementTree:
    """Parse safely; give an entity refusal the line of the first declaration."""
    try:
        return parse_xml(path, what="vehicle config")
    except FormatError as exc:
        if exc.where != str(path):
            raise
        try:
            data = path.read_bytes()
        except OSError:
            raise exc from None
        pos = max(data.find(b"<!ENTITY"), 0)
        line = data.count(b"\n", 0, pos) + 1
        raise FormatError(exc.message, where=f"{path}:{line}", hint=exc.hint) from None


def load_vehicle_config(path: Path | str) -> VehicleConfig:
    """Read, validate and type a vehicle configuration file.

    Args:
        path: the XML file.

    Returns:
        The configuration, with ``source`` = the path as given and ``sha256`` of its bytes.

    Raises:
        FormatError: unreadable or not well-formed XML, or XML entities (refused for safety).
        ConfigError: not valid against the schema or inconsistent; the message names the file,
            line and element.
    """
    p = Path(path)
    refuse_special(p, "a vehicle config")
    tree = _parse_file(p)
    root = tree.getroot()
    qname = etree.QName(root)
    if qname.localname != "vehicle" or qname.namespace:
        raise ConfigError(
            f"root element is <{root.tag}>, not <vehicle>",
            where=f"{p}:{_line(root)}",
            hint="is this an lbl vehicle config? `lbl config show` prints one",
        )
    problem = _schema_problem(tree)
    if problem:
        line, tag, message = problem
        raise ConfigError(message, where=f"{p}:{_start_line(p, line, tag) if tag else line}")
    config = _Reader(p).vehicle(root)
    return dataclasses.replace(config, source=str(p), sha256=sha256_file(p))


# --------------------------------------------------------------------------------------------
# Writing


def _set(el: etree._Element, obj: Any, table: Iterable[_Attr]) -> etree._Element:
    for a in table:
        v = getattr(obj, a.field)
        if v is None or (isinstance(v, float) and math.isinf(v)):
            continue  # the default (no camera height of its own; no upper limit)
        el.set(a.xml, a.show(v))
    return el


def _sensor_element(s: SensorConfig) -> etree._Element:
    el = etree.Element("sensor")
    el.set("id", str(s.id))
    el.set("name", s.name)
    el.set("latency", _fmt_float(s.latency_s))
    el.set("rate", _fmt_float(s.rate_hz))
    el.set("enabled", _fmt_bool(s.enabled))
    _set(etree.SubElement(el, "position"), s.mounting, _POSITION)
    fov = etree.SubElement(el, "fov", type="polygon")
    for x, y in s.fov_vrf:
        etree.SubElement(fov, "point", x=_fmt_float(x), y=_fmt_float(y))
    em = etree.SubElement(el, "errorModel", type=s.error_model.model)
    _set(em, s.error_model, _ERROR_MODEL[s.error_model.model])
    marks = etree.SubElement(el, "landmarks")
    for kind, kc in s.kinds.items():
        kind_el = etree.SubElement(marks, "kind", name=kind.value)
        sprt = _set(etree.SubElement(kind_el, "sprt"), kc.sprt, _KIND_SPRT)
        if kc.sprt.distance_bins_m:
            bins = etree.SubElement(sprt, "bins")
            bins.set("edges", " ".join(_fmt_float(v) for v in kc.sprt.distance_bins_m))
            for xml, name in _BIN_LISTS:
                values = getattr(kc.sprt, name)
                if values:
                    bins.set(xml, " ".join(_fmt_float(v) for v in values))
        _set(etree.SubElement(kind_el, "limits"), s.limits, _LIMITS[kind])
    return el


def vehicle_config_to_xml(config: VehicleConfig) -> bytes:
    """The configuration as XML with every setting written out, valid against the schema.

    Static limits of kinds a sensor does not observe, and error-model parameters of the other
    model type, have no place in the file and are not written.

    Raises:
        ConfigError: the configuration holds a value the file format cannot carry (for example a
            sensor name with spaces).
    """
    root = etree.Element("vehicle", name=config.name, version=FORMAT_VERSION)
    root.append(
        etree.Comment(
            f" lbl {__version__} vehicle configuration; schema: formats/schemas/vehicle.xsd "
        )
    )
    for s in config.sensors:
        root.append(_sensor_element(s))
    _set(etree.SubElement(root, "sprt"), config.sprt, _SPRT)
    _set(etree.SubElement(root, "association"), config.association, _ASSOCIATION)
    tfm = _set(etree.SubElement(root, "tfm"), config.tfm, _TFM)
    _set(etree.SubElement(tfm, "positionUpdate"), config.tfm, _TFM_UPDATE)
    _set(etree.SubElement(tfm, "motionNoise"), config.tfm, _TFM_NOISE)
    _set(etree.SubElement(tfm, "plMerge"), config.tfm.pl_merge, _TFM_PL_MERGE)
    _set(etree.SubElement(tfm, "passCheck"), config.tfm.pass_check, _TFM_PASS_CHECK)
    _set(etree.SubElement(root, "plm"), config.plm, _PLM)
    etree.SubElement(root, "seed").text = str(config.seed)
    etree.indent(root, space="  ")
    data = etree.tostring(root, xml_declaration=True, encoding="UTF-8", pretty_print=True)
    tree = etree.ElementTree(etree.fromstring(data, safe_parser()))
    problem = _schema_problem(tree)
    if problem:
        raise ConfigError(
            f"cannot write vehicle config {config.name!r}: {problem[2]}",
            where=config.source or None,
        )
    return data


def write_vehicle_config(config: VehicleConfig, path: Path | str) -> None:
    """Write a configuration as XML, atomically (see :func:`vehicle_config_to_xml`)."""
    data = vehicle_config_to_xml(config)
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


@functools.cache
def default_vehicle_config() -> VehicleConfig:
    """The bundled test vehicle of the dissertation (spec §4.1), from the package data."""
    return bundled_vehicle_config("test-vehicle")


#: The vehicle configs shipped as package data (``formats/schemas/NAME.xml``; the same files as
#: ``fixtures/vehicle/``): the dissertation's test vehicle, and a poles-only car with one 360°
#: lidar (the battery's scenario ``poles-lidar``).
BUNDLED_VEHICLES = ("test-vehicle", "poles-lidar360")


def bundled_vehicle_text(name: str) -> bytes:
    """The bytes of a bundled vehicle config (:data:`BUNDLED_VEHICLES`)."""
    if name not in BUNDLED_VEHICLES:
        raise ConfigError(
            f"no bundled vehicle config {name!r}", hint=f"known: {', '.join(BUNDLED_VEHICLES)}"
        )
    return importlib.resources.files("formats").joinpath(f"schemas/{name}.xml").read_bytes()


def bundled_vehicle_config(name: str) -> VehicleConfig:
    """A bundled vehicle config (:data:`BUNDLED_VEHICLES`), from the package data."""
    bundled_vehicle_text(name)  # the name check
    resource = importlib.resources.files("formats").joinpath(f"schemas/{name}.xml")
    with importlib.resources.as_file(resource) as path:
        return load_vehicle_config(path)


def recorded_vehicle_config(
    drive: Path | str, file: str, sha256: str, stored_path: str = ""
) -> VehicleConfig | None:
    """The vehicle config a drive records (its file name, sha256 and the path it had), found
    again: at the stored path, beside the drive (its folder's parent, then the folder
    itself) or among the bundled configs, whichever holds exactly those bytes.

    Args:
        drive: the drive (a ``NAME.drive`` dataset or a plain-file folder).
        file: the config's file name as recorded ("" unknown).
        sha256: the sha256 of its bytes as recorded ("" unknown).
        stored_path: the path it was read from when the drive was written ("" unknown).

    Returns:
        The config, or None if the drive records none (no sha256).

    Raises:
        ConfigError: the recorded config is nowhere to be found (the message says where it
            was looked for; the hint says to pass ``--config``).
    """
    if not sha256:
        return None
    for name in BUNDLED_VEHICLES:
        if hashlib.sha256(bundled_vehicle_text(name)).hexdigest() == sha256:
            return bundled_vehicle_config(name)
    root = Path(drive)
    places = [Path(stored_path)] if stored_path else []
    if file and Path(file).name == file:  # a bare name: never a path the drive could aim
        places += [root.parent / file, root / file]
    for place in places:
        if place.is_file() and sha256_file(place) == sha256:
            return load_vehicle_config(place)
    looked = ", ".join(str(p) for p in places) or "nowhere (no file name recorded)"
    raise ConfigError(
        f"the drive was recorded with vehicle config {file or '(unnamed)'} "
        f"(sha256 {sha256[:12]}…), which is not at {looked} nor bundled",
        where=str(root),
        hint="pass --config FILE (the config the drive was recorded with)",
    )
