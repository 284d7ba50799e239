"""Lanelet2 OSM import (formats.lanelet2): hand-made maps with known output, the real Karlsruhe
map against its fixture README, and broken inputs."""

from __future__ import annotations

import hashlib
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pytest
import shapely
from lxml import etree

from formats.lanelet2 import Lanelet2Import, import_lanelet2, read_lanelet2, stable_id
from lbl.errors import FormatError
from lbl.frames import LocalFrame
from lbl.landmarks import Kind
from lbl.markings import DashPattern

KARLSRUHE = Path(__file__).parents[2] / "fixtures" / "karlsruhe-lanelet2" / "mapping_example.osm"
FRAME = LocalFrame(8.4, 49.0)

Node = tuple[float, float] | tuple[float, float, Mapping[str, str]]
Way = tuple[int, Sequence[int], Mapping[str, str]]


def write_osm(
    path: Path,
    nodes: Mapping[int, Node],
    ways: Sequence[Way],
    relations: str = "",
    extra: str = "",
) -> Path:
    """An OSM file whose node positions are given in ENU metres of FRAME."""
    ids = list(nodes)
    lonlat = FRAME.to_wgs84(np.array([nodes[i][:2] for i in ids], dtype=float))
    lines = ["<?xml version='1.0' encoding='UTF-8'?>", "<osm version='0.6' generator='test'>"]
    for nid, (lon, lat) in zip(ids, lonlat, strict=True):
        tags = nodes[nid][2] if len(nodes[nid]) == 3 else {}  # type: ignore[misc]
        body = "".join(f"<tag k='{k}' v='{v}'/>" for k, v in tags.items())
        lines.append(f"  <node id='{nid}' lat='{float(lat)!r}' lon='{float(lon)!r}'>{body}</node>")
    for wid, refs, tags in ways:
        body = "".join(f"<nd ref='{r}'/>" for r in refs)
        body += "".join(f"<tag k='{k}' v='{v}'/>" for k, v in tags.items())
        lines.append(f"  <way id='{wid}'>{body}</way>")
    lines += [relations, extra, "</osm>"]
    path.write_text("\n".join(lines), encoding="utf-8")
    return path


def dashes_x(imp: Lanelet2Import) -> list[list[float]]:
    t = imp.map[Kind.DL]
    ends = t.ends[t.subtype == "dashed"]
    return sorted(np.round(ends[:, :, 0], 6).tolist())


def thin(subtype: str = "dashed", **tags: str) -> dict[str, str]:
    return {"type": "line_thin", "subtype": subtype, **tags}


# --------------------------------------------------------------------------------------------
# Hand-made maps


