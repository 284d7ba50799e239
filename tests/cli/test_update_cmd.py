"""``lbl update`` end to end on hand-made drives: a pole gone, a pole new, the rest kept."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from click.testing import CliRunner

from cli.main import lbl
from formats.drive import write_drive
from formats.maps import read_map
from formats.vehicle_config import write_vehicle_config
from lbl.landmarks import Kind, Landmark
from tests.lbl import tfm_scenarios as sc


def _drives(folder: Path) -> tuple[Path, list[Path], Path]:
    cfg = sc.config(sc.sensor("lidar", [Kind.PO]))
    before = [np.array([[30.0 + 12 * i, 3.0 * (-1) ** i]]) for i in range(5)]
    later = [p for i, p in enumerate(before) if i != 2] + [np.array([[52.0, -3.0]])]
    write_vehicle_config(cfg, folder / "vehicle.xml")
    old = folder / "old.drive"
    lms = [Landmark(Kind.PO, "pole", p) for p in before]
    write_drive(sc.Scenario(lms, noise_m=0.02, seed=1).drive(cfg), old, config=cfg)
    new = []
    for seed in (2, 3, 4):
        path = folder / f"new{seed}.drive"
        lms = [Landmark(Kind.PO, "pole", p) for p in later]
        write_drive(sc.Scenario(lms, noise_m=0.02, seed=seed).drive(cfg), path, config=cfg)
        new.append(path)
    return old, new, folder / "vehicle.xml"


def test_update_finds_the_pole_gone_and_the_new_one(tmp_path: Path) -> None:
    old, new, cfg = _drives(tmp_path)
    m0 = tmp_path / "m0.gpkg"
    r = CliRunner().invoke(lbl, ["map", str(old), "--config", str(cfg), "-o", str(m0)])
    assert r.exit_code == 0, r.output
    m1, changes, pdf = tmp_path / "m1.gpkg", tmp_path / "changes.geojson", tmp_path / "u.pdf"
    args = ["update", str(m0), *map(str, new), "--config", str(cfg), "-o", str(m1),
            "--changes", str(changes), "--report", str(pdf), "--json"]  # fmt: skip
    r = CliRunner().invoke(lbl, args)
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout)
    assert summary["changes"] == {"kept": 4, "removed": 1, "added": 1, "moved": 0}
    assert pdf.read_bytes()[:4] == b"%PDF" and str(pdf) in summary["written"]
    before, after = read_map(m0)[Kind.PO], read_map(m1)[Kind.PO]
    assert len(after) == 5 and set(before.ids) - set(after.ids) != set()
    assert len(set(before.ids) & set(after.ids)) == 4  # the kept poles keep their ids
    feats = json.loads(changes.read_text())["features"]
    kinds = sorted(f["properties"]["change"] for f in feats)
    assert kinds == ["added", "kept", "kept", "kept", "kept", "removed"]
    gone = next(f for f in feats if f["properties"]["change"] == "removed")
    assert gone["properties"]["drives_in_view"] == 3 and gone["properties"]["drives_seen"] == 0


def test_update_refuses_what_it_cannot_write(tmp_path: Path) -> None:
    old, new, cfg = _drives(tmp_path)
    m0 = tmp_path / "m0.gpkg"
    CliRunner().invoke(lbl, ["map", str(old), "--config", str(cfg), "-o", str(m0)])
    base = ["update", str(m0), str(new[0]), "--config", str(cfg), "-o", str(tmp_path / "m1.gpkg")]
    r = CliRunner().invoke(lbl, [*base, "--changes", str(tmp_path / "c.txt")])
    assert r.exit_code == 2 and "--changes" in r.output
    r = CliRunner().invoke(lbl, ["update", str(m0), str(new[0]), str(new[0]), "-o",
                                 str(tmp_path / "m1.gpkg")])  # fmt: skip
    assert r.exit_code == 2 and "twice" in r.output
    r = CliRunner().invoke(lbl, ["update", str(m0), str(new[0]), "-o", str(m0)])
    assert r.exit_code == 2 and "overwrite the input" in r.output
    assert not (tmp_path / "m1.gpkg").exists()
