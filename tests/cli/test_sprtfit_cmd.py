"""``lbl sprt-fit`` end to end on simulated drives written as datasets."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from cli.main import lbl
from formats.drive import write_drive
from formats.maps import write_map
from formats.vehicle_config import load_vehicle_config, write_vehicle_config
from lbl.landmarks import Kind
from tests.lbl import sprtfit_scenarios as ss


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("sprtfit")
    rates = {Kind.PO: ss.Rates(0.8, 0.2, 10.0), Kind.DL: ss.Rates(0.7, 0.2, 10.0)}
    kinds = (Kind.PO, Kind.DL, Kind.PL)
    params = ss.sim_params({**rates, Kind.PL: ss.Rates(0.9)})
    res_a, truth, cfg = ss.run(300.0, 10.0, params, 1, kinds)
    res_b, _, _ = ss.run(300.0, 10.0, params, 2, kinds)
    write_vehicle_config(cfg, d / "vehicle.xml")
    write_drive(res_a.drive, d / "a.drive", config=cfg)
    write_drive(res_b.drive, d / "b.drive", config=cfg)
    write_drive(res_a.drive.with_(reference=None), d / "noref.drive", config=cfg)
    write_map(truth, d / "truth.geojson")
    return {
        "dir": d,
        "a": d / "a.drive",
        "b": d / "b.drive",
        "noref": d / "noref.drive",
        "truth": d / "truth.geojson",
        "config": d / "vehicle.xml",
    }


def _args(files: dict[str, Path], out: Path, *drives: str) -> list[str]:
    return [
        "sprt-fit",
        *(str(files[d]) for d in drives),
        "--ground-truth",
        str(files["truth"]),
        "--config",
        str(files["config"]),
        "-o",
        str(out),
    ]


def test_fit_writes_a_valid_config_with_the_fitted_rates(
    files: dict[str, Path], tmp_path: Path
) -> None:
    out, report = tmp_path / "fitted.xml", tmp_path / "sprt.pdf"
    args = [*_args(files, out, "a", "b"), "--distance-dependent", "--report", str(report)]
    args += ["--min-events", "0"]  # this short drive has few false events: count them all
    r = CliRunner().invoke(lbl, [*args, "--json", "--bins", "8", "--horizon", "4"])
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout)
    assert summary["drives"] == ["straight-1", "straight-2"]
    assert summary["bins"] == 8 and summary["horizon"] == 4 and summary["distance_dependent"]
    fitted = load_vehicle_config(out)  # validated by the XSD on the way in
    assert fitted.sprt.distance_dependent
    entries = {(e["sensor"], e["kind"]): e for e in summary["rates"]}
    assert set(entries) == {("lidar", "PO"), ("lidar", "DL"), ("lidar", "PL")}
    for kind in (Kind.PO, Kind.DL, Kind.PL):
        e = entries[("lidar", kind.value)]
        sprt = fitted.sensor("lidar").kinds[kind].sprt
        assert sprt.p_d == pytest.approx(e["p_d"], abs=1e-6)
        assert sprt.beta_nt == pytest.approx(e["beta_nt"], abs=1e-6)
        if kind is Kind.PL:  # no clutter: no false track to be hit again, the prior stays
            assert e["beta_fa"] is None and sprt.beta_fa == e["prior"]["beta_fa"]
            assert e["beta_fa_share"] == 0.0 and e["status"] == "fitted, prior β_FA"
        else:
            assert sprt.beta_fa == pytest.approx(max(e["beta_fa"], 1e-3), abs=1e-6)
            assert e["status"] == "fitted"
        assert len(sprt.distance_bins_m) == 9 and len(sprt.p_d_bins) == 8
        ev = np.array(e["evident"])
        np.testing.assert_allclose(
            np.array(sprt.p_d_bins)[ev], np.clip(e["spline"]["p_d"], 1e-3, 1)[ev], atol=1e-6
        )
        assert sum(e["counts"]["detections"]) > 100 and e["truth_cycles"] >= 200
        assert e["prior"]["p_d"] == 0.8
    # P_D is the detection probability the simulator was given (0.8, 0.7, 0.9); PO and DL have
    # clutter, so their precision is below 1, PL has none
    for name, want in (("PO", 0.8), ("DL", 0.7), ("PL", 0.9)):
        assert abs(entries[("lidar", name)]["p_d"] - want) < 0.06, name
    assert entries[("lidar", "PO")]["precision"] < 0.99
    assert entries[("lidar", "PL")]["precision"] == 1.0
    assert summary["definition"] == "detection" and summary["degenerate"] == []
    assert summary["beta_fa_definition"] == "repeat"
    assert report.read_bytes()[:4] == b"%PDF"
    # the fitted config drives the mapping
    m = tmp_path / "map.geojson"
    r = CliRunner().invoke(lbl, ["map", str(files["a"]), "--config", str(out), "-o", str(m)])
    assert r.exit_code == 0, r.output
    assert m.exists()


def test_fit_prints_a_table(files: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "fitted.xml"
    r = CliRunner().invoke(lbl, _args(files, out, "a"))
    assert r.exit_code == 0, r.output
    lines = r.output.splitlines()
    assert lines[0].split()[:4] == ["sensor", "kind", "status", "cycles"]
    assert "P_D prior" in lines[0] and "precision" in lines[0]
    assert sum(line.startswith("lidar") for line in lines) == 3
    assert all(" fitted" in line for line in lines if line.startswith("lidar"))
    assert "fitted config" in lines[-2] and lines[-1] == f"wrote {out}"
    assert not load_vehicle_config(out).sprt.distance_dependent  # kept from --config


def test_sensors_selects_what_is_fitted_not_what_is_written(
    files: dict[str, Path], tmp_path: Path
) -> None:
    out = tmp_path / "fitted.xml"
    cfg = load_vehicle_config(files["config"])
    lidar = cfg.sensors[0]
    spare = dataclasses.replace(lidar, id=2, name="spare", enabled=True)
    with_spare = tmp_path / "two-sensors.xml"
    write_vehicle_config(dataclasses.replace(cfg, sensors=(lidar, spare)), with_spare)
    args = _args(files, out, "a")
    args[args.index("--config") + 1] = str(with_spare)
    r = CliRunner().invoke(lbl, [*args, "--sensors", "lidar", "--json"])
    assert r.exit_code == 0, r.output
    assert {e["sensor"] for e in json.loads(r.stdout)["rates"]} == {"lidar"}
    fitted = load_vehicle_config(out)
    assert fitted.sensor("lidar").enabled and fitted.sensor("spare").enabled  # as in --config
    assert fitted.sensor("spare").kinds[Kind.PO].sprt == lidar.kinds[Kind.PO].sprt  # not fitted
    assert fitted.sensor("lidar").kinds[Kind.PO].sprt != lidar.kinds[Kind.PO].sprt


def test_errors_are_one_line_and_write_nothing(files: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "fitted.xml"
    r = CliRunner().invoke(lbl, _args(files, out, "noref"))
    assert r.exit_code == 1 and r.output.count("\n") == 1 and "no reference" in r.output
    assert not out.exists()
    bad = [*_args(files, out, "a")]
    bad[bad.index("--ground-truth") + 1] = str(files["config"])  # an .xml is not a map
    r = CliRunner().invoke(lbl, bad)
    assert r.exit_code == 2 and "lbl: error" in r.output and not out.exists()
    r = CliRunner().invoke(lbl, [*_args(files, out, "a"), "--sensors", "nope"])
    assert r.exit_code == 2 and "unknown sensor" in r.output
    r = CliRunner().invoke(lbl, [*_args(files, out, "a"), "--horizon", "1"])
    assert r.exit_code == 2  # a usage error


def test_too_little_evidence_keeps_the_prior_and_degenerate_fits_are_refused(
    files: dict[str, Path], tmp_path: Path
) -> None:
    out = tmp_path / "fitted.xml"
    prior = load_vehicle_config(files["config"])
    r = CliRunner().invoke(lbl, [*_args(files, out, "a"), "--min-evidence", "100000", "--json"])
    assert r.exit_code == 0, r.output
    assert {e["status"] for e in json.loads(r.stdout)["rates"]} == {"kept (no evidence)"}
    for kind in (Kind.PO, Kind.DL, Kind.PL):
        assert load_vehicle_config(out).sensor("lidar").kinds[kind].sprt == (
            prior.sensor("lidar").kinds[kind].sprt
        )
    # a prior whose PO can never confirm a track (β_NT/β_FA < e^B): refused, nothing written
    lidar = prior.sensors[0]
    bad = dataclasses.replace(
        lidar.kinds[Kind.PO], sprt=dataclasses.replace(lidar.kinds[Kind.PO].sprt, beta_nt=0.001)
    )
    broken = tmp_path / "broken.xml"
    write_vehicle_config(
        dataclasses.replace(
            prior, sensors=(dataclasses.replace(lidar, kinds={**lidar.kinds, Kind.PO: bad}),)
        ),
        broken,
    )
    args = _args(files, out := tmp_path / "refused.xml", "a")
    args[args.index("--config") + 1] = str(broken)
    r = CliRunner().invoke(lbl, [*args, "--min-evidence", "100000"])
    assert r.exit_code == 1 and r.output.count("\n") == 1, r.output
    assert "degenerate" in r.output and "lidar/PO" in r.output and not out.exists()
    r = CliRunner().invoke(lbl, [*args, "--min-evidence", "100000", "--allow-degenerate"])
    assert r.exit_code == 0 and out.exists()


def test_the_dissertation_definition_writes_the_precision(
    files: dict[str, Path], tmp_path: Path
) -> None:
    out = tmp_path / "fitted.xml"
    r = CliRunner().invoke(lbl, [*_args(files, out, "a"), "--definition", "dissertation", "--json"])
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout)
    assert summary["definition"] == "dissertation"
    po = next(e for e in summary["rates"] if e["kind"] == "PO")
    assert po["p_d"] == po["precision"]
    assert load_vehicle_config(out).sensor("lidar").kinds[Kind.PO].sprt.p_d == pytest.approx(
        po["precision"], abs=1e-6
    )
    # and β_FA by the dissertation's (spec §10's) counting with it: the share of re-detections
    assert summary["beta_fa_definition"] == "share"
    assert all(e["beta_fa"] == e["beta_fa_share"] for e in summary["rates"])


@pytest.mark.parametrize("choice", ["share", "repeat"])
def test_beta_fa_chooses_what_is_written(
    files: dict[str, Path], tmp_path: Path, choice: str
) -> None:
    out = tmp_path / "fitted.xml"
    args = [*_args(files, out, "a"), "--beta-fa", choice, "--min-events", "0", "--json"]
    r = CliRunner().invoke(lbl, args)
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout)
    assert summary["beta_fa_definition"] == choice
    po = next(e for e in summary["rates"] if e["kind"] == "PO")
    c = po["counts"]
    # clutter repeated now and then: both shares have events, and they are not the same
    assert sum(c["redetections_false"]) > 0 and sum(c["false_detections"]) > 0
    assert po["beta_fa_share"] is not None and po["beta_fa"] is not None
    assert (po["beta_fa"] == po["beta_fa_share"]) == (choice == "share")
    written = load_vehicle_config(out).sensor("lidar").kinds[Kind.PO].sprt.beta_fa
    assert written == pytest.approx(max(po["beta_fa"], 1e-3), abs=1e-6)


def test_installed_command_runs(files: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "fitted.xml"
    exe = Path(sys.executable).with_name("lbl")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "cli.main"]
    p = subprocess.run(
        [*cmd, "-q", *_args(files, out, "a"), "--json"],
        capture_output=True,
        text=True,
        check=False,
        timeout=120,
    )
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["output"] == str(out) and out.exists()