def test_small_map_known_output(tmp_path: Path) -> None:
    nodes: dict[int, Node] = {
        1: (0.0, 0.0),
        2: (20.0, 0.0),
        3: (0.0, 5.0),
        4: (10.0, 5.0),
        5: (20.0, 8.0),
        6: (0.0, 10.0),
        7: (2.0, 10.01),
        8: (4.0, 10.0),
        9: (30.0, 0.0),
        10: (30.4, 0.0),
        11: (40.0, 0.0),
        12: (40.0, 0.2),
        13: (40.0, 0.4),
        14: (50.0, 0.0, {"type": "pole"}),
        15: (0.0, -5.0),
        16: (20.0, -5.0),
        17: (60.0, 0.0, {"type": "foo"}),
        18: (0.0, 20.0, {"ele": "3"}),
    }
    ways: list[Way] = [
        (101, [1, 2], thin()),
        (102, [3, 4, 5], {"type": "line_thick", "subtype": "solid"}),
        (103, [6, 7, 8], {"type": "stop_line"}),
        (104, [9, 10], {"type": "traffic_sign", "subtype": "de205"}),
        (105, [11, 12, 13], {"type": "traffic_light", "height": "5.5"}),
        (106, [15, 16], {"type": "curbstone", "subtype": "high"}),
        (107, [15, 1], {"type": "virtual"}),
        (108, [15, 16], {"type": "line_thin"}),
    ]
    deleted = "<way id='109' action='delete'><nd ref='999'/></way>"
    path = write_osm(tmp_path / "small.osm", nodes, ways, extra=deleted)
    imp = import_lanelet2(path, frame=FRAME)
    m, r = imp.map, imp.report

    assert m.counts() == {"PO": 3, "DL": 4, "PL": 1}
    assert dashes_x(imp) == [[0.0, 3.0], [9.0, 12.0], [18.0, 20.0]]
    dl = m[Kind.DL]
    assert np.allclose(dl.ends[dl.subtype == "dashed"][:, :, 1], 0.0, atol=1e-6)
    assert np.allclose(dl.width[dl.subtype == "dashed"], 0.12)
    stop = dl.take(dl.subtype == "stop")
    assert np.allclose(stop.ends[0], [[0.0, 10.0], [4.0, 10.0]], atol=1e-6)
    assert stop.width[0] == 0.5 and stop.length[0] == pytest.approx(4.0, abs=1e-6)
    pl = m[Kind.PL]
    assert np.allclose(pl.xy, [[0, 5], [10, 5], [20, 8]], atol=1e-6) and pl.width[0] == 0.25
    po = m[Kind.PO]
    by_subtype = {str(s): i for i, s in enumerate(po.subtype)}
    assert np.allclose(po.xy[by_subtype["sign"]], [30.2, 0.0], atol=1e-6)
    assert np.allclose(po.xy[by_subtype["traffic_light"]], [40.0, 0.2], atol=1e-6)
    assert np.allclose(po.xy[by_subtype["pole"]], [50.0, 0.0], atol=1e-6)
    assert po.diameter[by_subtype["sign"]] == 0.1
    assert po.diameter[by_subtype["traffic_light"]] == 0.2
    assert po.height[by_subtype["traffic_light"]] == 5.5
    assert np.isnan(po.height[by_subtype["sign"]])
    for kind in Kind:
        assert np.all(np.isnan(m[kind].cov))
        assert int(m[kind].level) == 3

    assert r.converted == {
        "line_thin/dashed": 1,
        "line_thick/solid": 1,
        "stop_line": 1,
        "traffic_sign/de205": 1,
        "traffic_light": 1,
    }
    assert r.ignored == {"curbstone/high": 1, "virtual": 1, "line_thin": 1}
    assert r.ignored_nodes == {"foo": 1}
    assert (r.nodes, r.ways, r.deleted, r.relations) == (18, 8, 1, 0)
    assert r.landmarks == {
        "DL/dashed": 3,
        "DL/stop": 1,
        "PL/solid": 1,
        "PO/sign": 1,
        "PO/traffic_light": 1,
        "PO/pole": 1,
    }
    sha = hashlib.sha256(path.read_bytes()).hexdigest()
    assert m.metadata.source == f"small.osm sha256:{sha}"
    assert (m.metadata.lon0_deg, m.metadata.lat0_deg) == (8.4, 49.0)
    assert "urban 3/6 m" in m.metadata.notes
    assert sorted(r.origin.values())[:2] == ["node/14/pole/0", "way/101/dash/0"]
    assert set(r.origin) == {int(i) for k in Kind for i in m[k].ids}
    assert m[Kind.DL].extra["osm_id"].tolist().count(101) == 3
    assert any("ignored ways: curbstone/high 1" in line for line in r.lines())


def test_default_frame_is_the_bounding_box_centre(tmp_path: Path) -> None:
    nodes: dict[int, Node] = {1: (-100.0, -40.0), 2: (300.0, 60.0)}
    path = write_osm(tmp_path / "f.osm", nodes, [(1, [1, 2], thin("solid"))])
    m = read_lanelet2(path)
    lonlat = FRAME.to_wgs84([[-100.0, -40.0], [300.0, 60.0]])
    mid = (lonlat.min(axis=0) + lonlat.max(axis=0)) / 2
    assert (m.metadata.lon0_deg, m.metadata.lat0_deg) == pytest.approx(tuple(mid), abs=1e-12)
    assert np.allclose(m[Kind.PL].xy.mean(axis=0), [0.0, 0.0], atol=0.01)


