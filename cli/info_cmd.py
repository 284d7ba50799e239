"""``lbl info``: what is in a map file or an ingested drive folder."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import click

from cli.common import echo, echo_json

_FORMAT_NAMES = {
    "gml": "GML 2.0",
    "nds": "NDS-like SQLite",
    "csv": "CSV",
    "gpkg": "GeoPackage",
    "geojson": "GeoJSON",
    "osm": "Lanelet2 OSM",
}


@click.command("info")
@click.argument("file", type=click.Path(path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print the figures as JSON.")
def info(*, file: Path, as_json: bool) -> None:
    """Show what FILE holds: a landmark map (.gml .nds .csv .gpkg .geojson .osm) or an
    ingested drive (a NAME.drive folder, `lbl ingest`).

    For a map: landmarks by kind and subtype (and by sensor where known), the extent in WGS84
    and in metres around the map origin, the total marking length (the polyline length of all
    DL and PL), the file size per km of marking and per landmark, and the metadata.

    For a drive: its id, weather and vehicle config (name, sha256), the messages per stream,
    the detections by kind and sensor, the time span, the distance driven, and the size on disk
    in total and per km. Reading it checks every table.

    \b
    Examples:
      lbl info out/map.nds --json
      lbl info out/ka-1.drive
    """
    data = describe(file)
    if as_json:
        echo_json(data)
        return
    for line in _RENDERERS.get(str(data.get("type")), _render_generic)(data):
        echo(line)


def describe(path: Path) -> dict[str, Any]:
    """The figures of a map file or a drive folder (``NAME.drive/``), JSON-ready."""
    if path.is_dir() and path.name.endswith(".drive"):
        return {"type": "drive", **_drive_info(path)}
    return {"type": "map", **_map_info(path)}


def _drive_info(path: Path) -> dict[str, Any]:
    """Figures of an ingested drive folder: counts by stream, kind and sensor, time span,
    distance, size per km (see :func:`formats.drive.describe_drive`)."""
    from formats.drive import describe_drive

    return describe_drive(path)


def _map_info(path: Path) -> dict[str, Any]:
    from formats.maps import map_info

    return map_info(path)


# --------------------------------------------------------------------------------------------
# Human-readable output


def _size(n: float) -> str:
    """A byte count in SI units.

    >>> _size(999), _size(12_345), _size(3_400_000)
    ('999 B', '12.3 kB', '3.40 MB')
    """
    if n < 1000:
        return f"{n:.0f} B"
    if n < 1_000_000:
        return f"{n / 1000:.1f} kB"
    return f"{n / 1_000_000:.2f} MB"


def _render_map(d: Mapping[str, Any]) -> list[str]:
    name = _FORMAT_NAMES.get(d["format"], d["format"])
    lines = [f"{d['file']}  ({name}, {_size(d['file_size_bytes'])})"]
    parts = []
    for kind, k in d["by_kind"].items():
        subs = ", ".join(f"{s} {n}" for s, n in k["subtypes"].items())
        parts.append(f"{kind} {k['count']}" + (f" ({subs})" if subs else ""))
    lines.append(f"landmarks  {d['landmarks']}: " + " · ".join(parts))
    if d["by_sensor"]:
        lines.append("by sensor  " + ", ".join(f"{s} {n}" for s, n in d["by_sensor"].items()))
    ll, m = d["extent_wgs84"], d["extent_enu_m"]
    if ll is not None:
        lines.append(
            f"extent     lon {ll['lon_min']:.6f}…{ll['lon_max']:.6f}, "
            f"lat {ll['lat_min']:.6f}…{ll['lat_max']:.6f}; "
            f"{m['width']:.1f} m × {m['height']:.1f} m (ENU)"
        )
    kinds = d["by_kind"]
    lines.append(
        f"markings   {d['marking_length_m'] / 1000:.3f} km "
        f"(DL {kinds['DL']['length_m'] / 1000:.3f} km, PL {kinds['PL']['length_m'] / 1000:.3f} km)"
    )
    size = [f"{_size(d['file_size_bytes'])}"]
    if d["bytes_per_km"] is not None:
        size.append(f"{_size(d['bytes_per_km'])} per km of marking")
    if d["bytes_per_landmark"] is not None:
        size.append(f"{d['bytes_per_landmark']:.1f} B per landmark")
    lines.append("size       " + "; ".join(size))
    md = d["metadata"]
    lines.append(
        f"origin     lon {md['lon0_deg']:.9f}, lat {md['lat0_deg']:.9f}"
        + (f"; created {md['created_utc']}" if md["created_utc"] else "")
        + (f" by lbl {md['lbl_version']}" if md["lbl_version"] else "")
    )
    for key in ("source", "config_hash", "seed", "notes"):
        if md.get(key) not in (None, ""):
            lines.append(f"{key:<10} {md[key]}")
    if md.get("registration_sigma_m"):
        lines.append(
            f"placed     to {md['registration_sigma_m']:.3f} m per axis as a whole "
            "(registration σ, added to every pose localised in it)"
        )
    return lines


def _render_generic(d: Mapping[str, Any], indent: str = "") -> list[str]:
    lines = []
    for key, value in d.items():
        if isinstance(value, Mapping):
            lines.append(f"{indent}{key}:")
            lines.extend(_render_generic(value, indent + "  "))
        else:
            lines.append(f"{indent}{key}: {value}")
    return lines


#: How ``lbl info`` prints each type of input; a drive renderer goes here beside the map's.
_RENDERERS: dict[str, Callable[[Mapping[str, Any]], list[str]]] = {"map": _render_map}
