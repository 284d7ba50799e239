"""The hostile-input corpus of issue [hostile] 9., generated: every reader with broken files,
every command with options out of range and with outputs it must refuse.

A :class:`Case` names what it breaks, how it breaks it (``prepare``: in a copy of the good
files), the command line (``{name}`` placeholders filled with the copies' paths), the exit
status (1: bad data, 2: a usage mistake) and the path the error line must name. The test
(``tests/test_hostile_corpus.py``) runs every case in one process and asserts the status, a
single error line naming that path, no traceback, nothing written at the outputs and every
input unchanged.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: The good files every case starts from (made once by :func:`make_good_files`).
MAP_FORMATS = ("gml", "nds", "csv", "gpkg", "geojson", "osm")
TABLES = ("gnss", "egomotion", "reference")


@dataclass(frozen=True)
class Case:
    """One hostile input: ``prepare(folder)`` breaks the copy in ``folder``; ``args`` are the
    command line (``{file}`` placeholders: the copies' paths, see :func:`paths`); ``status``
    the exit status; ``names`` the placeholder of the path the error must name."""

    id: str
    args: tuple[str, ...]
    status: int
    names: str
    prepare: Callable[[Path], None] = lambda folder: None


def paths(folder: Path) -> dict[str, str]:
    """The placeholders of a case folder."""
    out = {f"map_{f}": str(folder / f"map.{f}") for f in MAP_FORMATS}
    out.update(
        plain=str(folder / "plain"),
        drive=str(folder / "d.drive"),
        config=str(folder / "vehicle.xml"),
        poses=str(folder / "poses.csv"),
        out=str(folder / "out"),
        dir=str(folder),
    )
    out.update({t: str(folder / "plain" / f"{t}.csv") for t in TABLES})
    out["drive_json"] = str(folder / "plain" / "drive.json")
    out["manifest"] = str(folder / "d.drive" / "manifest.json")
    out["gnss_parquet"] = str(folder / "d.drive" / "gnss.parquet")
    out["ego_parquet"] = str(folder / "d.drive" / "egomotion.parquet")
    return out


# --------------------------------------------------------------------------------------------
# Ways to break a file


def _bytes(path: Path, data: bytes) -> None:
    write(path, data)


def write(path: Path, data: bytes | str) -> None:
    """Write a case's broken file: a symlink to the good file is replaced, never written
    through."""
    if path.is_symlink():
        path.unlink()
    if isinstance(data, str):
        path.write_text(data, encoding="utf-8")
    else:
        path.write_bytes(data)


def _replace(path: Path, how: str) -> None:
    """Break ``path`` in the way ``how`` names."""
    data = path.read_bytes() if path.is_file() else b""
    rng = np.random.default_rng(len(how) + len(path.name))
    if how == "empty":
        _bytes(path, b"")
    elif how == "truncated":
        _bytes(path, data[: max(len(data) // 2 - 7, 1)])
    elif how == "garbage":
        _bytes(path, rng.integers(0, 256, 4096, dtype=np.uint8).tobytes())
    elif how == "nul":
        _bytes(path, b"\x00" * 512)
    elif how == "bad-utf8":
        _bytes(path, b"\xff\xfe\xfa" + data[3:])
    elif how == "folder":
        path.unlink()
        path.mkdir()
    elif how == "fifo":
        path.unlink()
        os.mkfifo(path)
    elif how == "deep-json":
        _bytes(path, b"[" * 100_000 + b"]" * 100_000)
    elif how == "json-list":
        _bytes(path, b"[1, 2, 3]")
    else:  # pragma: no cover - a typo in the corpus
        raise ValueError(how)


FILE_BREAKS = ("empty", "truncated", "garbage", "nul", "bad-utf8", "folder", "fifo")


def _map_cases() -> Iterator[Case]:
    """Every map format broken every way, read by info, convert and compare."""
    for fmt in MAP_FORMATS:
        breaks = [*FILE_BREAKS, "deep-json"] if fmt == "geojson" else list(FILE_BREAKS)
        if fmt == "csv":
            breaks += ["sidecar-deep-json", "sidecar-garbage"]
        for how in breaks:
            key = f"map_{fmt}"

            def prepare(folder: Path, key: str = key, how: str = how) -> None:
                target = Path(paths(folder)[key])
                if how.startswith("sidecar-"):
                    target = target.with_name(target.name + ".meta.json")
                    how = how.removeprefix("sidecar-")
                _replace(target, how)

            folder_like = how in ("folder", "fifo")
            status = 2 if how == "folder" else 1
            truth = "{map_gml}" if fmt == "geojson" else "{map_geojson}"
            compare = ("compare", f"{{{key}}}", "--ground-truth", truth, "-o", "{out}.csv")
            commands: list[tuple[str, tuple[str, ...]]] = [
                ("info", ("info", f"{{{key}}}")),
                ("convert", ("convert", f"{{{key}}}", "{out}.geojson")),
                ("compare", compare),
            ]
            for name, args in commands:
                # a folder given as a map: click's own check of a file argument (exit 2) where
                # the command declares the argument a file; info reads folders (drives)
                st = status if not (folder_like and name == "info") else 1
                yield Case(f"map-{fmt}-{how}-{name}", args, st, key, prepare)


def _table_breaks() -> Iterator[tuple[str, Callable[[list[str]], list[str]]]]:
    """(name, a change of a CSV's lines) for the plain-file tables."""

    def cell(row: int, col: int, value: str) -> Callable[[list[str]], list[str]]:
        def f(lines: list[str]) -> list[str]:
            cells = lines[row].split(",")
            cells[col] = value
            lines[row] = ",".join(cells)
            return lines

        return f

    def drop_column(lines: list[str]) -> list[str]:
        return [",".join(line.split(",")[:1] + line.split(",")[2:]) for line in lines]

    def duplicate_header(lines: list[str]) -> list[str]:
        cells = lines[0].split(",")
        cells[2] = cells[1]
        lines[0] = ",".join(cells)
        return lines

    def stamps_back(lines: list[str]) -> list[str]:
        lines[5], lines[6] = lines[6], lines[5]
        return lines

    def short_row(lines: list[str]) -> list[str]:
        lines[4] = lines[4].split(",")[0]
        return lines

    yield "missing-column", drop_column
    yield "duplicate-header", duplicate_header
    yield "text-value", cell(3, 1, "north")
    yield "nan-stamp", cell(3, 0, "nan")
    yield "int64-overflow", cell(3, 0, "99999999999999999999999")
    yield "stamps-back", stamps_back
    yield "short-row", short_row
    yield "inf-value", cell(3, 2, "inf")


def _plain_cases() -> Iterator[Case]:
    """The plain-file drive folder broken table by table, ingested."""
    ingest = ("ingest", "{plain}", "-o", "{out}.drive")
    for table in TABLES:
        for how in ("empty", "garbage", "nul", "bad-utf8", "fifo", "folder"):

            def prepare(folder: Path, table: str = table, how: str = how) -> None:
                _replace(Path(paths(folder)[table]), how)

            yield Case(f"plain-{table}-{how}", ingest, 1, table, prepare)
        for name, change in _table_breaks():

            def prepare2(folder: Path, table: str = table, change: Callable = change) -> None:  # type: ignore[type-arg]
                p = Path(paths(folder)[table])
                lines = p.read_text(encoding="utf-8").splitlines()
                write(p, "\n".join(change(lines)) + "\n")

            yield Case(f"plain-{table}-{name}", ingest, 1, table, prepare2)
    for how in ("deep-json", "json-list", "garbage", "empty"):

        def prepare3(folder: Path, how: str = how) -> None:
            _replace(Path(paths(folder)["drive_json"]), how)

        yield Case(f"plain-drive-json-{how}", ingest, 1, "drive_json", prepare3)


def _dataset_cases() -> Iterator[Case]:
    """The ingested dataset broken, read by info, map and localise."""
    breaks = [
        ("manifest", "garbage"), ("manifest", "deep-json"), ("manifest", "json-list"),
        ("manifest", "empty"), ("gnss_parquet", "truncated"), ("gnss_parquet", "garbage"),
        ("ego_parquet", "nul"), ("ego_parquet", "empty"),
    ]  # fmt: skip
    commands = {
        "info": ("info", "{drive}"),
        "map": ("map", "{drive}", "-o", "{out}.gpkg"),
        "localise": ("localise", "{drive}", "-o", "{out}.csv"),
    }
    for key, how in breaks:
        for name, args in commands.items():

            def prepare(folder: Path, key: str = key, how: str = how) -> None:
                _replace(Path(paths(folder)[key]), how)

            # a broken manifest is named as the dataset's; a broken table by its own name
            yield Case(f"dataset-{key}-{how}-{name}", args, 1, key, prepare)


XXE = b"""<?xml version="1.0"?>
<!DOCTYPE vehicle [<!ENTITY x SYSTEM "file:///etc/passwd">]>
<vehicle name="&x;"/>
"""
LAUGHS = b"""<?xml version="1.0"?>
<!DOCTYPE lolz [<!ENTITY a "aaaaaaaaaa"><!ENTITY b "&a;&a;&a;&a;&a;&a;&a;&a;&a;&a;">
<!ENTITY c "&b;&b;&b;&b;&b;&b;&b;&b;&b;&b;"><!ENTITY d "&c;&c;&c;&c;&c;&c;&c;&c;&c;&c;">]>
<vehicle name="&d;"/>
"""


def _config_cases() -> Iterator[Case]:
    """The vehicle config broken, read by config check and by map."""
    breaks: list[tuple[str, Callable[[Path], None]]] = [
        (how, lambda p, how=how: _replace(p, how))  # type: ignore[misc]
        for how in ("empty", "truncated", "garbage", "nul", "fifo")
    ]
    breaks += [
        ("xxe", lambda p: write(p, XXE)),
        ("billion-laughs", lambda p: write(p, LAUGHS)),
        ("wrong-root", lambda p: write(p, b"<?xml version='1.0'?><car/>")),
        ("bad-value", lambda p: write(
            p, p.read_text(encoding="utf-8").replace('rate="', 'rate="-', 1))),
    ]  # fmt: skip
    commands = {
        "check": ("config", "check", "{config}"),
        "map": ("map", "{drive}", "--config", "{config}", "-o", "{out}.gpkg"),
    }
    for how, change in breaks:
        for name, args in commands.items():

            def prepare(folder: Path, change: Callable[[Path], None] = change) -> None:
                change(Path(paths(folder)["config"]))

            yield Case(f"config-{how}-{name}", args, 1, "config", prepare)


#: (command line before the option, option, values it must refuse). Usage errors: exit 2.
OPTIONS: tuple[tuple[tuple[str, ...], str, tuple[str, ...]], ...] = (
    (("localise", "{drive}", "-o", "{out}.csv"), "--particles", ("0", "-5", "10000000", "x")),
    (("localise", "{drive}", "-o", "{out}.csv"), "--rate", ("nan", "inf", "0", "-1", "1e9")),
    (("localise", "{drive}", "-o", "{out}.csv"), "--gnss-sigma-scale", ("nan", "0", "-1", "1e9")),
    (("localise", "{drive}", "-o", "{out}.csv"), "--gnss-tau", ("nan", "-1", "inf")),
    (("localise", "{drive}", "-o", "{out}.csv"), "--resample-min", ("nan", "-1", "1e9")),
    (("localise", "{drive}", "-o", "{out}.csv"), "--gnss-latency", ("nan", "-1", "5", "soon")),
    (("localise", "{drive}", "-o", "{out}.csv"), "--seed", ("-1", "x")),
    (("localise", "{drive}", "-o", "{out}.csv"), "--gnss-model", ("bias", "")),
    (("map", "{drive}", "-o", "{out}.gpkg"), "--tracks-rate", ("nan", "inf", "-1", "1e9")),
    (("compare", "{map_gml}", "--ground-truth", "{map_geojson}", "-o", "{out}.csv"), "--step",
     ("nan", "inf", "0", "-3")),
    (("compare", "{map_gml}", "--ground-truth", "{map_geojson}", "-o", "{out}.csv"), "--radius",
     ("nan", "inf", "0")),
    (("compare", "{map_gml}", "--ground-truth", "{map_geojson}", "-o", "{out}.csv"), "--p-g",
     ("nan", "1", "1.5", "0")),
    (("compare", "{map_gml}", "--ground-truth", "{map_geojson}", "-o", "{out}.csv"), "--kinds",
     ("XX", "PO,PO", ",")),
    (("compare", "{map_gml}", "--ground-truth", "{map_geojson}", "-o", "{out}.csv"),
     "--default-sigma", ("banana", "PO=x")),
    (("compare", "{map_gml}", "--ground-truth", "{map_geojson}", "-o", "{out}.csv"),
     "--match-radius", ("0", "-1", "nan", "PO=x", "inf")),
    (("noise", "{drive}", "-o", "{out}.drive"), "--sigma-long", ("nan", "inf", "-1")),
    (("noise", "{drive}", "-o", "{out}.drive"), "--gnss-rate", ("nan", "0", "-2")),
    (("simulate", "--map", "{map_gml}", "-o", "{out}"), "--laps", ("0", "1000000")),
    (("simulate", "--map", "{map_gml}", "-o", "{out}"), "--seed", ("-1",)),
    (("sprt-fit", "{drive}", "--ground-truth", "{map_gml}", "-o", "{out}.xml"), "--horizon",
     ("0", "1000000")),
    (("sprt-fit", "{drive}", "--ground-truth", "{map_gml}", "-o", "{out}.xml"), "--bins",
     ("0", "100000")),
)  # fmt: skip


def _option_cases() -> Iterator[Case]:
    for args, option, values in OPTIONS:
        for value in values:
            yield Case(f"option-{args[0]}{option}={value or 'empty'}", (*args, option, value), 2,
                       "")  # fmt: skip


def _output_cases() -> Iterator[Case]:
    """Outputs a command must refuse before any work: an input, a folder, a missing folder, a
    file as the folder."""

    def parent_file(folder: Path) -> None:
        (folder / "afile").write_text("x", encoding="utf-8")

    def a_dir(folder: Path) -> None:
        (folder / "adir.gpkg").mkdir()
        (folder / "adir.csv").mkdir()
        (folder / "adir.geojson").mkdir()

    commands: dict[str, tuple[tuple[str, ...], str]] = {
        # (the command line up to the output, the output's suffix)
        "convert": (("convert", "{map_gml}"), ".geojson"),
        "map": (("map", "{drive}", "-o"), ".gpkg"),
        "compare": (("compare", "{map_gml}", "--ground-truth", "{map_geojson}", "-o"), ".csv"),
        "localise": (("localise", "{drive}", "-o"), ".csv"),
    }
    inputs = {"convert": "{map_gml}", "map": "{drive}", "compare": "{map_geojson}",
              "localise": "{drive}"}  # fmt: skip
    for name, (head, suffix) in commands.items():
        yield Case(f"output-{name}-is-input", (*head, inputs[name]), 2, "")
        yield Case(f"output-{name}-missing-folder", (*head, f"{{dir}}/nowhere/x{suffix}"), 1,
                   "")  # fmt: skip
        yield Case(f"output-{name}-parent-is-file", (*head, f"{{dir}}/afile/x{suffix}"), 1, "",
                   parent_file)  # fmt: skip
        # convert's OUT is a click file argument: click's own check, a usage error
        status = 2 if name == "convert" else 1
        yield Case(f"output-{name}-is-a-folder", (*head, f"{{dir}}/adir{suffix}"), status, "",
                   a_dir)  # fmt: skip


def cases() -> list[Case]:
    """The whole corpus."""
    return [
        *_map_cases(),
        *_plain_cases(),
        *_dataset_cases(),
        *_config_cases(),
        *_option_cases(),
        *_output_cases(),
    ]


def make_good_files(folder: Path, root: Path) -> None:
    """The good files the cases break: the Karlsruhe map in every format, the comma2k19 drive
    as plain files and ingested, a vehicle config and a pose track."""
    from formats.drive import write_drive
    from formats.ingest import ingest
    from formats.lanelet2 import read_lanelet2
    from formats.maps import write_map
    from formats.vehicle_config import bundled_vehicle_text

    osm = root / "fixtures" / "karlsruhe-lanelet2" / "mapping_example.osm"
    shutil.copy(osm, folder / "map.osm")
    lmap = read_lanelet2(osm)
    for fmt in MAP_FORMATS[:-1]:
        write_map(lmap, folder / f"map.{fmt}")
    shutil.copytree(root / "fixtures" / "comma2k19-example-1", folder / "plain")
    drive, _ = ingest(folder / "plain", config=None)
    write_drive(drive, folder / "d.drive")
    (folder / "vehicle.xml").write_bytes(bundled_vehicle_text("test-vehicle"))
