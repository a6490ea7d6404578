"""Training data from a world: random poses rendered into image/mask pairs.

Layout (what :mod:`companion.perception.data` reads as "sim"):
``images/NNNN.jpg`` (camera effects on), ``labels/NNNN.png`` (one uint8 class
index per pixel, clean geometry) and ``poses.csv`` (world-frame pose of each).
Poses: altitude uniform in ``altitude_m``, any yaw, roll and pitch uniform
within ``max_tilt_rad``, positions such that the view stays inside the world.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from companion.core.camera_model import CameraModel, Pose
from companion.core.sitemap import load_world
from sitl_mock.render import CameraEffects, render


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


def random_pose(
    rng: np.random.Generator, size_n_m: float, size_e_m: float, config: DatasetConfig
) -> Pose:
    """A pose whose footprint (about altitude x tan(hfov/2) around it) stays inside the world."""
    altitude = float(rng.uniform(*config.altitude_m))
    margin = altitude * math.tan(config.camera.hfov_rad / 2) * 1.1 + altitude * math.tan(
        config.max_tilt_rad
    )
    if 2 * margin >= min(size_n_m, size_e_m):
        raise ValueError(
            f"world too small for {altitude:.0f} m views ({size_n_m:.0f} x {size_e_m:.0f} m)"
        )
    tilt = config.max_tilt_rad
    return Pose(
        float(rng.uniform(margin, size_n_m - margin)),
        float(rng.uniform(margin, size_e_m - margin)),
        -altitude,
        float(rng.uniform(-tilt, tilt)),
        float(rng.uniform(-tilt, tilt)),
        float(rng.uniform(-math.pi, math.pi)),
    )


def write_dataset(world_dir: Path, out: Path, config: DatasetConfig) -> int:
    """Render ``config.frames`` pairs into ``out``; returns how many were written."""
    world = load_world(world_dir)
    rng = np.random.default_rng(config.seed)
    (out / "images").mkdir(parents=True, exist_ok=True)
    (out / "labels").mkdir(parents=True, exist_ok=True)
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