def test_joined_ways_share_one_continuous_pattern(tmp_path: Path) -> None:
    # way 2 runs backwards and meets way 1 end to end: one 20 m run, as if it were one way
    nodes: dict[int, Node] = {1: (0.0, 0.0), 2: (10.0, 0.0), 3: (20.0, 0.0)}
    path = write_osm(tmp_path / "j.osm", nodes, [(1, [1, 2], thin()), (2, [3, 2], thin())])
    imp = import_lanelet2(path, frame=FRAME)
    assert dashes_x(imp) == [[0.0, 3.0], [9.0, 12.0], [18.0, 20.0]]
    assert [run.way_ids for run in imp.report.runs] == [(1, 2)]
    assert sorted(imp.report.origin.values()) == ["way/1/dash/0", "way/1/dash/1", "way/2/dash/0"]


def test_a_dash_mark_on_a_joint_node_counts_once(tmp_path: Path) -> None:
    nodes: dict[int, Node] = {
        1: (0.0, 0.0),
        2: (10.0, 0.0, {"type": "start"}),
        3: (13.0, 0.0, {"type": "end"}),
        4: (20.0, 0.0),
    }
    path = write_osm(tmp_path / "k.osm", nodes, [(1, [1, 2], thin()), (2, [2, 3, 4], thin())])
    imp = import_lanelet2(path, frame=FRAME)
    # lead-in: 0–4 m filled backwards from one gap before the tagged dash; 1 m tail: dropped
    assert dashes_x(imp) == [[1.0, 4.0], [10.0, 13.0]]
    assert (imp.report.dash_marks, imp.report.dash_marks_unmatched) == (2, 0)
    assert sorted(imp.report.origin.values()) == ["way/1/dash/0", "way/2/dash/0"]


def test_dash_marks_on_a_reversed_way_flip_with_it(tmp_path: Path) -> None:
    # way 2 runs from x = 20 back to x = 10; in its direction its dash starts at 16 and ends at 13
    nodes: dict[int, Node] = {
        1: (0.0, 0.0),
        2: (10.0, 0.0),
        3: (16.0, 0.0, {"type": "start"}),
        4: (13.0, 0.0, {"type": "end"}),
        5: (20.0, 0.0),
    }
    ways: list[Way] = [(1, [1, 2], thin()), (2, [5, 3, 4, 2], thin())]
    imp = import_lanelet2(write_osm(tmp_path / "r.osm", nodes, ways), frame=FRAME)
    assert dashes_x(imp) == [[4.0, 7.0], [13.0, 16.0]]
    assert [run.way_ids for run in imp.report.runs] == [(1, 2)]
    assert (imp.report.dashes_from_map, imp.report.dash_marks_unmatched) == (1, 0)


def test_runs_break_at_junctions_and_type_changes(tmp_path: Path) -> None:
    nodes: dict[int, Node] = {1: (0.0, 0.0), 2: (10.0, 0.0), 3: (20.0, 0.0), 4: (10.0, 10.0)}
    three = [(1, [1, 2], thin()), (2, [2, 3], thin()), (3, [2, 4], thin())]
    imp = import_lanelet2(write_osm(tmp_path / "a.osm", nodes, three), frame=FRAME)
    assert sorted(run.way_ids for run in imp.report.runs) == [(1,), (2,), (3,)]
    # each 10 m way restarts the pattern: dashes at 0–3 and 9–10 (1 m < half a dash: dropped)
    assert imp.map.counts()["DL"] == 3
    mixed = [(1, [1, 2], thin()), (2, [2, 3], {"type": "line_thick", "subtype": "dashed"})]
    imp = import_lanelet2(write_osm(tmp_path / "b.osm", nodes, mixed), frame=FRAME)
    assert sorted(run.way_ids for run in imp.report.runs) == [(1,), (2,)]
    assert sorted(imp.map[Kind.DL].width.tolist()) == [0.12, 0.25]


