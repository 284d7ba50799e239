"""The drive maps of a fleet run, kept beside its output so that an interrupted run resumes.

``lbl map DRIVE… -o MAP`` (and ``lbl update``) map every drive on its own before the fusion;
each drive map is written, as soon as it is made, to ``MAP.drive-maps/NNN-DRIVE_ID.npz``: the
map's tables and the trajectory that placed it, to the bit (NumPy arrays, no pickles), and a
*key* — a hash of everything the drive map depends on (the drive's manifest, the config, the
motion source, the ENU frame, lbl's version). A later run with the same inputs reads the drive
maps whose key matches instead of mapping those drives again; any other file is ignored and
overwritten. The folder is removed once the fused map is written.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from formats.io import atomic_path
from lbl.errors import FormatError, LblError
from lbl.fleet import DriveMap
from lbl.landmarks import Kind, LandmarkMap, LandmarkTable, Level, MapMetadata
from lbl.motion import MotionBuffer

__all__ = [
    "drive_map_path",
    "drive_maps_dir",
    "prepare_drive_maps_dir",
    "read_drive_map",
    "remove_drive_maps",
    "write_drive_map",
]

FORMAT = "lbl.drive-map"
VERSION = 1
#: The array columns of a table, in the order of :class:`lbl.landmarks.LandmarkTable`.
_COLUMNS = (
    "xy", "cov", "offsets", "ids", "subtype", "timestamp_ns", "sensor", "belief",
    "length", "width", "diameter", "height",
)  # fmt: skip


def drive_maps_dir(output: Path) -> Path:
    """The folder of the drive maps of the run that writes ``output``."""
    return output.with_name(output.name + ".drive-maps")


def prepare_drive_maps_dir(folder: Path) -> None:
    """Make the folder of the drive maps before the work (a file of that name, or a folder that
    cannot be made, is a one-line error then, not after the first drive).

    Raises:
        FormatError: the folder cannot be made.
    """
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise FormatError(
            f"cannot keep the drive maps there: {exc.strerror or exc}",
            where=str(folder),
            hint="remove or rename what is in the way; the folder is made next to the map",
        ) from None


def drive_map_path(folder: Path, index: int, drive_id: str) -> Path:
    """The file of the ``index``-th drive (0-based) in ``folder``."""
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in drive_id)[:80]
    return folder / f"{index + 1:03d}-{safe}.npz"


def write_drive_map(path: Path, drive_map: DriveMap, key: str) -> None:
    """Write one drive map with its ``key`` (atomically: a killed run leaves none half-written)."""
    arrays: dict[str, np.ndarray] = {}
    head: dict[str, Any] = {
        "format": FORMAT,
        "version": VERSION,
        "key": key,
        "drive_id": drive_map.drive_id,
        "metadata": dataclasses.asdict(drive_map.map.metadata),
        "frame": drive_map.trajectory.frame,
        "tables": {},
    }
    for kind in Kind:
        t = drive_map.map[kind]
        for c in _COLUMNS:
            arrays[f"{kind.value}.{c}"] = np.asarray(getattr(t, c))
        for name, col in t.extra.items():
            arrays[f"{kind.value}.extra.{name}"] = np.asarray(col)
        head["tables"][kind.value] = {"level": int(t.level), "extra": list(t.extra)}
    arrays["trajectory.t_ns"] = drive_map.trajectory.t_ns
    arrays["trajectory.poses"] = drive_map.trajectory.poses
    arrays["head"] = np.array(json.dumps(head))
    prepare_drive_maps_dir(path.parent)
    with atomic_path(path) as tmp, tmp.open("wb") as fh:
        np.savez(fh, allow_pickle=False, **arrays)


def read_drive_map(path: Path, key: str) -> DriveMap | None:
    """The drive map in ``path`` if it was written with ``key``; None if there is none, it was
    made from other inputs, or it cannot be read (it is then made again)."""
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            head = json.loads(str(z["head"]))
            if head.get("format") != FORMAT or head.get("version") != VERSION:
                return None
            if head.get("key") != key:
                return None
            tables = {}
            for kind in Kind:
                info = head["tables"][kind.value]
                cols = {c: z[f"{kind.value}.{c}"] for c in _COLUMNS}
                extra = {n: z[f"{kind.value}.extra.{n}"] for n in info["extra"]}
                tables[kind] = LandmarkTable(
                    kind=kind, **cols, level=Level(info["level"]), extra=extra
                )
            motion = MotionBuffer(z["trajectory.t_ns"], z["trajectory.poses"], head["frame"])
            lmap = LandmarkMap(tables, MapMetadata(**head["metadata"]))
    except (OSError, ValueError, KeyError, TypeError, AttributeError, zipfile.BadZipFile, LblError):
        return None
    return DriveMap(str(head["drive_id"]), lmap, motion)


def remove_drive_maps(folder: Path) -> None:
    """Remove the drive maps once the result they were kept for is written."""
    shutil.rmtree(folder, ignore_errors=True)
