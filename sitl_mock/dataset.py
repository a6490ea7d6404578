"""Training data from a world: random poses rendered into image/mask pairs.

Layout (what :mod:`companion.perception.data` reads as "sim"):
``images/NNNN.jpg`` (camera effects on), ``labels/NNNN.png`` (one uint8 class
index per pixel, clean geometry), ``poses.csv`` (world-frame pose of each) and
``dataset.json`` (:func:`dataset_metadata`: the world, the camera with its
mount tilt, the pose ranges, the seed; the trainer copies the camera into the
weights' metadata).
Poses: altitude uniform in ``altitude_m``, any yaw, roll and pitch uniform
within ``max_tilt_rad``, positions such that the whole view (with the camera's
mount tilt it reaches ahead of the vehicle) stays inside the world.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from companion.core.camera_model import CameraModel, Pose, ground_intersections
from companion.core.sitemap import load_world
from sitl_mock.render import CameraEffects, render

METADATA_FILE = "dataset.json"
"""The dataset's metadata, beside ``poses.csv``."""

_EDGE_MARGIN_M = 1.0
"""Clearance between the view's ground footprint and the world's edge, metres."""


@dataclass(frozen=True)
class DatasetConfig:
    frames: int
    seed: int = 0
    camera: CameraModel = field(default_factory=lambda: CameraModel(768, 512))
    altitude_m: tuple[float, float] = (20.0, 40.0)
    max_tilt_rad: float = math.radians(8.0)
    effects: CameraEffects = field(default_factory=CameraEffects)
    max_speed_m_s: float = 5.0

    def __post_init__(self) -> None:
        if self.frames < 1:
            raise ValueError("DatasetConfig.frames: must be >= 1")
        lo, hi = self.altitude_m
        if not 1.0 <= lo <= hi:
            raise ValueError("DatasetConfig.altitude_m: need 1 <= min <= max")
        if not 0.0 <= self.max_tilt_rad < math.radians(30):
            raise ValueError("DatasetConfig.max_tilt_rad: must be in [0, 30) degrees")


def footprint_bounds_m(pose: Pose, camera: CameraModel) -> tuple[float, float, float, float] | None:
    """(min north, max north, min east, max east) of the view's ground footprint,
    metres in the pose's frame; None where a corner of the image looks at or above
    the horizon (the footprint is unbounded)."""
    u = np.array([-0.5, camera.width_px - 0.5, camera.width_px - 0.5, -0.5])
    v = np.array([-0.5, -0.5, camera.height_px - 0.5, camera.height_px - 0.5])
    ne, valid = ground_intersections(u, v, pose, camera, max_range_m=math.inf)
    if not valid.all():
        return None
    return (
        float(ne[:, 0].min()),
        float(ne[:, 0].max()),
        float(ne[:, 1].min()),
        float(ne[:, 1].max()),
    )


_POSE_TRIES = 50
"""Attitudes drawn for one pose before giving up: a tilted view's footprint is long and
wide, and in a small world only some headings fit."""


def random_pose(
    rng: np.random.Generator, size_n_m: float, size_e_m: float, config: DatasetConfig
) -> Pose:
    """A pose whose whole ground footprint stays inside the world (``size_*_m``, metres).

    Draws the altitude, then attitudes (yaw, roll, pitch) until the view fits, then
    the position. Raises ValueError where none of :data:`_POSE_TRIES` attitudes fits.
    """
    altitude = float(rng.uniform(*config.altitude_m))
    tilt = config.max_tilt_rad
    for _ in range(_POSE_TRIES):
        roll, pitch = float(rng.uniform(-tilt, tilt)), float(rng.uniform(-tilt, tilt))
        yaw = float(rng.uniform(-math.pi, math.pi))
        bounds = footprint_bounds_m(Pose(0.0, 0.0, -altitude, roll, pitch, yaw), config.camera)
        if bounds is None:
            continue
        lo_n, hi_n = _EDGE_MARGIN_M - bounds[0], size_n_m - _EDGE_MARGIN_M - bounds[1]
        lo_e, hi_e = _EDGE_MARGIN_M - bounds[2], size_e_m - _EDGE_MARGIN_M - bounds[3]
        if lo_n <= hi_n and lo_e <= hi_e:
            north, east = float(rng.uniform(lo_n, hi_n)), float(rng.uniform(lo_e, hi_e))
            return Pose(north, east, -altitude, roll, pitch, yaw)
    raise ValueError(
        f"world too small for {altitude:.0f} m views at a "
        f"{math.degrees(config.camera.mount_pitch_rad):.0f} deg mount tilt "
        f"({size_n_m:.0f} x {size_e_m:.0f} m)"
    )


def dataset_metadata(world_dir: Path, config: DatasetConfig) -> dict[str, Any]:
    """What ``dataset.json`` records: the world, the camera, the pose ranges, the seed."""
    cam = config.camera
    return {
        "world": world_dir.name,
        "frames": config.frames,
        "seed": config.seed,
        "camera": {
            "width_px": cam.width_px,
            "height_px": cam.height_px,
            "hfov_deg": round(math.degrees(cam.hfov_rad), 6),
            "mount_pitch_deg": round(math.degrees(cam.mount_pitch_rad), 6),
        },
        "altitude_m": list(config.altitude_m),
        "max_tilt_deg": round(math.degrees(config.max_tilt_rad), 6),
        "max_speed_m_s": config.max_speed_m_s,
    }


def write_dataset(world_dir: Path, out: Path, config: DatasetConfig) -> int:
    """Render ``config.frames`` pairs into ``out``; returns how many were written."""
    world = load_world(world_dir)
    rng = np.random.default_rng(config.seed)
    (out / "images").mkdir(parents=True, exist_ok=True)
    (out / "labels").mkdir(parents=True, exist_ok=True)
    (out / METADATA_FILE).write_text(
        json.dumps(dataset_metadata(world_dir, config), indent=2) + "\n"
    )
    digits = max(3, len(str(config.frames - 1)))
    with (out / "poses.csv").open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["id", "north_m", "east_m", "down_m", "roll_deg", "pitch_deg", "yaw_deg"])
        for k in range(config.frames):
            pose = random_pose(rng, world.size_north_m, world.size_east_m, config)
            heading = rng.uniform(-math.pi, math.pi)
            speed = rng.uniform(0, config.max_speed_m_s)
            velocity = (speed * math.cos(heading), speed * math.sin(heading))
            frame = render(world, pose, config.camera, config.effects, velocity, config.seed, k)
            name = f"{k:0{digits}d}"
            ok_image = cv2.imwrite(
                str(out / "images" / f"{name}.jpg"),
                cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR),
                [cv2.IMWRITE_JPEG_QUALITY, 95],
            )
            ok_label = cv2.imwrite(str(out / "labels" / f"{name}.png"), frame.labels)
            if not (ok_image and ok_label):
                raise OSError(f"{out}: could not write frame {name}")
            writer.writerow(
                [name, f"{pose.north_m:.3f}", f"{pose.east_m:.3f}", f"{pose.down_m:.3f}"]
                + [f"{math.degrees(a):.3f}" for a in (pose.roll_rad, pose.pitch_rad, pose.yaw_rad)]
            )
    return config.frames