def test_tagged_dash_nodes_are_used_and_gaps_filled(tmp_path: Path) -> None:
    s, e = {"type": "start"}, {"type": "end"}
    nodes: dict[int, Node] = {
        1: (0.0, 0.0),
        2: (20.0, 0.0, s),
        3: (23.0, 0.0, e),
        4: (26.0, 0.0, {"type": "begin"}),
        5: (29.0, 0.0, e),
        6: (40.0, 0.0),
    }
    path = write_osm(tmp_path / "d.osm", nodes, [(1, [1, 2, 3, 4, 5, 6], thin())])
    imp = import_lanelet2(path, frame=FRAME)
    # lead-in laid backwards ending one gap before the first tagged dash, tail one gap after
    want = [[2.0, 5.0], [11.0, 14.0], [20.0, 23.0], [26.0, 29.0], [35.0, 38.0]]
    assert dashes_x(imp) == want
    assert (imp.report.dashes_from_map, imp.report.dashes_synthesised) == (2, 3)
    assert (imp.report.dash_marks, imp.report.dash_marks_unmatched) == (4, 0)
    assert imp.report.ignored_nodes == {}
    plain = import_lanelet2(path, frame=FRAME, dash_nodes=False)
    assert dashes_x(plain) == [[0.0, 3.0], [9.0, 12.0], [18.0, 21.0], [27.0, 30.0], [36.0, 39.0]]
    assert plain.report.ignored_nodes == {"start": 1, "begin": 1, "end": 2}


def test_lone_marks_at_run_ends(tmp_path: Path) -> None:
    # an end first: the dash comes in over the run start; a start last: it leaves over the end
    nodes: dict[int, Node] = {
        1: (0.0, 0.0),
        2: (1.5, 0.0, {"type": "end"}),
        3: (4.5, 0.0, {"type": "start"}),
        4: (5.0, 0.0, {"type": "start"}),
        5: (7.0, 0.0),
    }
    path = write_osm(tmp_path / "l.osm", nodes, [(1, [1, 2, 3, 4, 5], thin())])
    imp = import_lanelet2(path, frame=FRAME)
    assert dashes_x(imp) == [[0.0, 1.5], [5.0, 7.0]]
    assert imp.report.dash_marks_unmatched == 1  # the start at 4.5 m has no end


def test_pattern_from_way_tags_argument_and_location(tmp_path: Path) -> None:
    nodes: dict[int, Node] = {1: (0.0, 0.0), 2: (40.0, 0.0), 3: (0.0, 10.0), 4: (40.0, 10.0)}
    ways: list[Way] = [
        (1, [1, 2], thin(dash_length="6", gap_length="12")),
        (2, [3, 4], thin()),
    ]
    path = write_osm(tmp_path / "p.osm", nodes, ways)
    imp = import_lanelet2(path, frame=FRAME)
    lengths = sorted(np.round(imp.map[Kind.DL].length, 6).tolist())
    # way 1: 0–6, 18–24, 36–40 (4 m ≥ half of 6 m: kept); way 2 urban: 0–3, 9–12, 18–21, 27–30,
    # 36–39
    assert lengths == [3.0] * 5 + [4.0, 6.0, 6.0]
    rural = import_lanelet2(path, frame=FRAME, pattern=DashPattern.RURAL)
    assert sorted(np.round(rural.map[Kind.DL].length, 6).tolist()) == [4.0, 4.0, 6.0, 6.0, 6.0, 6.0]
    assert rural.report.patterns() == {"way tags 6/12 m": 1, "rural 6/12 m": 1}
    lanelet = (
        "<relation id='9'><member type='way' ref='2' role='left'/>"
        "<member type='way' ref='1' role='right'/>"
        "<tag k='type' v='lanelet'/><tag k='location' v='nonurban'/></relation>"
    )
    path = write_osm(tmp_path / "q.osm", nodes, ways, relations=lanelet)
    located = import_lanelet2(path, frame=FRAME)
    assert located.report.patterns() == {"way tags 6/12 m": 1, "rural 6/12 m": 1}
    assert located.report.relations == 1


