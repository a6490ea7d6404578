"""The camera model against an oracle that shares none of its code.

The renderer and the cost map both go through ``rotation_map_from_camera``, so
a sign error there would move the rendered marker and its predicted pixel
together, and every self-consistency test would still pass. Here the rotation
is rebuilt from the angles with ``cv2.Rodrigues`` and the mount's geometry,
the intrinsics from the field of view, and OpenCV's ``projectPoints`` does the
projection; a few pixels are also worked out by hand.

Conventions under test (companion/core/camera_model.py): map frame north,
east, down; body FRD from the map by yaw about down, then pitch about the new
right axis, then roll about the new forward axis; camera x = image right, y =
image down, z = optical axis; mounted nadir with the image's top edge towards
the nose, tilted forward by ``mount_pitch_rad``; pixel centres at whole
coordinates, so the principal point is ((W - 1) / 2, (H - 1) / 2).
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import numpy.typing as npt
import pytest

from companion.core.camera_model import (
    CameraModel,
    Pose,
    ground_intersections,
    ground_to_image_homography,
    pixel_rays_map,
    project_ground_points,
)

Array = npt.NDArray[np.float64]


def _axis_angle(axis: tuple[float, float, float], angle_rad: float) -> Array:
    rotation, _ = cv2.Rodrigues(np.array(axis, dtype=np.float64) * angle_rad)
    return np.asarray(rotation, np.float64)


def oracle_map_from_camera(pose: Pose, camera: CameraModel) -> Array:
    """Columns: the camera's x, y, z axes in the map frame, built without the module."""
    map_from_body = (
        _axis_angle((0.0, 0.0, 1.0), pose.yaw_rad)
        @ _axis_angle((0.0, 1.0, 0.0), pose.pitch_rad)
        @ _axis_angle((1.0, 0.0, 0.0), pose.roll_rad)
    )
    m = camera.mount_pitch_rad
    optical_axis = np.array([math.sin(m), 0.0, math.cos(m)])  # down, tilted towards the nose
    image_right = np.array([0.0, 1.0, 0.0])  # the body's right
    image_down = np.cross(optical_axis, image_right)  # right-handed: y = z cross x
    body_from_camera = np.column_stack([image_right, image_down, optical_axis])
    return np.asarray(map_from_body @ body_from_camera, np.float64)


def oracle_intrinsics(camera: CameraModel) -> Array:
    f = (camera.width_px / 2.0) / math.tan(camera.hfov_rad / 2.0)
    return np.array(
        [
            [f, 0.0, (camera.width_px - 1) / 2.0],
            [0.0, f, (camera.height_px - 1) / 2.0],
            [0.0, 0.0, 1.0],
        ]
    )


def oracle_project(points_ne_m: Array, pose: Pose, camera: CameraModel) -> tuple[Array, Array]:
    """OpenCV's pixels (N, 2) of ground points (N, 2 north/east) and their depth (N,)."""
    cam_from_map = oracle_map_from_camera(pose, camera).T
    centre = np.array([pose.north_m, pose.east_m, pose.down_m])
    points = np.column_stack([points_ne_m, np.zeros(len(points_ne_m))])
    rvec, _ = cv2.Rodrigues(cam_from_map)
    tvec = -cam_from_map @ centre
    uv, _ = cv2.projectPoints(points, rvec, tvec, oracle_intrinsics(camera), None)
    depth = (points - centre) @ cam_from_map.T
    return np.asarray(uv, np.float64).reshape(-1, 2), depth[:, 2]


CASES = [
    (Pose(12.0, -7.0, -25.0, 0.10, -0.15, 0.70), CameraModel(640, 480, math.radians(70.0), 0.0)),
    (
        Pose(-30.0, 40.0, -40.0, -0.20, 0.05, -2.50),
        CameraModel(640, 480, math.radians(70.0), math.radians(20.0)),
    ),
    (
        Pose(5.0, 5.0, -18.0, 0.05, 0.12, 3.05),
        CameraModel(384, 256, math.radians(60.0), math.radians(35.0)),
    ),
    (
        Pose(0.0, 0.0, -30.0, -0.07, -0.09, math.radians(90.0)),
        CameraModel(320, 240, math.radians(80.0), math.radians(10.0)),
    ),
]
IDS = ["tilted-yawed", "mount-20", "mount-35-reversed", "yaw-90-mount-10"]


def visible_ground_points(pose: Pose, camera: CameraModel) -> Array:
    """Ground points (north, east) that OpenCV puts inside the image, in front of the camera."""
    rng = np.random.default_rng(7)
    span = 3.0 * pose.altitude_m
    points = np.column_stack(
        [
            pose.north_m + rng.uniform(-span, span, 4000),
            pose.east_m + rng.uniform(-span, span, 4000),
        ]
    )
    uv, depth = oracle_project(points, pose, camera)
    keep = (
        (depth > 0)
        & (uv[:, 0] >= 0)
        & (uv[:, 0] <= camera.width_px - 1)
        & (uv[:, 1] >= 0)
        & (uv[:, 1] <= camera.height_px - 1)
    )
    assert keep.sum() >= 50, "pose sees too little of the sampled ground"
    return points[keep]


