"""Sensor Management Layer (spec §6.1): raw detections → level-1 measurement sets in VRF.

For every cycle of every enabled sensor: the SRF→VRF transform with the mounting ("spatial
synchronisation"), covariances from the error models where the log has none, the static filter of
the sensor's limits, and Ramer–Douglas–Peucker simplification of polylines. Done for the whole
drive at once, vectorised per sensor, so that the TFM's per-cycle loop only associates and updates.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from lbl.config import SensorConfig, StaticLimits, VehicleConfig
from lbl.drive import Detections
from lbl.error_models import sensor_covariance
from lbl.errors import InputError
from lbl.landmarks import IntArray, Kind, LandmarkTable, Level


@dataclass(frozen=True, eq=False)
class MeasurementCycles:
    """Level-1 measurement sets of all sensors, ordered by measurement time.

    Attributes:
        t_meas_ns: (C,) measurement stamps (reception stamp − sensor latency), non-decreasing.
        sensor: (C,) index into ``sensors``.
        sensors: the enabled sensors.
        tables: per kind, all measurements in the VRF of their own cycle, rows grouped by cycle in
            cycle order; ``timestamp_ns`` is the measurement time, ``sensor`` the sensor name.
        row_offsets: per kind, (C + 1,) offsets: rows of cycle c are ``[off[c], off[c + 1])``.
        dropped: per sensor name, measurements removed by the static filter.
    """

    t_meas_ns: IntArray
    sensor: IntArray
    sensors: tuple[SensorConfig, ...]
    tables: Mapping[Kind, LandmarkTable]
    row_offsets: Mapping[Kind, IntArray]
    dropped: Mapping[str, int]

    def __len__(self) -> int:
        return int(self.t_meas_ns.shape[0])

    def rows(self, kind: Kind, cycle: int) -> tuple[int, int]:
        """Row range of ``kind`` in cycle ``cycle``."""
        off = self.row_offsets[kind]
        return int(off[cycle]), int(off[cycle + 1])


def prepare_cycles(detections: Detections, config: VehicleConfig) -> MeasurementCycles:
    """Run the SML over a whole drive.

    Args:
        detections: level-1 detections in SRF with reception stamps.
        config: vehicle configuration; disabled sensors are skipped.

    Returns:
        The measurement sets in VRF ordered by measurement time.

    Raises:
        InputError: a detection names a sensor the configuration does not know.
    """
    sensors = config.enabled_sensors
    index = {s.name: i for i, s in enumerate(sensors)}
    known = set(config.sensor_names)
    # every cycle: listed cycles plus the (stamp, sensor) of every detection
    stamps = [detections.cycle_t_ns] + [t.timestamp_ns for t in detections.tables.values()]
    names = [detections.cycle_sensor] + [t.sensor for t in detections.tables.values()]
    all_t = np.concatenate(stamps).astype(np.int64)
    all_s = np.concatenate([n.astype(str) for n in names])
    unknown = sorted(set(np.unique(all_s)) - known)
    if unknown:
        raise InputError(
            f"detections from sensor(s) {', '.join(map(str, unknown))} that the vehicle config "
            f"{config.name or '(unnamed)'} does not know (it has {', '.join(config.sensor_names)})",
            hint="pass --config FILE: the vehicle config the drive was recorded with",
        )
    enabled = np.isin(all_s, list(index))
    sidx = np.array([index[s] for s in all_s[enabled]], dtype=np.int64)
    lat = np.array([s.latency_ns for s in sensors], dtype=np.int64)
    key_t = all_t[enabled] - lat[sidx] if sidx.size else np.zeros(0, dtype=np.int64)
    cyc = (
        np.unique(np.column_stack([key_t, sidx]), axis=0)
        if sidx.size
        else np.zeros((0, 2), np.int64)
    )
    t_meas, cyc_sensor = cyc[:, 0].astype(np.int64), cyc[:, 1].astype(np.int64)

    tables: dict[Kind, LandmarkTable] = {}
    offsets: dict[Kind, IntArray] = {}
    dropped: dict[str, int] = {s.name: 0 for s in sensors}
    for kind, raw in detections.tables.items():
        table, cycle_of_row, n_drop = _prepare_kind(
            raw,
            sensors=sensors,
            index=index,
            latency_ns=lat,
            t_meas=t_meas,
            cyc_sensor=cyc_sensor,
            rdp_tolerance_m=config.tfm.rdp_tolerance_m,
        )
        for name, n in n_drop.items():
            dropped[name] += n
        tables[kind] = table
        offsets[kind] = np.searchsorted(cycle_of_row, np.arange(len(t_meas) + 1)).astype(np.int64)
    return MeasurementCycles(t_meas, cyc_sensor, sensors, tables, offsets, dropped)


def _prepare_kind(
    raw: LandmarkTable,
    *,
    sensors: tuple[SensorConfig, ...],
    index: Mapping[str, int],
    latency_ns: IntArray,
    t_meas: IntArray,
    cyc_sensor: IntArray,
    rdp_tolerance_m: float,
) -> tuple[LandmarkTable, IntArray, dict[str, int]]:
    kind = raw.kind
    keep = np.isin(raw.sensor.astype(str), list(index))
    table = raw.take(keep)
    sidx = np.array([index[str(s)] for s in table.sensor], dtype=np.int64)
    xy = np.array(table.xy)
    cov = np.array(table.cov)
    vert_sensor = np.repeat(sidx, table.counts)
    for i, sensor in enumerate(sensors):
        v = vert_sensor == i
        if not v.any():
            continue
        missing = v & np.isnan(cov).any(axis=(1, 2))
        if missing.any():
            cov[missing] = sensor_covariance(sensor, xy[missing])
        cov[v] = sensor.mounting.cov_srf_to_vrf(cov[v])
        xy[v] = sensor.mounting.srf_to_vrf(xy[v])
    t_m = table.timestamp_ns - latency_ns[sidx]
    table = LandmarkTable(
        kind=kind,
        xy=xy,
        cov=cov,
        offsets=np.array(table.offsets),
        ids=np.array(table.ids),
        subtype=np.array(table.subtype),
        timestamp_ns=t_m.astype(np.int64),
        sensor=np.array(table.sensor),
        belief=np.array(table.belief),
        length=np.array(table.length),
        width=np.array(table.width),
        diameter=np.array(table.diameter),
        height=np.array(table.height),
        level=Level.MEASUREMENT,
    )
    ok = np.ones(len(table), dtype=bool)
    for i, sensor in enumerate(sensors):
        rows = sidx == i
        if rows.any():
            ok[rows] = passes_limits(table.take(rows), sensor.limits)
    n_drop = {s.name: int(np.sum(~ok & (sidx == i))) for i, s in enumerate(sensors)}
    table, sidx, t_m = table.take(ok), sidx[ok], t_m[ok]
    if kind is Kind.PL:
        table = simplify_polylines(table, rdp_tolerance_m)
    # cycle of every row, then rows ordered by cycle
    cycle_key = np.column_stack([t_m, sidx])
    order = np.lexsort((cycle_key[:, 1], cycle_key[:, 0]))
    table, cycle_key = table.take(order), cycle_key[order]
    cyc = np.column_stack([t_meas, cyc_sensor])
    pos = _match_rows(cyc, cycle_key)
    return table, pos, n_drop


def _match_rows(cycles: NDArray[np.int64], keys: NDArray[np.int64]) -> IntArray:
    """Index of each (t, sensor) key in the lexicographically sorted cycle list."""
    if keys.shape[0] == 0:
        return np.zeros(0, dtype=np.int64)
    base = int(max(cycles[:, 1].max(), keys[:, 1].max())) + 1
    ck = cycles[:, 0].astype(np.int64) * base + cycles[:, 1]
    kk = keys[:, 0].astype(np.int64) * base + keys[:, 1]
    return np.searchsorted(ck, kk).astype(np.int64)


def passes_limits(table: LandmarkTable, limits: StaticLimits) -> NDArray[np.bool_]:
    """The static filter (spec §4.3): which rows lie within the sensor's limits.

    Unknown attributes (NaN) pass; DL and PL lengths are measured on the geometry.
    """
    if table.kind is Kind.PO:
        d = table.diameter
        return np.asarray(
            np.isnan(d) | ((d >= limits.po_min_diameter) & (d <= limits.po_max_diameter))
        )
    length = table.geometric_length()
    w = table.width
    if table.kind is Kind.DL:
        ok_len = (length >= limits.dl_min_length) & (length <= limits.dl_max_length)
        ok_w = np.isnan(w) | ((w >= limits.dl_min_width) & (w <= limits.dl_max_width))
    else:
        ok_len = length >= limits.pl_min_length
        ok_w = np.isnan(w) | ((w >= limits.pl_min_width) & (w <= limits.pl_max_width))
    return np.asarray(ok_len & ok_w)


def simplify_polylines(table: LandmarkTable, tolerance_m: float) -> LandmarkTable:
    """Ramer–Douglas–Peucker on every row of a PL table, keeping the covariances of the kept
    vertices."""
    from lbl.kernels import rdp_keep_ragged  # compiled on first use

    keep = rdp_keep_ragged(
        np.ascontiguousarray(table.xy, dtype=np.float64),
        np.ascontiguousarray(table.offsets, dtype=np.int64),
        float(tolerance_m),
    )
    counts = (
        np.add.reduceat(keep.astype(np.int64), table.offsets[:-1])
        if len(table)
        else np.zeros(0, np.int64)
    )
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    return LandmarkTable(
        kind=table.kind,
        xy=table.xy[keep].copy(),
        cov=table.cov[keep].copy(),
        offsets=offsets,
        ids=np.array(table.ids),
        subtype=np.array(table.subtype),
        timestamp_ns=np.array(table.timestamp_ns),
        sensor=np.array(table.sensor),
        belief=np.array(table.belief),
        length=np.array(table.length),
        width=np.array(table.width),
        diameter=np.array(table.diameter),
        height=np.array(table.height),
        level=table.level,
    )
