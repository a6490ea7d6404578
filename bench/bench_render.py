"""Renderer frames per second at 640x480 on the default worlds, one thread.

The camera server's path (effects, then one JPEG encode) is the one the
>= 100 fps target is for. Baseline in the same process: the same view computed by projecting every
output pixel's ray to the ground in NumPy and sampling the world (what the
homography warp replaces). Prints fps for both and the ratio.

    .venv/bin/python bench/bench_render.py
"""

from __future__ import annotations

import math
import statistics
import time
from pathlib import Path

import cv2
import numpy as np

from companion.core.camera_model import CameraModel, Pose, ground_intersections
from companion.core.sitemap import load_world
from sitl_mock.render import CameraEffects, render, render_jpeg

WORLDS = Path(__file__).resolve().parents[1] / "sitl_mock" / "worlds"


def raycast(world, pose, camera):  # type: ignore[no-untyped-def]
    vv, uu = np.mgrid[0 : camera.height_px, 0 : camera.width_px]
    ne, ok = ground_intersections(uu.ravel().astype(float), vv.ravel().astype(float), pose, camera)
    r, c, inside = world.pixel_of(ne[:, 0], ne[:, 1])
    keep = ok & inside
    out = np.zeros((camera.height_px * camera.width_px, 3), np.uint8)
    out[keep] = world.ortho[r[keep], c[keep]]
    return out.reshape(camera.height_px, camera.width_px, 3)


def main() -> None:
    cv2.setNumThreads(1)
    camera = CameraModel(640, 480, math.radians(70), math.radians(10))
    print(
        "| world | warp fps (clean) | warp fps (effects, JPEG round trip) "
        "| camera server fps (effects, JPEG bytes) | raycast fps | ratio |"
    )
    print("|---|---|---|---|---|---|")
    for folder in sorted(WORLDS.iterdir()):
        world = load_world(folder)
        poses = [
            Pose(
                world.size_north_m * (0.3 + 0.4 * k / 20),
                world.size_east_m * 0.5,
                -30.0,
                0.02,
                -0.03,
                k * 0.3,
            )
            for k in range(20)
        ]

        def fps(fn, poses=poses) -> float:  # type: ignore[no-untyped-def]
            times = []
            for k in range(60):
                t0 = time.perf_counter()
                fn(poses[k % 20], k)
                times.append(time.perf_counter() - t0)
            return 1.0 / statistics.median(times[10:])

        clean = fps(lambda p, k, world=world: render(world, p, camera))
        fx = fps(
            lambda p, k, world=world: render(world, p, camera, CameraEffects(), (3.0, 1.0), 0, k)
        )
        served = fps(
            lambda p, k, world=world: render_jpeg(
                world, p, camera, CameraEffects(), (3.0, 1.0), 0, k
            )
        )
        base = fps(lambda p, k, world=world: raycast(world, p, camera))
        print(
            f"| {world.name} | {clean:.0f} | {fx:.0f} | {served:.0f} | {base:.0f} "
            f"| {clean / base:.1f}x |"
        )


if __name__ == "__main__":
    main()