@pytest.mark.parametrize(("pose", "camera"), CASES, ids=IDS)
def test_ground_points_project_where_opencv_puts_them(pose: Pose, camera: CameraModel) -> None:
    points = visible_ground_points(pose, camera)
    expected, _ = oracle_project(points, pose, camera)
    uv, front = project_ground_points(points, pose, camera)
    assert front.all()
    np.testing.assert_allclose(uv, expected, atol=1e-6, err_msg="project_ground_points")
    h = ground_to_image_homography(pose, camera)
    img = np.column_stack([points, np.ones(len(points))]) @ h.T
    np.testing.assert_allclose(
        img[:, :2] / img[:, 2:], expected, atol=1e-6, err_msg="ground_to_image_homography"
    )


@pytest.mark.parametrize(("pose", "camera"), CASES, ids=IDS)
def test_pixel_rays_meet_the_ground_where_opencv_sees_it(pose: Pose, camera: CameraModel) -> None:
    vv, uu = np.mgrid[0 : camera.height_px : 16, 0 : camera.width_px : 16]
    u, v = uu.ravel().astype(np.float64), vv.ravel().astype(np.float64)
    rays = pixel_rays_map(u, v, pose, camera)
    k_inv = np.linalg.inv(oracle_intrinsics(camera))
    expected_rays = np.column_stack([u, v, np.ones_like(u)]) @ k_inv.T
    expected_rays = expected_rays @ oracle_map_from_camera(pose, camera).T
    np.testing.assert_allclose(
        rays / np.linalg.norm(rays, axis=1, keepdims=True),
        expected_rays / np.linalg.norm(expected_rays, axis=1, keepdims=True),
        atol=1e-9,
        err_msg="pixel_rays_map",
    )
    ne, valid = ground_intersections(u, v, pose, camera, max_range_m=1e4)
    assert valid.sum() >= 0.9 * len(u)  # every case looks mostly at the ground
    back, depth = oracle_project(ne[valid], pose, camera)
    assert (depth > 0).all()
    np.testing.assert_allclose(
        back, np.column_stack([u, v])[valid], atol=1e-6, err_msg="ground_intersections"
    )


# Worked by hand: 640 x 480, HFOV 70 deg, so f = 320 / tan(35 deg) = 457.0 px and the
# principal point is (319.5, 239.5). At 20 m up a ground offset of 5 m is 5/20 of f.
F_PX = 320.0 / math.tan(math.radians(35.0))
QUARTER = F_PX * 5.0 / 20.0  # 114.25 px
NADIR = CameraModel(640, 480, math.radians(70.0), 0.0)


@pytest.mark.parametrize(
    ("yaw_deg", "point_ne_m", "pixel_uv"),
    [
        # Yaw 0: the nose (image top) faces north, the right edge east.
        (0.0, (5.0, 0.0), (319.5, 239.5 - QUARTER)),
        (0.0, (0.0, 5.0), (319.5 + QUARTER, 239.5)),
        (0.0, (0.0, -5.0), (319.5 - QUARTER, 239.5)),
        # Yaw 90: the nose faces east; north is on the vehicle's left, the image's left.
        (90.0, (5.0, 0.0), (319.5 - QUARTER, 239.5)),
        (90.0, (0.0, 5.0), (319.5, 239.5 - QUARTER)),
        (90.0, (-5.0, 0.0), (319.5 + QUARTER, 239.5)),
    ],
)
def test_nadir_camera_by_hand(
    yaw_deg: float, point_ne_m: tuple[float, float], pixel_uv: tuple[float, float]
) -> None:
    pose = Pose(0.0, 0.0, -20.0, yaw_rad=math.radians(yaw_deg))
    uv, front = project_ground_points(np.array([point_ne_m]), pose, NADIR)
    assert front[0]
    assert uv[0] == pytest.approx(pixel_uv, abs=1e-9)
    ne, valid = ground_intersections(np.array([pixel_uv[0]]), np.array([pixel_uv[1]]), pose, NADIR)
    assert valid[0]
    assert ne[0] == pytest.approx(point_ne_m, abs=1e-9)


def test_tilts_by_hand() -> None:
    below = np.array([[0.0, 0.0]])
    t = math.tan(0.1)
    # Roll right (right side down) points the camera left: the ground below moves right.
    uv, _ = project_ground_points(below, Pose(0.0, 0.0, -20.0, roll_rad=0.1), NADIR)
    assert uv[0] == pytest.approx((319.5 + F_PX * t, 239.5), abs=1e-9)
    # Nose up points the camera forward: the ground below moves to the image's bottom.
    uv, _ = project_ground_points(below, Pose(0.0, 0.0, -20.0, pitch_rad=0.1), NADIR)
    assert uv[0] == pytest.approx((319.5, 239.5 + F_PX * t), abs=1e-9)
    # A 30 deg forward mount, yaw 90: the optical axis meets the ground 20 tan 30 m east
    # (ahead), and the ground below is tan 30 of f under the image centre.
    forward = CameraModel(640, 480, math.radians(70.0), math.radians(30.0))
    pose = Pose(0.0, 0.0, -20.0, yaw_rad=math.radians(90.0))
    ahead = 20.0 * math.tan(math.radians(30.0))
    uv, _ = project_ground_points(np.array([[0.0, ahead], [0.0, 0.0]]), pose, forward)
    assert uv[0] == pytest.approx((319.5, 239.5), abs=1e-9)
    assert uv[1] == pytest.approx((319.5, 239.5 + F_PX * math.tan(math.radians(30.0))), abs=1e-9)
