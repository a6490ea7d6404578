"""What a camera mount tilt buys and costs: reach ahead, mask quality, far-edge error.

For one camera (the app's, at a given ``mount_pitch_rad``) at one altitude:

* **reach**: how far ahead along the heading the footprint's far edge (the
  image's top edge, centre column) lies on the ground, metres, level and at the
  pitch the mock's airframe flies at (steady cruise, and full forward
  acceleration), and where the near edge lies (negative: behind the vehicle);
* **placement error at the far edge**: how far the far edge's ground point
  moves for a 1 degree pitch error and for a 1 m altitude error, metres (the
  mock's drift is a horizontal offset of the whole pose, so it shifts every
  point of the footprint alike, at any tilt);
* **mask quality**: the shipped segmentation against the mock's true labels on
  renders of a world at that tilt and altitude: IoU of the unreliable group
  and mIoU, over the whole image and over its far third (the top rows).

``bench/bench_tilt.py`` prints the table for a list of tilts and altitudes.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt

from companion.core.camera_model import CameraModel, Pose, ground_intersections
from companion.core.reliability import DEFAULT_UNRELIABLE
from companion.core.sitemap import load_world
from companion.perception.metrics import confusion, scores
from sitl_mock.dataset import DatasetConfig, random_pose
from sitl_mock.dynamics import KinematicLimits, VehicleState
from sitl_mock.render import CameraEffects, render

Segment = Callable[[npt.NDArray[np.uint8]], npt.NDArray[np.uint8]]
"""BGR frame (H, W, 3) -> class indices (H, W), as :class:`Segmenter` is called."""


def half_vfov_rad(camera: CameraModel) -> float:
    """Half the vertical field of view, radians (to the image's top pixel edge)."""
    return math.atan(camera.height_px / 2.0 / camera.fx_px)


def edge_ground_m(
    camera: CameraModel, altitude_m: float, pitch_rad: float = 0.0
) -> tuple[float, float]:
    """(near edge, far edge): metres ahead along the heading where the image's bottom
    and top edges (centre column) meet the ground, for a vehicle at ``altitude_m``
    pitched ``pitch_rad`` (aerospace: positive nose up). The far edge is ``inf``
    where it looks at or above the horizon."""
    u = np.full(2, (camera.width_px - 1) / 2.0)
    v = np.array([camera.height_px - 0.5, -0.5])
    ne, valid = ground_intersections(
        u, v, Pose(0.0, 0.0, -altitude_m, 0.0, pitch_rad, 0.0), camera, max_range_m=math.inf
    )
    near = float(ne[0, 0]) if valid[0] else -math.inf
    far = float(ne[1, 0]) if valid[1] else math.inf
    return near, far


def airframe_pitch_rad(
    speed_m_s: float, accel_m_s2: float = 0.0, limits: KinematicLimits | None = None
) -> float:
    """The pitch (radians, negative nose down) the mock's airframe flies at ``speed_m_s``
    forward while accelerating at ``accel_m_s2`` (its drag from ``limits``)."""
    lim = limits or KinematicLimits()
    state = VehicleState(
        position_ned_m=np.array([0.0, 0.0, -10.0]),
        velocity_ned_m_s=np.array([speed_m_s, 0.0, 0.0]),
        accel_ned_m_s2=np.array([accel_m_s2, 0.0, 0.0]),
        on_ground=False,
    )
    return state.roll_pitch_rad(lim.drag_per_s)[1]


def far_edge_errors_m(camera: CameraModel, altitude_m: float) -> tuple[float, float]:
    """(1 degree pitch error, 1 m altitude error): metres the far edge's ground point
    moves for each, from the camera model (nose-up error: the larger of the two signs)."""
    far = edge_ground_m(camera, altitude_m)[1]
    pitched = edge_ground_m(camera, altitude_m, math.radians(1.0))[1]
    higher = edge_ground_m(camera, altitude_m + 1.0)[1]
    return pitched - far, higher - far


@dataclass(frozen=True)
class MaskQuality:
    """IoU of the unreliable group and mIoU over the whole image and its far third;
    NaN where the truth has no pixel of the group there (and nothing was predicted)."""

    unreliable_iou: float
    unreliable_iou_far: float
    miou: float
    miou_far: float


def mask_quality(
    world_dirs: Sequence[Path],
    camera: CameraModel,
    altitude_m: float,
    segment: Segment,
    frames_per_world: int,
    seed: int = 0,
    max_tilt_rad: float = math.radians(3.0),
) -> MaskQuality:
    """Score ``segment`` on ``frames_per_world`` renders (camera effects on) of each
    world, at ``altitude_m`` and random yaw, roll and pitch within ``max_tilt_rad``."""
    groups = {"unreliable": DEFAULT_UNRELIABLE}
    far_rows = camera.height_px // 3
    cm_all = cm_far = None
    config = DatasetConfig(
        frames=frames_per_world,
        seed=seed,
        camera=camera,
        altitude_m=(altitude_m, altitude_m),
        max_tilt_rad=max_tilt_rad,
    )
    effects = CameraEffects()
    for w, world_dir in enumerate(world_dirs):
        world = load_world(world_dir)
        rng = np.random.default_rng([seed, w])
        for k in range(frames_per_world):
            pose = random_pose(rng, world.size_north_m, world.size_east_m, config)
            frame = render(world, pose, camera, effects, (0.0, 0.0), seed, k)
            pred = segment(np.asarray(cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR), np.uint8))
            a = confusion(frame.labels, pred)
            f = confusion(frame.labels[:far_rows], pred[:far_rows])
            cm_all = a if cm_all is None else cm_all + a
            cm_far = f if cm_far is None else cm_far + f
    assert cm_all is not None and cm_far is not None  # frames_per_world >= 1 (DatasetConfig)
    s_all, s_far = scores(cm_all, groups), scores(cm_far, groups)
    return MaskQuality(
        s_all.group_iou["unreliable"], s_far.group_iou["unreliable"], s_all.miou, s_far.miou
    )


