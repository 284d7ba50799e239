"""The foreign drives of ``python -m benchmarks foreign`` are valid drives of the exchange
contract (spec §5.1) and have what they are there for: stops, a gyro biased at standstill,
GNSS without speed or heading."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from benchmarks.foreign import drive_truth, pole_map, street_grid, write_drive
from formats.ingest import ingest
from formats.vehicle_config import bundled_vehicle_config


def test_a_foreign_drive_ingests_and_has_stops_and_a_biased_gyro(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    xs, ys = street_grid(rng, 3)
    poles = pole_map(rng, xs, ys)
    truth = drive_truth(rng, xs, ys, 6)
    assert (np.diff(truth.x_enu) ** 2 + np.diff(truth.y_enu) ** 2 == 0).any()  # it stands
    write_drive(tmp_path / "d", "foreign-test", truth, poles, rng)
    drive, _report = ingest(tmp_path / "d", config=bundled_vehicle_config("poles-lidar360"))
    assert drive.drive_id == "foreign-test"
    assert np.isnan(drive.gnss.speed_mps).all() and np.isnan(drive.gnss.heading_deg).all()
    ego = drive.egomotion
    still = ego.speed_mps == 0.0
    assert still.any() and np.all(np.abs(ego.yaw_rate_rps[still]) > 0.0)
    assert drive.reference is not None and len(drive.reference) == len(drive.gnss)
    assert len(drive.detections) > 0
