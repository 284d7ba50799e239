"""The scenarios of the localisation battery (lbl.simulation.scenarios) and the GNSS events."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from formats.vehicle_config import bundled_vehicle_config
from lbl.errors import ConfigError
from lbl.landmarks import Kind, Landmark, LandmarkMap, LandmarkTable, Level, MapMetadata
from lbl.simulation import scenarios as sc
from lbl.simulation.motion import simulate_gnss
from lbl.simulation.params import GnssParams, SimParams, WorldParams
from tests.lbl.test_simulation_motion import straight


def _map(n: int = 40) -> LandmarkMap:
    """Poles every 10 m beside a road along x, dashes on it, one long solid line."""

    def lm(kind: Kind, subtype: str, xy: list[list[float]]) -> Landmark:
        return Landmark(kind, subtype, np.array(xy), level=Level.MAP)

    po = [lm(Kind.PO, "pole", [[10.0 * i, 5.0]]) for i in range(n)]
    dl = [lm(Kind.DL, "dashed", [[10.0 * i, 0.0], [10.0 * i + 3, 0.0]]) for i in range(n)]
    pl = [lm(Kind.PL, "solid", [[0.0, -2.0], [10.0 * n, -2.0]])]
    tables = {k: LandmarkTable.from_landmarks(k, rows) for k, rows in
              ((Kind.PO, po), (Kind.DL, dl), (Kind.PL, pl))}  # fmt: skip
    return LandmarkMap(tables, MapMetadata(10.0, 52.0))


def test_every_scenario_is_listed_by_name_and_letter() -> None:
    assert [s.letter for s in sc.SCENARIOS.values()] == list("abcdefgh")
    assert sc.get_scenario("e") is sc.get_scenario("landmark-gap")
    with pytest.raises(ConfigError, match="unknown scenario"):
        sc.get_scenario("nope")
    for s in sc.SCENARIOS.values():
        bundled_vehicle_config(s.vehicle)  # every vehicle named ships


def test_a_landmark_gap_clears_the_corridor_and_cuts_solid_lines() -> None:
    lmap = _map()
    route = np.column_stack([np.linspace(0, 400, 401), np.zeros(401)])
    out, cut = sc.blank_stretch(lmap, route, 100.0, 150.0, margin_m=10.0)
    for kind in (Kind.PO, Kind.DL):
        x = out[kind].anchor[:, 0]
        assert not np.any((x > 100.0) & (x < 250.0))
    pieces = out[Kind.PL]
    assert len(pieces) == 2
    assert pieces.vertices(0)[:, 0].max() == pytest.approx(100.0)
    assert pieces.vertices(1)[:, 0].min() == pytest.approx(250.0)
    assert pieces.length[0] == pytest.approx(100.0)  # recomputed for the piece
    assert cut == 15 + 14 + 1  # dashes at 100…240 m, poles at 110…240 m, the solid line


def test_a_changed_world_removes_moves_and_adds_the_shares_asked() -> None:
    lmap = _map(100)
    later, log = sc.changed_map(lmap, sc.MapChanges(), np.random.default_rng(1))
    kinds = {c.kind for c in log}
    assert kinds <= set(Kind)
    by = {ch: [c for c in log if c.change == ch and c.kind is Kind.PO] for ch in sc.CHANGE_KINDS}
    assert len(by["removed"]) == 10 and len(by["moved"]) == 5 and len(by["added"]) == 5
    assert len(later[Kind.PO]) == 100 - 10 + 5
    assert all(1.0 <= np.hypot(c.dx_m, c.dy_m) <= 2.0 for c in by["moved"])
    assert not [c for c in log if c.change == "added" and c.kind is Kind.PL]
    again, log2 = sc.changed_map(lmap, sc.MapChanges(), np.random.default_rng(1))
    assert log2 == log and np.array_equal(again[Kind.PO].xy, later[Kind.PO].xy)


def test_scheduled_gnss_outages_and_offsets() -> None:
    traj = straight(60.0, 100.0)
    p = GnssParams(
        multipath_per_h_rural=0.0,
        outages_per_h=0.0,
        outage_windows_s=((10.0, 5.0),),
        offset_windows=((30.0, 10.0, 5.0, -3.0),),
    )
    g = simulate_gnss(traj, p, np.random.default_rng(2))
    rel = (g.t_ns - traj.t_ns[0]) * 1e-9
    assert not np.any((rel >= 10.0) & (rel < 15.0))
    inside = (rel >= 30.5) & (rel < 39.5)
    base = simulate_gnss(traj, replace(p, offset_windows=()), np.random.default_rng(2))
    assert np.allclose(g.xy_enu[inside] - base.xy_enu[inside], [5.0, -3.0])
    assert np.allclose(g.xy_enu[rel < 29.5], base.xy_enu[rel < 29.5])


def test_localisation_params_apply_the_scenarios_gnss() -> None:
    rng = np.random.default_rng(3)
    canyon = sc.localisation_params(sc.get_scenario("d"), SimParams(), rng)
    (window,) = canyon.gnss.offset_windows
    assert window[:2] == (60.0, 120.0) and np.hypot(*window[2:]) == pytest.approx(5.0)
    outage = sc.localisation_params(sc.get_scenario("c"), SimParams(), rng)
    assert outage.gnss.outage_windows_s == ((100.0, 60.0),)
    multipath = sc.localisation_params(sc.get_scenario("b"), SimParams(), rng)
    assert multipath.gnss.multipath_jump_m == (2.0, 10.0)


def test_a_scenario_runs_both_drives_deterministically() -> None:
    scn = replace(sc.get_scenario("stale-map"), world=WorldParams(length_km=0.5))
    truth, route = sc.scenario_world(scn, 4)
    config = bundled_vehicle_config("test-vehicle")
    params = SimParams()
    a = sc.run_scenario(scn, truth, route, config, params, seed=4)
    b = sc.run_scenario(scn, truth, route, config, params, seed=4)
    assert np.array_equal(a.localisation.drive.gnss.t_ns, b.localisation.drive.gnss.t_ns)
    assert a.changes == b.changes and a.changes
    assert len(a.later) != len(a.truth)
    meta = a.metadata("procedural")
    assert meta["changes"] == {c: sum(x.change == c for x in a.changes) for c in sc.CHANGE_KINDS}
    assert a.mapping.drive.drive_id == "stale-map-4-mapping"
