"""Pinhole camera geometry for a camera on a multicopter, looking down and ahead.

Frames:
  * map frame: metres north (x), east (y), and *down* (z), ground at z = 0 —
    the local NED frame the autopilot flies in, shifted to the map origin;
  * body frame: FRD (forward, right, down), from the map frame by the
    aerospace yaw-pitch-roll (Z-Y-X) rotation;
  * camera frame: OpenCV's (x right, y down in the image, z along the optical
    axis). Mounted nadir, the image's top edge faces the vehicle's nose;
    ``mount_pitch_rad`` tilts the optical axis forward from nadir.

Angles are radians here; degrees are converted where they come in (config).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from companion.errors import ConfigError

Array = npt.NDArray[np.float64]

DEFAULT_MOUNT_PITCH_DEG = 40.0
"""The default camera's forward tilt from nadir, degrees: chosen by measurement
(``bench/bench_tilt.py``; the README's "Camera tilt" section): about 49 m of ground
ahead at 20 m (61 m at 25 m) against about 10.5 m looking straight down, while a
1 degree pitch error moves the far edge 2.5 m (3.2 m at 25 m) and the segmentation's
unreliable-group IoU in the far third of the image stays above 0.9; at 45-50 degrees
the far edge's error doubles to quadruples."""


@dataclass(frozen=True)
class CameraModel:
    """Intrinsics and mount of one camera.

    Attributes:
        width_px, height_px: image size.
        hfov_rad: horizontal field of view; fx = fy (square pixels).
        mount_pitch_rad: forward tilt of the optical axis from nadir (0 = straight down;
            default :data:`DEFAULT_MOUNT_PITCH_DEG`).
    """

    width_px: int = 640
    height_px: int = 480
    hfov_rad: float = math.radians(70.0)
    mount_pitch_rad: float = math.radians(DEFAULT_MOUNT_PITCH_DEG)

    def __post_init__(self) -> None:
        if self.width_px < 8 or self.height_px < 8:
            raise ConfigError("camera.width_px/height_px", "must be >= 8")
        if not 0.1 < self.hfov_rad < math.radians(170):
            raise ConfigError("camera.hfov_rad", "must be between 0.1 rad and 170 degrees")
        if not 0.0 <= self.mount_pitch_rad < math.radians(60):
            raise ConfigError("camera.mount_pitch_rad", "must be in [0, 60) degrees")

    @property
    def fx_px(self) -> float:
        return self.width_px / (2.0 * math.tan(self.hfov_rad / 2.0))

    @property
    def intrinsics(self) -> Array:
        """K, the 3x3 intrinsic matrix."""
        f = self.fx_px
        return np.array(
            [
                [f, 0.0, (self.width_px - 1) / 2.0],
                [0.0, f, (self.height_px - 1) / 2.0],
                [0.0, 0.0, 1.0],
            ]
        )

    def scaled(self, width_px: int, height_px: int) -> CameraModel:
        """The same camera at another resolution (same field of view)."""
        return CameraModel(width_px, height_px, self.hfov_rad, self.mount_pitch_rad)


@dataclass(frozen=True)
class Pose:
    """Vehicle pose in the map frame: position NED metres, attitude radians."""

    north_m: float
    east_m: float
    down_m: float
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0

    @property
    def altitude_m(self) -> float:
        return -self.down_m


def rotation_map_from_body(roll_rad: float, pitch_rad: float, yaw_rad: float) -> Array:
    """R such that v_map = R @ v_body (Z-Y-X Euler angles)."""
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return np.asarray(rz @ ry @ rx, dtype=np.float64)


def rotation_body_from_camera(mount_pitch_rad: float) -> Array:
    """R such that v_body = R @ v_cam for the nadir mount tilted forward."""
    nadir = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    c, s = math.cos(mount_pitch_rad), math.sin(mount_pitch_rad)
    tilt = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    return np.asarray(tilt @ nadir, dtype=np.float64)


def rotation_map_from_camera(pose: Pose, camera: CameraModel) -> Array:
    return rotation_map_from_body(pose.roll_rad, pose.pitch_rad, pose.yaw_rad) @ (
        rotation_body_from_camera(camera.mount_pitch_rad)
    )


def project_ground_points(
    points_ne_m: Array, pose: Pose, camera: CameraModel
) -> tuple[Array, npt.NDArray[np.bool_]]:
    """Pixel coordinates (N, 2: u, v) of ground points (N, 2: north, east).

    The second array is True where the point lies in front of the camera.
    """
    pts = np.asarray(points_ne_m, dtype=np.float64).reshape(-1, 2)
    world = np.column_stack([pts, np.zeros(len(pts))])
    cam_pos = np.array([pose.north_m, pose.east_m, pose.down_m])
    r = rotation_map_from_camera(pose, camera)
    in_cam = (world - cam_pos) @ r  # rows: R^T (p - c)
    z = in_cam[:, 2]
    front = z > 1e-6
    k = camera.intrinsics
    with np.errstate(divide="ignore", invalid="ignore"):
        u = k[0, 0] * in_cam[:, 0] / z + k[0, 2]
        v = k[1, 1] * in_cam[:, 1] / z + k[1, 2]
    return np.column_stack([u, v]), front


def pixel_rays_map(u_px: Array, v_px: Array, pose: Pose, camera: CameraModel) -> Array:
    """Unit-free ray directions (N, 3) in the map frame through pixels (u, v)."""
    k = camera.intrinsics
    rays_cam = np.stack(
        [(u_px - k[0, 2]) / k[0, 0], (v_px - k[1, 2]) / k[1, 1], np.ones_like(u_px)], axis=-1
    )
    return rays_cam @ rotation_map_from_camera(pose, camera).T


def ground_intersections(
    u_px: Array, v_px: Array, pose: Pose, camera: CameraModel, max_range_m: float = 500.0
) -> tuple[Array, npt.NDArray[np.bool_]]:
    """Where pixel rays meet the ground plane: (N, 2 north/east) and a validity mask.

    Invalid where the ray points at or above the horizon or lands beyond
    ``max_range_m`` from the camera.
    """
    rays = pixel_rays_map(np.asarray(u_px, float), np.asarray(v_px, float), pose, camera)
    down = rays[:, 2]
    valid = down > 1e-6
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(valid, -pose.down_m / down, np.nan)
    valid &= t * np.linalg.norm(rays, axis=1) < max_range_m
    ne = np.column_stack([pose.north_m + t * rays[:, 0], pose.east_m + t * rays[:, 1]])
    return ne, valid


def ground_to_image_homography(pose: Pose, camera: CameraModel) -> Array:
    """H (3x3) mapping ground (north, east, 1) to image (u, v, 1) up to scale."""
    k = camera.intrinsics
    r_cam_map = rotation_map_from_camera(pose, camera).T
    c = np.array([pose.north_m, pose.east_m, pose.down_m])
    # x_cam = R (p - c) with p = (n, e, 0): columns for n, e and the constant.
    m = np.column_stack([r_cam_map[:, 0], r_cam_map[:, 1], -r_cam_map @ c])
    return np.asarray(k @ m, dtype=np.float64)


def footprint_ahead_m(
    camera: CameraModel, altitude_m: float, max_range_m: float = 500.0
) -> tuple[float, float]:
    """Where the image's centre column meets level ground ahead of a level vehicle at
    ``altitude_m``: (near, far) metres along the heading (negative: behind). ``far`` is
    ``max_range_m`` when the top of the column looks at or above the horizon."""
    u = np.full(2, (camera.width_px - 1) / 2.0)
    v = np.array([0.0, camera.height_px - 1.0])
    ne, valid = ground_intersections(u, v, Pose(0.0, 0.0, -altitude_m), camera, max_range_m)
    ahead = np.where(valid, ne[:, 0], max_range_m)
    return float(ahead.min()), float(ahead.max())