@pytest.mark.parametrize(
    ("subtype", "dashed_y", "solid_y"),
    [
        ("dashed_solid", [0.12], [-0.12]),
        ("solid_dashed", [-0.12], [0.12]),
        ("solid_solid", [], [-0.12, 0.12]),
    ],
)
def test_double_lines_are_two_offset_lines(
    tmp_path: Path, subtype: str, dashed_y: list[float], solid_y: list[float]
) -> None:
    nodes: dict[int, Node] = {1: (0.0, 0.0), 2: (18.0, 0.0)}
    imp = import_lanelet2(
        write_osm(tmp_path / "x.osm", nodes, [(1, [1, 2], thin(subtype))]), frame=FRAME
    )
    dl, pl = imp.map[Kind.DL], imp.map[Kind.PL]
    assert sorted(np.unique(np.round(dl.xy[:, 1], 6)).tolist()) == dashed_y
    assert sorted(np.round(pl.xy[pl.offsets[:-1], 1], 6).tolist()) == solid_y
    assert np.allclose(pl.xy[:, 0].reshape(-1, 2), [0.0, 18.0], atol=1e-9)
    assert len(dl) == (2 if dashed_y else 0)  # 0–3, 9–12; the one at 18 m has no length left
    assert imp.report.converted == {f"line_thin/{subtype}": 1}


def test_double_line_with_a_collinear_vertex_and_marks(tmp_path: Path) -> None:
    # the offset drops the collinear middle vertex; the dash marks still map onto the dashed side
    nodes: dict[int, Node] = {
        1: (0.0, 0.0),
        2: (4.0, 0.0, {"type": "start"}),
        3: (7.0, 0.0, {"type": "end"}),
        4: (20.0, 0.0),
    }
    path = write_osm(tmp_path / "c.osm", nodes, [(1, [1, 2, 3, 4], thin("solid_dashed"))])
    imp = import_lanelet2(path, frame=FRAME)
    assert dashes_x(imp) == [[4.0, 7.0], [13.0, 16.0]]
    assert np.allclose(imp.map[Kind.DL].xy[:, 1], -0.12)
    assert np.allclose(imp.map[Kind.PL].xy, [[0.0, 0.12], [20.0, 0.12]])
    assert (imp.report.dashes_from_map, imp.report.dashes_synthesised) == (1, 1)


def test_merge_poles_joins_a_sign_on_a_light_pole(tmp_path: Path) -> None:
    nodes: dict[int, Node] = {
        1: (0.0, 0.0),
        2: (0.2, 0.0),
        3: (0.3, 0.1),
        4: (0.5, 0.1),
        5: (9.0, 0.0, {"type": "pole"}),
    }
    ways: list[Way] = [
        (1, [1, 2], {"type": "traffic_light"}),
        (2, [3, 4], {"type": "traffic_sign", "subtype": "de205"}),
    ]
    path = write_osm(tmp_path / "m.osm", nodes, ways)
    assert len(read_lanelet2(path, frame=FRAME)[Kind.PO]) == 3
    imp = import_lanelet2(path, frame=FRAME, merge_poles_m=0.5)
    po = imp.map[Kind.PO]
    assert len(po) == 2 and imp.report.poles_merged == 1
    i = int(np.flatnonzero(po.subtype == "traffic_light")[0])
    assert np.allclose(po.xy[i], [0.25, 0.05], atol=1e-6) and po.diameter[i] == 0.2
    assert imp.report.origin[int(po.ids[i])] == "way/1/pole/0+way/2/pole/0"


# --------------------------------------------------------------------------------------------
# The real Karlsruhe map (numbers from fixtures/karlsruhe-lanelet2/README.md)


@pytest.fixture(scope="module")
def karlsruhe() -> Lanelet2Import:
    return import_lanelet2(KARLSRUHE)


