"""``lbl convert`` and ``lbl info`` through click's runner and one real shell pipeline."""

from __future__ import annotations

import json
import shutil
import sqlite3
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest
from click.testing import CliRunner

from cli.main import lbl
from formats.maps import read_map, write_map
from lbl.landmarks import LandmarkMap
from tests.formats.random_map_samples import assert_maps_equal, random_map
from tests.formats.test_map_gml import BOMB


@pytest.fixture
def gml(tmp_path: Path) -> Path:
    path = tmp_path / "a.gml"
    write_map(random_map(3, (5, 8, 4)), path)
    return path


def _run(*args: str) -> tuple[int, str, str]:
    result = CliRunner().invoke(lbl, list(args))
    return result.exit_code, result.stdout, result.stderr


def _one_line_error(code: int, err: str, status: int = 1) -> str:
    assert code == status, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("lbl: error: "), err
    return lines[0]


def test_convert_chain_keeps_the_map(tmp_path: Path, gml: Path) -> None:
    want = random_map(3, (5, 8, 4))
    previous = gml
    for suffix in (".geojson", ".gpkg", ".csv", ".gml"):
        out = tmp_path / f"b{suffix}"
        code, stdout, _err = _run("convert", str(previous), str(out))
        assert code == 0, _err
        assert "converted 17 landmarks (PO 5, DL 8, PL 4)" in stdout
        previous = out
    assert_maps_equal(read_map(previous), want, xy_tol_m=1e-3)


def test_convert_to_nds_and_back(tmp_path: Path, gml: Path) -> None:
    code, _out, err = _run("convert", str(gml), str(tmp_path / "b.nds"))
    assert code == 0, err
    code, _out, err = _run("convert", str(tmp_path / "b.nds"), str(tmp_path / "c.geojson"))
    assert code == 0, err
    got = read_map(tmp_path / "c.geojson")
    assert_maps_equal(got, random_map(3, (5, 8, 4)), xy_tol_m=1e-2, quantised=True)


def test_convert_to_stdout(tmp_path: Path, gml: Path) -> None:
    code, stdout, err = _run("convert", str(gml), "-", "--to", "geojson")
    assert code == 0, err
    doc = json.loads(stdout)
    assert len(doc["features"]) == 17
    assert "standard output" in err


def test_convert_explicit_formats(tmp_path: Path, gml: Path) -> None:
    odd = tmp_path / "map.xml"
    code, _out, err = _run("convert", str(gml), str(odd), "--to", "gml")
    assert code == 0, err
    code, _out, err = _run("convert", str(odd), str(tmp_path / "m.csv"), "--from", "gml")
    assert code == 0, err
    assert read_map(tmp_path / "m.csv").counts() == {"PO": 5, "DL": 8, "PL": 4}


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["-"], "needs a format (give --to gml, geojson or csv)"),
        (["-", "--to", "nds"], "nds is a binary format"),
        (["out.shp"], "unknown map file extension '.shp'"),
    ],
)
def test_convert_usage_errors(gml: Path, args: list[str], message: str) -> None:
    code, stdout, err = _run("convert", str(gml), *args)
    assert message in _one_line_error(code, err, status=2)  # usage mistakes exit 2
    assert stdout == ""


def _hostile_inputs(tmp_path: Path) -> dict[str, Path]:
    bomb = tmp_path / "bomb.gml"
    bomb.write_text(BOMB)
    foreign = tmp_path / "foreign.nds"
    con = sqlite3.connect(foreign)
    con.execute("CREATE TABLE meta (key TEXT, value TEXT)")
    con.execute("INSERT INTO meta VALUES ('format', 'somebody-else')")
    con.commit()
    con.close()
    nokind = tmp_path / "nokind.geojson"
    nokind.write_text(
        json.dumps(
            {
                "type": "FeatureCollection",
                "features": [
                    {
                        "type": "Feature",
                        "geometry": {"type": "Point", "coordinates": [8.4, 49.0]},
                        "properties": {"subtype": "pole"},
                    }
                ],
            }
        )
    )
    truncated = tmp_path / "truncated.gml"
    write_map(random_map(0, (3, 3, 3)), tmp_path / "full.gml")
    truncated.write_bytes((tmp_path / "full.gml").read_bytes()[:900])
    text = tmp_path / "text.nds"
    text.write_text("not a database at all\n" * 50)
    return {
        "entity": bomb,
        "somebody-else": foreign,
        "missing required property 'kind'": nokind,
        "not a well-formed": truncated,
        "not an SQLite database": text,
    }