@dataclass(frozen=True)
class TiltRow:
    """One line of the table: a tilt at an altitude (metres; see the module docstring)."""

    tilt_deg: float
    altitude_m: float
    near_m: float
    reach_m: float
    reach_cruise_m: float
    reach_accel_m: float
    err_1deg_m: float
    err_1m_alt_m: float
    quality: MaskQuality | None


def tilt_row(
    base: CameraModel,
    tilt_deg: float,
    altitude_m: float,
    cruise_m_s: float,
    quality: Callable[[CameraModel, float], MaskQuality | None] | None = None,
) -> TiltRow:
    """Measure ``base`` tilted ``tilt_deg`` at ``altitude_m``; ``quality``: the mask
    scorer (None: geometry only; it may answer None: not measured there)."""
    camera = replace(base, mount_pitch_rad=math.radians(tilt_deg))
    near, far = edge_ground_m(camera, altitude_m)
    cruise = edge_ground_m(camera, altitude_m, airframe_pitch_rad(cruise_m_s))[1]
    accel = KinematicLimits().accel_xy_m_s2
    accel_far = edge_ground_m(camera, altitude_m, airframe_pitch_rad(cruise_m_s, accel))[1]
    err_deg, err_alt = far_edge_errors_m(camera, altitude_m)
    return TiltRow(
        tilt_deg,
        altitude_m,
        near,
        far,
        cruise,
        accel_far,
        err_deg,
        err_alt,
        None if quality is None else quality(camera, altitude_m),
    )


HEADER = (
    "| tilt deg | altitude m | near edge m | reach ahead m | at cruise m | accelerating m "
    "| far-edge err 1 deg m | far-edge err 1 m alt m | unreliable IoU | unreliable IoU far "
    "| mIoU | mIoU far |"
)


def format_row(row: TiltRow) -> str:
    def q(x: float | None) -> str:
        return "n/a" if x is None or not math.isfinite(x) else f"{x:.3f}"

    mq = row.quality
    cells = [
        f"{row.tilt_deg:g}",
        f"{row.altitude_m:g}",
        f"{row.near_m:.1f}",
        f"{row.reach_m:.1f}",
        f"{row.reach_cruise_m:.1f}",
        f"{row.reach_accel_m:.1f}",
        f"{row.err_1deg_m:.2f}",
        f"{row.err_1m_alt_m:.2f}",
        q(mq.unreliable_iou if mq else None),
        q(mq.unreliable_iou_far if mq else None),
        q(mq.miou if mq else None),
        q(mq.miou_far if mq else None),
    ]
    return "| " + " | ".join(cells) + " |"


def table(rows: Sequence[TiltRow]) -> list[str]:
    """The markdown table of ``rows``."""
    return [HEADER, "|" + "---|" * 12, *(format_row(r) for r in rows)]