def test_karlsruhe_counts_match_the_fixture_readme(karlsruhe: Lanelet2Import) -> None:
    m, r = karlsruhe.map, karlsruhe.report
    assert (r.nodes, r.ways, r.relations, r.deleted) == (2258, 1140, 456, 1)
    assert r.converted == {
        "line_thin/dashed": 68,
        "line_thick/dashed": 50,
        "line_thick/solid": 32,
        "line_thin/solid": 29,
        "line_thick/solid_dashed": 2,
        "line_thin/dashed_solid": 1,
        "stop_line": 28,
        "traffic_light/red_yellow_green": 8,
        "traffic_light": 2,
        "traffic_sign/de205": 5,
        "traffic_sign/de301": 5,
        "traffic_sign/de274_1": 1,
    }
    assert r.ignored == {
        "curbstone/high": 112,
        "curbstone/low": 138,
        "curbstone": 75,
        "road_border": 238,
        "virtual": 168,
        "virtual/solid": 12,
        "virtual/dashed": 6,
        "virtual/low": 1,
        "wall": 36,
        "fence": 11,
        "guard_rail": 4,
        "rail": 4,
        "keepout": 6,
        "bike_marking": 10,
        "pedestrian_marking": 59,
        "pedestrian_marking/low": 2,
        "zebra_marking": 8,
        "zig-zag": 13,
        "symbol/30": 1,
        "line_thin": 4,
        "line_thick": 1,
    }
    assert r.degenerate == {}
    # 88 start + 85 end nodes: 125 on dashed ways, 48 on zebra markings
    assert r.dash_marks == 125
    assert r.dash_marks_unmatched == 2  # starts on the last node of ways that join no dashed way
    assert r.ignored_nodes == {"start": 25, "end": 23}
    # 32 + 29 solid ways and the solid half of the 3 double lines
    assert r.landmarks == {
        "PL/solid": 32 + 29 + 3,
        "DL/stop": 28,
        "DL/dashed": 391,
        "PO/traffic_light": 10,
        "PO/sign": 11,
    }
    assert m.counts() == {"PO": 21, "DL": 28 + 391, "PL": 64}
    assert (r.dashes_from_map, r.dashes_synthesised) == (62, 329)
    pl = m[Kind.PL]
    assert np.count_nonzero(pl.width == 0.25) == 32 + 2
    assert np.count_nonzero(pl.width == 0.12) == 29 + 1
    stop = m[Kind.DL].take(m[Kind.DL].subtype == "stop")
    assert np.all(stop.width == 0.5) and stop.length.sum() == pytest.approx(193.0, abs=2.0)


def test_karlsruhe_dash_count_follows_the_dashed_lengths(karlsruhe: Lanelet2Import) -> None:
    runs = karlsruhe.report.runs
    # README: line_thin dashed 1,962 m + line_thick dashed 1,025 m (+ 3 double lines ≈ 34 m)
    assert sum(r.length_m for r in runs) == pytest.approx(1962.0 + 1025.2 + 34.5, abs=1.0)
    assert {r.pattern for r in runs} == {DashPattern.URBAN}
    for run in runs:
        if run.from_map == 0:  # exact: floor(L / 9 m) full periods, a 3 m dash kept if ≥ 1.5 m
            full, rest = divmod(run.length_m, 9.0)
            assert run.synthesised == int(full) + (min(rest, 3.0) >= 1.5)
            assert run.synthesised_span_m == pytest.approx(run.length_m)
        else:  # each filled stretch rounds by less than one dash
            assert abs(run.synthesised - run.synthesised_span_m / 9.0) <= run.from_map + 1
    untagged = sum(r.length_m for r in runs if r.from_map == 0)
    n_untagged = sum(r.synthesised for r in runs if r.from_map == 0)
    assert abs(n_untagged - untagged / 9.0) <= len(runs)