@pytest.mark.parametrize("command", ["convert", "info"])
def test_hostile_inputs_give_one_line_and_exit_1(tmp_path: Path, command: str) -> None:
    for message, path in _hostile_inputs(tmp_path).items():
        args = [command, str(path)] + (
            [str(tmp_path / "out.geojson")] if command == "convert" else []
        )
        code, _out, err = _run(*args)
        line = _one_line_error(code, err)
        assert message in line and str(path) in line
    assert not (tmp_path / "out.geojson").exists()


def test_info_human_and_json(tmp_path: Path, gml: Path) -> None:
    nds = tmp_path / "a.nds"
    write_map(read_map(gml), nds)
    code, out, err = _run("info", str(nds))
    assert code == 0, err
    assert "NDS-like SQLite" in out and "landmarks  17: PO 5" in out
    assert "per km of marking" in out and "B per landmark" in out
    code, out, err = _run("info", str(nds), "--json")
    assert code == 0, err
    data = json.loads(out)
    assert data["type"] == "map" and data["format"] == "nds" and data["landmarks"] == 17
    assert data["by_kind"]["PL"]["count"] == 4
    assert data["file_size_bytes"] == nds.stat().st_size
    assert "placed" not in _run("info", str(nds))[1]  # a map without a registration σ


def test_info_tells_how_well_a_fused_map_is_placed(tmp_path: Path, gml: Path) -> None:
    m = read_map(gml)
    fused = tmp_path / "fused.gpkg"
    write_map(LandmarkMap(m.tables, replace(m.metadata, registration_sigma_m=0.2261)), fused)
    code, out, err = _run("info", str(fused))
    assert code == 0, err
    assert "placed     to 0.226 m per axis as a whole" in out


def test_info_dispatches_drive_folders(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from cli import info_cmd

    seen: list[Path] = []

    def fake_drive_info(path: Path) -> dict[str, object]:
        seen.append(path)
        return {"streams": {"gnss": 10}, "duration_s": 1.5}

    monkeypatch.setattr(info_cmd, "_drive_info", fake_drive_info)
    drive = tmp_path / "x.drive"
    drive.mkdir()
    code, out, err = _run("info", str(drive), "--json")
    assert code == 0, err
    assert json.loads(out) == {"type": "drive", "streams": {"gnss": 10}, "duration_s": 1.5}
    assert seen == [drive]


def test_generic_rendering_of_nested_figures() -> None:
    from cli.info_cmd import _render_generic

    lines = _render_generic({"a": 1, "b": {"c": "x"}})
    assert lines == ["a: 1", "b:", "  c: x"]


def test_info_on_an_empty_drive_folder_is_one_line(tmp_path: Path) -> None:
    drive = tmp_path / "x.drive"
    drive.mkdir()
    code, _out, err = _run("info", str(drive))
    assert "map file" not in _one_line_error(code, err)


def test_info_on_a_plain_folder(tmp_path: Path) -> None:
    code, _out, err = _run("info", str(tmp_path))
    assert "unknown map file extension" in _one_line_error(code, err, status=2)


def _lbl_executable() -> str:
    exe = Path(sys.executable).with_name("lbl")
    found = str(exe) if exe.exists() else shutil.which("lbl")
    if found is None:  # pragma: no cover - lbl is installed in the dev venv
        pytest.skip("the lbl console script is not installed")
    return found


def test_shell_pipeline_with_the_installed_lbl(tmp_path: Path, gml: Path) -> None:
    """``lbl convert a.gml - --to geojson | python -c 'count the features'``."""
    counter = "import json, sys; print(len(json.load(sys.stdin)['features']))"
    lbl_exe = _lbl_executable()
    cmd = f"'{lbl_exe}' convert '{gml}' - --to geojson | '{sys.executable}' -c \"{counter}\""
    proc = subprocess.run(
        ["bash", "-o", "pipefail", "-c", cmd], capture_output=True, text=True, check=False
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "17"
    assert "converted 17 landmarks" in proc.stderr


def test_to_a_format_the_name_contradicts_is_refused(tmp_path: Path, gml: Path) -> None:
    out = tmp_path / "x.gml"
    r = CliRunner().invoke(lbl, ["convert", str(gml), str(out), "--to", "nds"])
    assert r.exit_code == 2 and "named .gml but --to nds" in r.output
    assert not out.exists()
    r = CliRunner().invoke(lbl, ["convert", str(gml), str(tmp_path / "x.map"), "--to", "nds"])
    assert r.exit_code == 0, r.output  # no map extension: --to says what it is
