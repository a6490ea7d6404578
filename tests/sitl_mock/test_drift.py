"""The view-dependent drift model: water against grass, GPS shadow, truth logged beside."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from companion.core.camera_model import CameraModel
from sitl_mock.drift import Placement, VisualDrift
from sitl_mock.dynamics import KinematicLimits, VehicleState
from sitl_mock.estimation import TruthLog, read_truth_log
from tests.worlds import flat_world

# 100 m square: water in the west half, grass in the east half.
WORLD = flat_world(size_px=400, mpp=0.25, patches=(("water", 0, 100, 0, 50),))


def hover_log(tmp_path: Path, east_m: float, seconds: float = 60.0) -> list[dict[str, str]]:
    """Hover 15 m up at (50, east_m) for ``seconds``; the truth log of what was published."""
    placement = Placement(WORLD, 0.0, 0.0)
    model = VisualDrift(placement, CameraModel(mount_pitch_rad=0.0), seed=3)
    truth = VehicleState(position_ned_m=(50.0, east_m, -15.0), on_ground=False)
    path = tmp_path / f"truth-{east_m:.0f}.csv"
    dt = 0.01
    with TruthLog(path, interval_s=1.0) as log:
        for k in range(int(seconds / dt) + 1):
            log.record(k * dt, truth, model.step(truth, dt), "OFFBOARD", True)
    return read_truth_log(path)


def drift_rate_m_per_sqrt_s(rows: list[dict[str, str]]) -> float:
    """RMS of the one-second change of (estimate - truth), from the logged columns."""
    err = np.array(
        [
            (
                float(r["est_north_m"]) - float(r["true_north_m"]),
                float(r["est_east_m"]) - float(r["true_east_m"]),
            )
            for r in rows
        ]
    )
    steps = np.diff(err, axis=0)
    return float(np.sqrt(np.mean(np.sum(steps**2, axis=1)) / 2))


def test_estimate_drifts_at_least_5x_faster_over_water_than_grass(tmp_path: Path) -> None:
    water = hover_log(tmp_path, east_m=20.0)
    grass = hover_log(tmp_path, east_m=80.0)
    assert float(water[0]["vo_quality"]) == 0.0
    assert float(grass[0]["vo_quality"]) == 1.0
    ratio = drift_rate_m_per_sqrt_s(water) / drift_rate_m_per_sqrt_s(grass)
    assert ratio >= 5.0, f"water/grass drift ratio {ratio:.1f}"
    # The truth stays where it was; only the estimate wandered.
    assert {r["true_east_m"] for r in water} == {"20.0000"}
    assert max(float(r["error_m"]) for r in water) > 5 * max(
        float(r["error_m"]) for r in grass[:10]
    )


def test_zero_rates_give_zero_drift() -> None:
    still = dataclasses.replace(WORLD.drift, vo_good_rate=0.0, vo_bad_rate=0.0, gps_shadow_rate=0.0)
    model = VisualDrift(Placement(WORLD, 0.0, 0.0), CameraModel(mount_pitch_rad=0.0), still)
    truth = VehicleState(position_ned_m=(50.0, 20.0, -15.0), on_ground=False)
    for _ in range(100):
        error = model.step(truth, 0.01)
    assert np.all(error.position_offset_ned_m == 0.0)


def test_gps_shadow_degrades_the_claimed_accuracy() -> None:
    heights = np.zeros(WORLD.labels.shape, np.float32)
    heights[180:220, 340:380] = 120.0  # a tower around north 50 m, east 90 m
    world = dataclasses.replace(WORLD, heights_m=heights, shadow_radius_m=15.0)
    model = VisualDrift(Placement(world, 0.0, 0.0), CameraModel(mount_pitch_rad=0.0))
    near = model.step(VehicleState(position_ned_m=(50.0, 75.0, -15.0), on_ground=False), 0.01)
    far = model.step(VehicleState(position_ned_m=(50.0, 55.0, -15.0), on_ground=False), 0.01)
    assert near.gps_eph_m == world.drift.gps_shadow_eph_m and near.satellites < far.satellites
    assert far.gps_eph_m == world.drift.gps_eph_m


def test_the_view_tilts_with_the_configured_drag() -> None:
    # 3 m west of the water/grass edge (east 50 m), flying east at 10 m/s, yaw 0: holding
    # the speed against drag needs a roll to the right (right side down), which points
    # the body-fixed camera west, onto the water.
    truth = VehicleState(
        position_ned_m=(50.0, 47.0, -15.0), velocity_ned_m_s=(0.0, 10.0, 0.0), on_ground=False
    )
    placement = Placement(WORLD, 0.0, 0.0)
    quality = {}
    for drag in (0.0, 1.0):
        model = VisualDrift(placement, CameraModel(mount_pitch_rad=0.0), seed=3, drag_per_s=drag)
        expected = 1.0 - model.view_unreliable_share(placement.world_pose(truth, drag))
        quality[drag] = model.step(truth, 0.01).vo_quality
        assert quality[drag] == expected, drag
    assert quality[0.0] > quality[1.0] + 0.2, quality


def test_placement_maps_home_into_the_world() -> None:
    placement = Placement(WORLD, 10.0, 30.0)
    truth = VehicleState(position_ned_m=(5.0, -2.0, -20.0), yaw_rad=0.5)
    pose = placement.world_pose(truth, KinematicLimits().drag_per_s)
    assert (pose.north_m, pose.east_m, pose.altitude_m) == (15.0, 28.0, 20.0)
    lat, lon = placement.home_geodetic()
    assert math.isclose(lat * math.pi / 180 * 6_378_137.0, 10.0, rel_tol=1e-6)
    assert lon > 0


def test_vehicle_over_a_world_reports_the_shadow_in_gps_raw_int() -> None:
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    from companion.core.sitemap import load_world
    from sitl_mock import LinkSpec, VehicleConfig
    from sitl_mock.telemetry import gps_raw_int
    from sitl_mock.vehicle import MockVehicle

    singapore = Path(__file__).resolve().parents[2] / "sitl_mock" / "worlds" / "singapore"
    world = load_world(singapore)
    rows, cols = np.nonzero(world.shadow_mask() & (world.heights_m == 0))
    in_shadow = (
        (world.labels.shape[0] - rows[0] - 0.5) * world.metres_per_pixel,
        (cols[0] + 0.5) * world.metres_per_pixel,
    )
    rows, cols = np.nonzero(~world.shadow_mask())
    clear = (
        (world.labels.shape[0] - rows[len(rows) // 2] - 0.5) * world.metres_per_pixel,
        (cols[len(cols) // 2] + 0.5) * world.metres_per_pixel,
    )
    mav = mavlink.MAVLink(None)
    h_acc_mm = {}
    for name, home in (("shadow", in_shadow), ("clear", clear)):
        config = VehicleConfig(
            links=(LinkSpec("tcpin", "127.0.0.1", 0),), world=singapore, world_home_ne_m=home
        )
        vehicle = MockVehicle(config)
        assert vehicle.placement is not None
        lat, _ = vehicle.placement.home_geodetic()
        assert vehicle.config.home_lat_deg == lat  # GPS coordinates follow the world's origin
        vehicle.truth = VehicleState(position_ned_m=(0.0, 0.0, -30.0), on_ground=False)
        vehicle.error = vehicle.error_model.step(vehicle.truth, 0.01)
        h_acc_mm[name] = gps_raw_int(mav, vehicle.snapshot()).h_acc
    assert h_acc_mm["shadow"] == round(world.drift.gps_shadow_eph_m * 1000)
    assert h_acc_mm["clear"] == round(world.drift.gps_eph_m * 1000)