def test_karlsruhe_dashes_lie_on_their_ways_and_never_overlap(karlsruhe: Lanelet2Import) -> None:
    root = etree.parse(str(KARLSRUHE)).getroot()
    frame = karlsruhe.report.frame
    ll = {
        n.get("id"): (float(n.get("lon", "")), float(n.get("lat", ""))) for n in root.iter("node")
    }
    dashed: list[shapely.LineString] = []
    for w in root.iter("way"):
        tags = {str(t.get("k")): str(t.get("v")) for t in w.iter("tag")}
        if tags.get("type", "").startswith("line_t") and "dashed" in tags.get("subtype", ""):
            refs = [nd.get("ref") for nd in w.iter("nd")]
            dashed.append(shapely.LineString(frame.to_enu([ll[r] for r in refs])))
    ways = shapely.union_all(dashed)
    dl = karlsruhe.map[Kind.DL]
    dashes = dl.ends[dl.subtype == "dashed"]
    # within the double lines' offset (one thick line width) of the Lanelet2 ways
    assert shapely.distance(shapely.points(dashes.reshape(-1, 2)), ways).max() <= 0.25 + 1e-6
    segs = shapely.linestrings(dashes)
    tree = shapely.STRtree(segs)
    i, j = tree.query(segs, predicate="intersects")
    pairs = i < j
    overlap = shapely.length(shapely.intersection(segs[i[pairs]], segs[j[pairs]]))
    assert overlap.max(initial=0.0) < 1e-3
    assert np.all(dl.length[dl.subtype == "dashed"] <= 3.8)


def test_karlsruhe_ids_are_stable_and_unique(karlsruhe: Lanelet2Import) -> None:
    again = import_lanelet2(KARLSRUHE)
    ids = np.concatenate([karlsruhe.map[k].ids for k in Kind])
    assert len(set(ids.tolist())) == ids.size == len(karlsruhe.map)
    assert ids.min() >= 0 and ids.max() < 2**53
    for k in Kind:
        assert np.array_equal(karlsruhe.map[k].ids, again.map[k].ids)
        assert np.array_equal(karlsruhe.map[k].xy, again.map[k].xy)
    origin = karlsruhe.report.origin
    assert all(stable_id(origin[int(i)]) == i for i in ids)
    po = karlsruhe.map[Kind.PO]
    assert {origin[int(i)] for i in po.ids} == {f"way/{w}/pole/0" for w in po.extra["osm_id"]}


def test_karlsruhe_frame_and_metadata(karlsruhe: Lanelet2Import) -> None:
    meta = karlsruhe.map.metadata
    # README extent: lat 49.00179–49.01115, lon 8.41195–8.45876
    assert meta.lat0_deg == pytest.approx((49.00179 + 49.01115) / 2, abs=1e-5)
    assert meta.lon0_deg == pytest.approx((8.41195 + 8.45876) / 2, abs=1e-5)
    sha = "11561c763ed50322185139ec2dd041d6da72e1bd4e5fc3bb66f6b340d92c088f"
    assert meta.source == f"mapping_example.osm sha256:{sha}"
    assert "329 synthesised" in meta.notes and "urban 3/6 m" in meta.notes
    for k in Kind:
        assert np.all(np.isnan(karlsruhe.map[k].cov))
    other = import_lanelet2(KARLSRUHE, frame=FRAME)
    assert (other.map.metadata.lon0_deg, other.map.metadata.lat0_deg) == (8.4, 49.0)
    moved = FRAME.to_enu(karlsruhe.report.frame.to_wgs84(karlsruhe.map[Kind.PO].xy))
    assert np.abs(moved - other.map[Kind.PO].xy).max() < 1e-3


def test_karlsruhe_rural_pattern_and_pole_merge() -> None:
    rural = import_lanelet2(KARLSRUHE, pattern=DashPattern.RURAL)
    assert rural.report.dashes_from_map == 62
    assert {r.pattern for r in rural.report.runs} == {DashPattern.RURAL}
    untagged = sum(r.length_m for r in rural.report.runs if r.from_map == 0)
    n = sum(r.synthesised for r in rural.report.runs if r.from_map == 0)
    assert abs(n - untagged / 18.0) <= len(rural.report.runs)
    merged = import_lanelet2(KARLSRUHE, merge_poles_m=0.6)
    assert len(merged.map[Kind.PO]) == 15 and merged.report.poles_merged == 6


def test_read_lanelet2_default_signature() -> None:
    m = read_lanelet2(KARLSRUHE)
    assert m.counts() == {"PO": 21, "DL": 419, "PL": 64}


# --------------------------------------------------------------------------------------------
# Broken inputs: one line, naming the file and the line or element


