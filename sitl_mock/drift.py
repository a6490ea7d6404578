"""Localisation drift that depends on what the camera sees and on GPS quality.

The published estimate is the truth plus an offset that performs a random walk
(metres per sqrt(second)). Its rate is set each tick from the view:

    rate = vo_good_rate + (vo_bad_rate - vo_good_rate) * u + shadow * gps_shadow_rate

where ``u`` is the share of the camera's ground footprint on classes the world
calls unreliable (water, paved area, cars... : visual odometry finds no stable
texture there) and ``shadow`` is 1 inside the GPS shadow of tall buildings. A
healthy GPS pulls the offset back at ``gps_pull_per_s``; in the shadow it does
not, and the GPS accuracy fields (GPS_RAW_INT h_acc, HDOP) degrade.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from companion.core.camera_model import CameraModel, Pose, ground_intersections
from companion.core.geodesy import ned_to_geodetic
from companion.core.sitemap import DriftParams, World
from sitl_mock.dynamics import DEFAULT_DRAG_PER_S, VehicleState
from sitl_mock.estimation import EstimateError


@dataclass(frozen=True)
class Placement:
    """Where the vehicle's NED origin (home) sits in a world, world metres (north, east)."""

    world: World
    home_north_m: float
    home_east_m: float

    def __post_init__(self) -> None:
        if not (
            0 <= self.home_north_m <= self.world.size_north_m
            and 0 <= self.home_east_m <= self.world.size_east_m
        ):
            raise ValueError(
                f"Placement.home: ({self.home_north_m}, {self.home_east_m}) is outside the "
                f"{self.world.size_north_m:.0f} x {self.world.size_east_m:.0f} m world"
            )

    @classmethod
    def centre(cls, world: World) -> Placement:
        return cls(world, world.size_north_m / 2, world.size_east_m / 2)

    def world_pose(self, truth: VehicleState, drag_per_s: float) -> Pose:
        """The vehicle's true pose in the world frame (x north, y east, metres; z down).

        ``drag_per_s`` is the airframe's (``KinematicLimits.drag_per_s``, 1/s): the tilt
        follows from it, so it must be the value the dynamics fly with.
        """
        p = truth.position_ned_m
        roll, pitch = truth.roll_pitch_rad(drag_per_s)
        return Pose(
            float(p[0]) + self.home_north_m,
            float(p[1]) + self.home_east_m,
            float(p[2]),
            roll,
            pitch,
            truth.yaw_rad,
        )

    def home_geodetic(self) -> tuple[float, float]:
        """Home latitude and longitude, degrees, from the world's geodetic origin (SW corner)."""
        w = self.world
        lat, lon, _ = ned_to_geodetic(
            self.home_north_m, self.home_east_m, 0.0, w.origin_lat_deg, w.origin_lon_deg, 0.0
        )
        return lat, lon


def _footprint_pixels(
    camera: CameraModel, cols: int = 8, rows: int = 6
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    u = (np.arange(cols) + 0.5) * camera.width_px / cols
    v = (np.arange(rows) + 0.5) * camera.height_px / rows
    uu, vv = np.meshgrid(u, v)
    return uu.ravel(), vv.ravel()


class VisualDrift:
    """An :class:`~sitl_mock.estimation.EstimationErrorModel` driven by the world under the camera.

    Off-world footprint samples count as unreliable (nothing known to track).
    Below ``min_altitude_m`` (on the ground, taking off) the good-texture rate applies.
    ``drag_per_s`` (1/s) sets the tilt of the view; pass the vehicle's
    ``KinematicLimits.drag_per_s``.
    """

    def __init__(
        self,
        placement: Placement,
        camera: CameraModel,
        params: DriftParams | None = None,
        seed: int = 0,
        min_altitude_m: float = 1.0,
        drag_per_s: float = DEFAULT_DRAG_PER_S,
    ) -> None:
        self.placement = placement
        self.camera = camera
        self.params = params or placement.world.drift
        self.min_altitude_m = min_altitude_m
        self.drag_per_s = drag_per_s
        world = placement.world
        self._vo_bad = np.isin(world.labels, sorted(world.unreliable_classes))
        self._shadow = world.shadow_mask()
        self._u_px, self._v_px = _footprint_pixels(camera)
        self._rng = np.random.default_rng(seed)
        self._offset_ne = np.zeros(2)

    def view_unreliable_share(self, pose: Pose) -> float:
        """Share (0..1) of the camera footprint on ground where visual odometry is weak."""
        ne, valid = ground_intersections(self._u_px, self._v_px, pose, self.camera)
        r, c, inside = self.placement.world.pixel_of(ne[:, 0], ne[:, 1])
        ok = valid & inside
        bad = np.ones(len(ok), bool)
        bad[ok] = self._vo_bad[r[ok], c[ok]]
        return float(bad.mean())

    def in_shadow(self, pose: Pose) -> bool:
        r, c, inside = self.placement.world.pixel_of(pose.north_m, pose.east_m)
        return bool(inside) and bool(self._shadow[int(r), int(c)])

    def step(self, truth: VehicleState, dt_s: float) -> EstimateError:
        p = self.params
        pose = self.placement.world_pose(truth, self.drag_per_s)
        low = pose.altitude_m < self.min_altitude_m
        share = 0.0 if low else self.view_unreliable_share(pose)
        shadow = self.in_shadow(pose)
        rate = p.vo_good_rate + (p.vo_bad_rate - p.vo_good_rate) * share
        if shadow:
            rate += p.gps_shadow_rate
        else:
            self._offset_ne = self._offset_ne * max(0.0, 1.0 - p.gps_pull_per_s * dt_s)
        self._offset_ne = self._offset_ne + rate * math.sqrt(dt_s) * self._rng.standard_normal(2)
        eph = p.gps_shadow_eph_m if shadow else p.gps_eph_m
        return EstimateError(
            position_offset_ned_m=np.array([self._offset_ne[0], self._offset_ne[1], 0.0]),
            gps_eph_m=eph,
            gps_epv_m=eph * 1.6,
            satellites=6 if shadow else 14,
            vo_quality=1.0 - share,
        )
