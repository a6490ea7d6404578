import math

import numpy as np
import pytest

from companion.core.camera_model import CameraModel, Pose, project_ground_points
from sitl_mock.render import CameraEffects, render
from tests.worlds import flat_world

MARKER_NE = (21.25, 28.0)  # on the world pixel grid, so the patch is centred on it


@pytest.mark.parametrize(
    "pose",
    [
        Pose(20.0, 25.0, -20.0),
        Pose(18.0, 30.0, -30.0, yaw_rad=math.radians(63)),
        Pose(25.0, 24.0, -25.0, roll_rad=0.08, pitch_rad=-0.06, yaw_rad=math.radians(-150)),
    ],
)
@pytest.mark.parametrize("mount_pitch_deg", [0.0, 20.0])
def test_marker_lands_on_predicted_pixel(pose: Pose, mount_pitch_deg: float) -> None:
    n, e = MARKER_NE
    world = flat_world(
        size_px=400, mpp=0.125, patches=(("ar-marker", n - 0.125, n + 0.125, e - 0.125, e + 0.125),)
    )
    camera = CameraModel(640, 480, math.radians(70), math.radians(mount_pitch_deg))
    frame = render(world, pose, camera)
    vv, uu = np.nonzero(frame.labels == 21)
    assert len(uu) > 0, "marker not in view"
    uv, front = project_ground_points(np.array([MARKER_NE]), pose, camera)
    assert front[0]
    err = math.hypot(uu.mean() - uv[0, 0], vv.mean() - uv[0, 1])
    assert err < 1.0, f"marker {err:.2f} px from prediction"


def test_rendering_is_deterministic_and_effects_change_pixels() -> None:
    world = flat_world()
    camera = CameraModel(320, 240)
    pose = Pose(25, 25, -20, yaw_rad=0.3)
    a = render(world, pose, camera, CameraEffects(), (3.0, 0.0), seed=7, index=4)
    b = render(world, pose, camera, CameraEffects(), (3.0, 0.0), seed=7, index=4)
    c = render(world, pose, camera, CameraEffects(), (3.0, 0.0), seed=7, index=5)
    clean = render(world, pose, camera)
    assert np.array_equal(a.rgb, b.rgb)
    assert not np.array_equal(a.rgb, c.rgb)
    assert not np.array_equal(a.rgb, clean.rgb)
    assert np.array_equal(a.labels, clean.labels)