GOOD_NODE = "<node id='1' lat='49.0' lon='8.4'/>"
TWO_NODES = GOOD_NODE + "<node id='2' lat='49.0' lon='8.41'/>"
TWO_REFS = "<nd ref='1'/><nd ref='2'/>"
BROKEN = {
    "not_osm": (
        "<?xml version='1.0'?>\n<gml/>",
        "not an OSM file: the root element is <gml>",
        ":2",
    ),
    "not_xml": ("this is not xml", "not a well-formed", ":1"),
    "missing_node": (
        f"<osm>\n{GOOD_NODE}\n<way id='7'>\n<nd ref='1'/><nd ref='5'/></way></osm>",
        "way 7 references node 5",
        ":3",
    ),
    "deleted_node": (
        f"<osm>\n{GOOD_NODE}\n<node id='5' action='delete' lat='49' lon='8'/>\n"
        "<way id='7'><nd ref='1'/><nd ref='5'/></way></osm>",
        "way 7 references node 5",
        ":4",
    ),
    "node_without_lat": (
        "<osm>\n\n<node id='3' lon='8.4'/></osm>",
        "node 3 has no valid lat/lon",
        ":3",
    ),
    "lat_out_of_range": (
        "<osm>\n<node id='3' lat='91' lon='8.4'/></osm>",
        "node 3 has lat/lon out of range",
        ":2",
    ),
    "bad_node_id": (
        "<osm>\n<node id='x' lat='49' lon='8.4'/></osm>",
        "no valid integer 'id'",
        ":2",
    ),
    "duplicate_node": (f"<osm>\n{GOOD_NODE}\n{GOOD_NODE}</osm>", "node 1 is defined twice", ":3"),
    "no_nodes": ("<osm></osm>", "has no nodes", ""),
    "entity": (
        "<?xml version='1.0'?>\n<!DOCTYPE osm [<!ENTITY x 'boom'>]>\n<osm>&x;</osm>",
        "entities",
        "",
    ),
    "external_entity": (
        "<?xml version='1.0'?>\n<!DOCTYPE osm [<!ENTITY x SYSTEM 'file:///etc/passwd'>]>\n<osm>&x;</osm>",
        "entities",
        "",
    ),
    "bad_width": (
        f"<osm>\n{TWO_NODES}\n<way id='7'>{TWO_REFS}"
        "<tag k='type' v='line_thin'/><tag k='subtype' v='solid'/>"
        "<tag k='width' v='wide'/></way></osm>",
        "way 7 has a bad 'width' tag",
        ":3",
    ),
    "half_pattern": (
        f"<osm>\n{TWO_NODES}\n<way id='7'>{TWO_REFS}"
        "<tag k='type' v='line_thin'/><tag k='subtype' v='dashed'/>"
        "<tag k='dash_length' v='3'/></way></osm>",
        "way 7: bad dash pattern",
        ":3",
    ),
    "bad_height": (
        f"<osm>\n{TWO_NODES}\n<way id='7'>{TWO_REFS}"
        "<tag k='type' v='traffic_light'/><tag k='height' v='-2'/></way></osm>",
        "way 7 has a bad 'height' tag",
        ":3",
    ),
    "bad_pole_height": (
        "<osm>\n<node id='4' lat='49' lon='8'><tag k='type' v='pole'/><tag k='height' v='x'/>"
        "</node></osm>",
        "node 4 has a bad 'height' tag",
        ":2",
    ),
    "tag_without_v": (
        f"<osm>\n{GOOD_NODE}\n<way id='7'><tag k='type'/></way></osm>",
        "<tag> without k or v",
        ":3",
    ),
}


@pytest.mark.parametrize("case", sorted(BROKEN))
def test_broken_inputs_give_one_line_format_errors(tmp_path: Path, case: str) -> None:
    text, message, line = BROKEN[case]
    path = tmp_path / f"{case}.osm"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(FormatError) as err:
        read_lanelet2(path)
    one = str(err.value)
    assert "\n" not in one
    assert f"{case}.osm{line}" in one
    assert message in one


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(FormatError, match="cannot read"):
        read_lanelet2(tmp_path / "nope.osm")
