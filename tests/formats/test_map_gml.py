"""GML 2.0 maps: round trips, schema validation, hostile and broken input."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
from lxml import etree

from formats.gml import (
    GML_NS,
    LBL_NS,
    SCHEMA_PATH,
    dumps_gml,
    map_schema,
    read_gml,
    write_gml,
)
from lbl.errors import FormatError
from lbl.landmarks import Kind, LandmarkMap, MapMetadata
from tests.formats.random_map_samples import assert_maps_equal, random_map

MM = 1e-3


def _fails(path: Path) -> FormatError:
    with pytest.raises(FormatError) as info:
        read_gml(path)
    message = str(info.value)
    assert "\n" not in message
    assert str(path) in message
    return info.value


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_round_trip_random_map(tmp_path: Path, seed: int) -> None:
    m = random_map(seed)
    path = tmp_path / "map.gml"
    write_gml(m, path)
    got = read_gml(path)
    assert_maps_equal(got, m, xy_tol_m=1 * MM)


def test_round_trip_far_from_origin_and_south_west(tmp_path: Path) -> None:
    m = random_map(5, origin=(-122.4, -33.9), extent_m=40_000.0)
    write_gml(m, tmp_path / "m.gml")
    assert_maps_equal(read_gml(tmp_path / "m.gml"), m, xy_tol_m=1 * MM)


def test_extra_properties_are_kept_as_text(tmp_path: Path) -> None:
    m = random_map(3, extras=True)
    write_gml(m, tmp_path / "m.gml")
    got = read_gml(tmp_path / "m.gml")
    for kind in Kind:
        want = [None if v is None else str(v) for v in m[kind].extra["lane"]]
        order = np.argsort(m[kind].ids, kind="stable")
        assert [want[i] for i in order] == list(got[kind].extra["lane"][order])


def test_empty_map_round_trips(tmp_path: Path) -> None:
    m = LandmarkMap(tables={}, metadata=MapMetadata(8.4, 49.0))
    write_gml(m, tmp_path / "e.gml")
    text = (tmp_path / "e.gml").read_text()
    assert "<gml:null>inapplicable</gml:null>" in text
    got = read_gml(tmp_path / "e.gml")
    assert len(got) == 0 and got.metadata.lon0_deg == 8.4


def test_output_is_gml2_and_validates_with_the_shipped_schema_offline(tmp_path: Path) -> None:
    m = random_map(4, (3, 3, 3))
    path = tmp_path / "m.gml"
    write_gml(m, path)
    parser = etree.XMLParser(no_network=True, resolve_entities=False)
    schema = etree.XMLSchema(etree.parse(str(SCHEMA_PATH), parser))
    doc = etree.parse(str(path), parser)
    assert schema.validate(doc), schema.error_log
    root = doc.getroot()
    assert root.tag == f"{{{LBL_NS}}}LandmarkMap"
    members = root.findall(f"{{{GML_NS}}}featureMember")
    assert len(members) == 9
    geoms = root.findall(f".//{{{GML_NS}}}Point") + root.findall(f".//{{{GML_NS}}}LineString")
    assert len(geoms) == 9
    assert {g.get("srsName") for g in geoms} == {"EPSG:4326"}
    first = root.find(f".//{{{GML_NS}}}Point/{{{GML_NS}}}coordinates")
    assert first is not None and first.text is not None
    lon, _lat = first.text.split(",")
    assert len(lon.split(".")[1]) == 9 and abs(float(lon) - 8.43) < 0.1


def test_schema_imports_the_gml_subset_by_relative_path() -> None:
    text = SCHEMA_PATH.read_text()
    assert 'schemaLocation="gml2-subset.xsd"' in text
    assert (SCHEMA_PATH.parent / "gml2-subset.xsd").exists()
    assert map_schema() is map_schema()


def test_write_is_atomic_and_keeps_the_old_file(tmp_path: Path) -> None:
    path = tmp_path / "m.gml"
    write_gml(random_map(1, (2, 2, 2)), path)
    before = path.read_bytes()
    bad = random_map(1, (2, 2, 2))
    po = bad[Kind.PO].with_columns(subtype=np.array(["bad\x00name", "x"]))
    broken = LandmarkMap(tables={**bad.tables, Kind.PO: po}, metadata=bad.metadata)
    with pytest.raises(FormatError, match="XML"):
        write_gml(broken, path)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.gml"]


def test_dumps_validates_before_returning(monkeypatch: pytest.MonkeyPatch) -> None:
    from formats import gml

    monkeypatch.setattr(gml, "FORMAT_VERSION", "1")
    real = gml._metadata

    def broken(parent: etree._Element, md: MapMetadata) -> None:
        real(parent, md)
        etree.SubElement(parent, f"{{{LBL_NS}}}bogus").text = "x"

    monkeypatch.setattr(gml, "_metadata", broken)
    with pytest.raises(FormatError, match="bogus"):
        dumps_gml(random_map(0, (1, 1, 1)))


# --------------------------------------------------------------------------------------------
# Broken and hostile input


def _valid_text(tmp_path: Path) -> str:
    write_gml(random_map(7, (2, 2, 2)), tmp_path / "ok.gml")
    return (tmp_path / "ok.gml").read_text()


def test_truncated_file(tmp_path: Path) -> None:
    data = (tmp_path / "t.gml").write_bytes(dumps_gml(random_map(0, (3, 3, 3)))[:1500]) and None
    del data
    err = _fails(tmp_path / "t.gml")
    assert "well-formed" in str(err)


def test_wrong_root_element(tmp_path: Path) -> None:
    path = tmp_path / "r.gml"
    path.write_text('<?xml version="1.0"?>\n<osm version="0.6"><node id="1"/></osm>\n')
    err = _fails(path)
    assert "not an lbl GML map" in str(err) and "osm" in str(err)


def test_not_xml_at_all(tmp_path: Path) -> None:
    path = tmp_path / "x.gml"
    path.write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    _fails(path)


def test_schema_violation_names_the_line(tmp_path: Path) -> None:
    text = _valid_text(tmp_path).replace("<lbl:kind>DL</lbl:kind>", "<lbl:kind>XX</lbl:kind>", 1)
    path = tmp_path / "v.gml"
    path.write_text(text)
    line = next(i for i, t in enumerate(text.splitlines(), 1) if ">XX<" in t)
    err = _fails(path)
    assert f"{path}:{line}:" in str(err) and "lbl:kind" in str(err)


def test_geometry_that_does_not_fit_the_kind(tmp_path: Path) -> None:
    text = _valid_text(tmp_path)
    start = text.index("<lbl:kind>PO</lbl:kind>")
    a = text.index("<gml:Point", start)
    b = text.index("</gml:Point>", a) + len("</gml:Point>")
    line = (
        '<gml:LineString srsName="EPSG:4326"><gml:coordinates>8.4,49.0 8.5,49.1'
        "</gml:coordinates></gml:LineString>"
    )
    path = tmp_path / "g.gml"
    path.write_text(text[:a] + line + text[b:])
    err = _fails(path)
    assert "PO landmark needs a gml:Point" in str(err)


def test_dl_with_three_points_and_bad_covariance_count(tmp_path: Path) -> None:
    text = _valid_text(tmp_path)
    start = text.index("<lbl:kind>DL</lbl:kind>")
    a = text.index("<gml:coordinates>", start) + len("<gml:coordinates>")
    path = tmp_path / "d.gml"
    path.write_text(text[:a] + "8.4,49.0 " + text[a:])
    assert "cannot have 3 points" in str(_fails(path))
    cov = text.index("<lbl:covariance>") + len("<lbl:covariance>")
    path.write_text(text[:cov] + "0.5 " + text[cov:])
    assert "covariance has" in str(_fails(path))


def test_foreign_srs_and_unknown_version(tmp_path: Path) -> None:
    text = _valid_text(tmp_path)
    path = tmp_path / "s.gml"
    path.write_text(
        text.replace('<gml:Point srsName="EPSG:4326">', '<gml:Point srsName="EPSG:25832">', 1)
    )
    assert "EPSG:25832" in str(_fails(path))
    path.write_text(text.replace('version="1"', 'version="2"', 1))
    assert "unsupported lbl GML map version '2'" in str(_fails(path))


def test_coordinates_with_other_separators(tmp_path: Path) -> None:
    text = _valid_text(tmp_path)
    start = text.index("<lbl:kind>PO</lbl:kind>")
    a = text.index("<gml:coordinates>", start)
    b = text.index("</gml:coordinates>", a)
    lon, lat = text[a + len("<gml:coordinates>") : b].split(",")
    lon, lat = lon.replace(".", ","), lat.replace(".", ",")
    repl = f'<gml:coordinates decimal="," cs=";" ts="|">{lon};{lat}'
    path = tmp_path / "c.gml"
    path.write_text(text[:a] + repl + text[b:])
    plain = tmp_path / "ok.gml"
    assert_maps_equal(read_gml(path), read_gml(plain), xy_tol_m=1e-9)


BOMB = """<?xml version="1.0"?>
<!DOCTYPE lolz [
 <!ENTITY lol "lol">
 <!ENTITY lol1 "&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;">
 <!ENTITY lol2 "&lol1;&lol1;&lol1;&lol1;&lol1;&lol1;&lol1;&lol1;&lol1;&lol1;">
 <!ENTITY lol3 "&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;">
 <!ENTITY lol4 "&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;">
 <!ENTITY lol5 "&lol4;&lol4;&lol4;&lol4;&lol4;&lol4;&lol4;&lol4;&lol4;&lol4;">
 <!ENTITY lol6 "&lol5;&lol5;&lol5;&lol5;&lol5;&lol5;&lol5;&lol5;&lol5;&lol5;">
 <!ENTITY lol7 "&lol6;&lol6;&lol6;&lol6;&lol6;&lol6;&lol6;&lol6;&lol6;&lol6;">
 <!ENTITY lol8 "&lol7;&lol7;&lol7;&lol7;&lol7;&lol7;&lol7;&lol7;&lol7;&lol7;">
 <!ENTITY lol9 "&lol8;&lol8;&lol8;&lol8;&lol8;&lol8;&lol8;&lol8;&lol8;&lol8;">
]>
<lbl:LandmarkMap xmlns:lbl="urn:x-lbl:map:1" xmlns:gml="http://www.opengis.net/gml"
  version="1"><gml:boundedBy><gml:null>&lol9;</gml:null></gml:boundedBy></lbl:LandmarkMap>
"""


def test_entity_expansion_bomb_is_refused_quickly(tmp_path: Path) -> None:
    path = tmp_path / "bomb.gml"
    path.write_text(BOMB)
    t0 = time.perf_counter()
    err = _fails(path)
    assert time.perf_counter() - t0 < 5.0
    assert "entit" in str(err)


def test_external_entity_is_not_read(tmp_path: Path) -> None:
    secret = tmp_path / "secret.txt"
    secret.write_text("TOP-SECRET-CONTENT")
    text = _valid_text(tmp_path)
    head = "<?xml version='1.0' encoding='UTF-8'?>"
    doctype = f'<!DOCTYPE m [<!ENTITY xxe SYSTEM "{secret.as_uri()}">]>'
    text = text.replace(head, f"{head}\n{doctype}")
    text = text.replace("<lbl:source>", "<lbl:source>&xxe;", 1)
    path = tmp_path / "xxe.gml"
    path.write_text(text)
    err = _fails(path)
    assert "TOP-SECRET" not in str(err)
    assert "entit" in str(err)
