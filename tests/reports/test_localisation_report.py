"""The localisation report (spec §8 plots) on a synthetic evaluation."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from lbl.evaluation import Evaluation, PoseSeries, evaluate
from lbl.motion import MotionBuffer
from reports.localisation_report import Diagnostics, write_localisation_report
from tests.lbl import localise_scenarios as ls

S = 1_000_000_000


def _pages(pdf: Path) -> int:
    return len(re.findall(rb"/Type\s*/Page[^s]", pdf.read_bytes()))


def _evaluation(with_gnss: bool = True, with_cov: bool = True) -> tuple[Evaluation, MotionBuffer]:
    world = ls.make_world(400.0, seed=1)
    lane = world.centre_enu + np.array([0.0, -1.75])
    n = 900
    t = np.arange(n, dtype=np.int64) * (S // 10)
    idx = np.linspace(0, lane.shape[0] - 2, n).astype(int)
    d = lane[idx + 1] - lane[idx]
    poses = np.column_stack([lane[idx], np.arctan2(d[:, 1], d[:, 0])])
    ref = MotionBuffer(t, poses, frame="enu")
    rng = np.random.default_rng(0)
    est = poses.copy()
    est[:, :2] += rng.normal(0.0, 0.15, (n, 2))
    est[:30, :2] += 2.0  # a cold start
    cov = np.zeros((n, 3, 3))
    cov[:, 0, 0] = cov[:, 1, 1] = 0.15**2
    cov[:, 2, 2] = math.radians(0.5) ** 2
    supported = np.ones(n, dtype=bool)
    supported[600:700] = False  # a landmark gap: no protection claimed
    hpl = np.where(supported, 0.6, np.inf)
    lbl = PoseSeries.build(
        "LbL", t, est, cov if with_cov else None,
        hpl_m=hpl if with_cov else None, supported=supported if with_cov else None,
    )  # fmt: skip
    gnss = None
    if with_gnss:
        g = poses.copy()
        g[:, :2] += 1.2 + rng.normal(0.0, 0.1, (n, 2))
        g[400:450, 0] += 4.0
        gnss = PoseSeries.build("GNSS", t, g)
    return evaluate(lbl, ref, gnss), ref


def test_the_report_has_every_page(tmp_path: Path) -> None:
    ev, _ = _evaluation()
    world = ls.make_world(400.0, seed=1)
    diag = Diagnostics(
        t_ns=ev.lbl.errors.t_ns,
        particles=np.linspace(1000, 200, len(ev.lbl.errors)),
        ess=np.full(len(ev.lbl.errors), 80.0),
        observations=np.full(len(ev.lbl.errors), 5.0),
    )
    out = tmp_path / "loc.pdf"
    write_localisation_report(
        ev, out, lmap=world.ground_truth_map(), diagnostics=diag, settings={"seed": 3}
    )
    assert out.read_bytes().startswith(b"%PDF")
    # at a glance, summary, scatter, trajectory, over time, Stanford diagram, distributions,
    # boxplots, internals, recoveries
    assert _pages(out) == 10
    assert ev.lbl.recoveries and ev.jumps_t_ns.size == 2
    i = ev.lbl.integrity
    assert i is not None and i.unavailable == 100 and i.n == len(ev.lbl.errors)
    assert i.nominal + i.misleading + i.hazardous + i.unavailable == i.n


def test_the_report_without_gnss_covariance_or_internals(tmp_path: Path) -> None:
    ev, _ = _evaluation(with_gnss=False, with_cov=False)
    assert ev.gnss is None and not ev.lbl.recoveries
    out = tmp_path / "loc.pdf"
    write_localisation_report(ev, out)
    assert _pages(out) == 7  # no Stanford diagram, internals or recoveries


def test_the_map_legend_counts_the_shown_and_the_map_landmarks() -> None:
    import matplotlib.pyplot as plt

    from lbl.landmarks import Kind
    from reports.localisation_report import _draw_map

    lmap = ls.make_world(400.0, seed=1).ground_truth_map()
    n = len(lmap[Kind.PO])
    a = lmap[Kind.PO].anchor
    fig, ax = plt.subplots()
    x_mid = float(np.median(a[:, 0]))
    _draw_map(ax, lmap, (float(a[:, 0].min()) - 1, -1e6, x_mid, 1e6))
    shown = int(np.sum(a[:, 0] <= x_mid))
    labels = ax.get_legend_handles_labels()[1]
    plt.close(fig)
    assert f"map PO ({shown} of {n} shown)" in labels


def test_a_failed_report_leaves_no_file(tmp_path: Path) -> None:
    from lbl.errors import FormatError

    ev, _ = _evaluation()
    with pytest.raises(FormatError):
        write_localisation_report(ev, tmp_path / "missing" / "loc.pdf")
    assert not (tmp_path / "missing").exists()
