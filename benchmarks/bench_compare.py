"""Map comparison speed (``lbl compare``, spec §9): windows per second on two synthetic 20 km
maps, against a naive implementation in the same run.

The maps: a 20 km winding road with a dashed centre line (6 m / 12 m → DL), solid edge lines in
200 m pieces (PL) and poles on both sides every 40 m (PO); the second map is a perturbed copy
(jitter, removals, far moves, spurious additions). Windows every 50 m, radius 75 m.

The naive baseline selects each window's landmarks by brute force, clips the polylines one
window at a time, evaluates all pairs of the window and runs the dense greedy matcher per window
(``tests/lbl/synthetic_compare_maps.naive_window_counts``). Both must give identical counts.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from lbl.compare import CompareConfig, compare_maps
from lbl.config import AssociationConfig
from lbl.distances import cost_matrix
from lbl.landmarks import Kind
from tests.lbl.synthetic_compare_maps import naive_window_counts, perturb, road_map


def _best_of(n: int, fn: object) -> float:
    best = float("inf")
    for _ in range(n):
        t0 = time.perf_counter()
        fn()  # type: ignore[operator]
        best = min(best, time.perf_counter() - t0)
    return best


def run() -> list[str]:
    """Time the indexed comparison and the naive one on the same two 20 km maps."""
    rng = np.random.default_rng(2017)
    a, path = road_map(rng, 20_000.0)
    b, _ = perturb(rng=rng, m=a)
    cfg = CompareConfig()
    lines = [
        f"maps: A {len(a)} landmarks {a.counts()}, B {len(b)} landmarks {b.counts()}, 20 km",
    ]
    res = compare_maps(a, b, cfg, path)
    w = res.n_windows
    t_full = _best_of(3, lambda: compare_maps(a, b, cfg, path))
    no_ap = dataclasses.replace(cfg, chamfer=False)
    t_fast = _best_of(3, lambda: compare_maps(a, b, no_ap, path))
    t0 = time.perf_counter()
    naive = naive_window_counts(a, b, res.centres_xy_enu, cfg)
    t_naive = time.perf_counter() - t0
    same = all(
        np.array_equal(naive[k][0], res.windows[k.value].n_a)
        and np.array_equal(naive[k][1], res.windows[k.value].n_b)
        and np.array_equal(naive[k][2], res.windows[k.value].rp)
        for k in cfg.kinds
    )
    lines += [
        f"windows: {w} (step {cfg.step_m:g} m, radius {cfg.radius_m:g} m)",
        f"compare_maps, windows + global matching: {t_fast:.2f} s = {w / t_fast:.0f} windows/s",
        f"compare_maps with Chamfer AP as well: {t_full:.2f} s = {w / t_full:.0f} windows/s",
        f"naive per-window all-pairs: {t_naive:.2f} s = {w / t_naive:.1f} windows/s",
        f"speed-up (windows + global vs naive windows only): {t_naive / t_fast:.1f}x; "
        f"identical window counts: {'yes' if same else 'NO'}",
    ]
    assoc = AssociationConfig()
    for kind in (Kind.PO, Kind.DL, Kind.PL):
        ta, tb = a[kind], b[kind]
        t_idx = _best_of(3, lambda ta=ta, tb=tb: cost_matrix(ta, tb, assoc))
        t_all = _best_of(1, lambda ta=ta, tb=tb: cost_matrix(ta, tb, assoc, all_pairs=True))
        lines.append(
            f"cost_matrix {kind.value} {len(ta)}x{len(tb)}: k-d/STR index {t_idx * 1e3:.1f} ms, "
            f"all pairs {t_all * 1e3:.0f} ms ({t_all / t_idx:.0f}x)"
        )
    return lines


if __name__ == "__main__":
    for line in run():
        print(line)
