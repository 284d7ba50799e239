"""The changes of a map update (``lbl update --changes CHANGES.geojson``): one GeoJSON point
per landmark of the map before and per added one, with what happened to it (docs/fleet.md).

Properties: ``change`` (kept, removed, added, moved), ``kind``, ``id``, ``old_lon``/``old_lat``
(where it was; null for an added landmark), ``drives_in_view`` and ``drives_seen`` (of the new
drives), ``last_seen_ns`` (−1: not seen by them), ``pass_belief``, ``change_score``. The point
is where the landmark is now (a removed one: where it was). Written atomically, WGS84 (RFC 7946).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from formats.io import atomic_path
from lbl.frames import LocalFrame
from lbl.map_update import MapChangeRecord

__all__ = ["changes_geojson", "write_changes_geojson"]


def changes_geojson(records: Sequence[MapChangeRecord], frame: LocalFrame) -> dict[str, Any]:
    """The FeatureCollection of ``records`` (ENU of ``frame``) in WGS84."""
    now = frame.to_wgs84(np.array([[r.x_m, r.y_m] for r in records]).reshape(-1, 2))
    before = frame.to_wgs84(
        np.nan_to_num(np.array([[r.old_x_m, r.old_y_m] for r in records]).reshape(-1, 2))
    )
    features = []
    for r, ll, old in zip(records, now, before, strict=True):
        known = math.isfinite(r.old_x_m)
        features.append(
            {
                "type": "Feature",
                "geometry": {"type": "Point", "coordinates": [round(float(v), 9) for v in ll]},
                "properties": {
                    "change": r.change,
                    "kind": r.kind.value,
                    "id": r.id,
                    "old_lon": round(float(old[0]), 9) if known else None,
                    "old_lat": round(float(old[1]), 9) if known else None,
                    "drives_in_view": r.drives_in_view,
                    "drives_seen": r.drives_seen,
                    "last_seen_ns": r.last_seen_ns,
                    "pass_belief": round(r.pass_belief, 4),
                    "change_score": round(r.change_score, 4),
                },
            }
        )
    return {"type": "FeatureCollection", "features": features}


def write_changes_geojson(
    records: Sequence[MapChangeRecord], frame: LocalFrame, path: Path | str
) -> None:
    """Write :func:`changes_geojson` atomically."""
    doc = changes_geojson(records, frame)
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
