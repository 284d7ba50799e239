"""lbl.map_update: a map updated by new drives — kept ids, removed, added and moved landmarks."""

from __future__ import annotations

import numpy as np
import pytest

from lbl.errors import InputError
from lbl.fleet import FleetConfig, fuse_drive_maps
from lbl.frames import FloatArray
from lbl.landmarks import Kind, LandmarkMap
from lbl.map_update import update_map
from tests.lbl.test_fleet import CFG, _drive_map, _world

Changed = tuple[LandmarkMap, FloatArray, FloatArray, np.random.Generator, dict[str, FloatArray]]


def _changed_world(seed: int) -> Changed:
    """A map of 3 drives, and the world later: 2 poles gone, 2 moved by 1 m, 2 new."""
    rng = np.random.default_rng(seed)
    poles, dashes = _world(rng)
    old = fuse_drive_maps([_drive_map(poles, dashes, rng=rng, t0=i) for i in range(3)], CFG).map
    later = poles.copy()
    removed, moved = [3, 10], [5, 20]
    later[moved] += [1.0, 0.0]  # moved by 1 m
    added = np.array([[150.0, 5.0], [305.0, -5.0]])
    keep = np.ones(len(later), dtype=bool)
    keep[removed] = False
    world = np.concatenate([later[keep], added])
    truth = {"removed": poles[removed], "moved": poles[moved], "added": added}
    return old, world, dashes, rng, truth


def test_removed_added_and_moved_are_found_and_the_rest_keep_their_ids() -> None:
    old, world, dashes, rng, truth = _changed_world(7)
    drives = [_drive_map(world, dashes, rng=rng, t0=100 + i) for i in range(3)]
    res = update_map(old, drives, CFG)
    assert res.counts() == {"kept": 80, "removed": 2, "added": 2, "moved": 2}
    by = {c: [r for r in res.changes if r.change == c] for c in ("removed", "added", "moved")}
    for change, where in truth.items():
        old_place = change == "moved"
        got = np.array([[r.old_x_m, r.old_y_m] if old_place else [r.x_m, r.y_m]
                        for r in by[change]])  # fmt: skip
        d = np.hypot(*(got[:, None] - np.asarray(where)[None]).transpose(2, 0, 1)).min(axis=1)
        assert np.all(d < 0.2), change
    new_po, old_po = res.map[Kind.PO], old[Kind.PO]
    gone = {r.id for r in by["removed"]}
    assert set(old_po.ids) - gone <= set(new_po.ids)  # every kept and moved pole keeps its id
    assert {r.id for r in by["added"]} == set(new_po.ids) - set(old_po.ids)
    assert all(r.id in set(old_po.ids) for r in by["moved"])
    assert min(r.id for r in by["added"]) > old_po.ids.max()
    assert all(r.change_score >= 4.6 for r in by["removed"])


def test_a_landmark_that_moved_before_its_misses_make_a_removal_is_moved() -> None:
    """A pole the first drives mapped once in three (its pass rate: seven misses to a removal)
    moves by a metre: the three later drives see it only at its new place, and confirm it
    there. One pole moved, not a new one beside an old one that is still believed."""
    rng = np.random.default_rng(9)
    poles, dashes = _world(rng)
    rare = np.ones(len(poles), dtype=bool)
    rare[5] = False
    old = fuse_drive_maps(
        [_drive_map(poles if i == 0 else poles[rare], dashes, rng=rng, t0=i) for i in range(3)],
        CFG,
    ).map
    later = poles.copy()
    later[5] += [1.0, 0.0]
    res = update_map(old, [_drive_map(later, dashes, rng=rng, t0=100 + i) for i in range(3)], CFG)
    moved = [r for r in res.changes if r.change == "moved"]
    assert res.counts()["added"] == 0 and res.counts()["removed"] == 0
    assert len(moved) == 1 and abs(moved[0].old_x_m - poles[5, 0]) < 0.2
    assert abs(moved[0].x_m - later[5, 0]) < 0.2
    assert len(res.map[Kind.PO]) == len(poles)  # no second pole beside the old one


def test_one_drive_that_misses_a_landmark_does_not_remove_it() -> None:
    """A single miss (a parked car, a wet road) is not a change: three in a row are."""
    old, world, dashes, rng, _ = _changed_world(8)
    res = update_map(old, [_drive_map(world, dashes, rng=rng, t0=100)], CFG)
    assert res.counts()["removed"] == 0
    fc = FleetConfig()
    assert -2 * fc.miss < 4.6 < -3 * fc.miss  # the detector's arithmetic, as documented


def test_no_drive_is_an_error() -> None:
    old = _changed_world(9)[0]
    with pytest.raises(InputError, match="no drive"):
        update_map(old, [], CFG)
