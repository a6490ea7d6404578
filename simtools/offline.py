"""``companion plan``: fly a planner over a site map before a flight, and score it."""

from __future__ import annotations

import csv
import math
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from companion.core.sitemap import World, load_world
from companion.planning.costmap import CostMapConfig, GridSpec, PlanningMap, planning_map_from_cost
from companion.planning.costs import CostProfile, get_profile
from companion.planning.planner import PlannerConfig
from simtools.simulate import Flight, fly


def site_planning_map(world: World, profile: CostProfile, config: CostMapConfig) -> PlanningMap:
    """The world's true labels as a planning map (row 0 south), with its GPS shadows."""
    grid = GridSpec(0.0, 0.0, world.metres_per_pixel, *world.labels.shape)
    labels = world.labels_grid()
    cost = profile.cost_of(labels).astype(np.float32)
    obstacles = np.isin(labels, sorted(profile.obstacle_classes))
    tall = np.flipud(world.heights_m >= world.shadow_height_m)
    shadow_profile = profile
    if world.shadow_radius_m > 0 and tall.any():
        shadow_profile = replace(
            profile, shadow_radius_m=max(profile.shadow_radius_m, world.shadow_radius_m)
        )
    shadow = tall | np.isin(labels, sorted(profile.shadow_classes))
    return planning_map_from_cost(grid, cost, obstacles, shadow, shadow_profile, config)


def draw(
    world: World, flight: Flight, start: tuple[float, float], goal: tuple[float, float], path: str
) -> None:
    """Orthophoto with unreliable ground tinted red and the trajectory drawn on it."""
    img = cv2.cvtColor(world.ortho, cv2.COLOR_RGB2BGR).astype(np.float32)
    bad = world.unreliable_mask()
    img[bad] = 0.55 * img[bad] + 0.45 * np.array([40, 40, 230], np.float32)
    img = img.astype(np.uint8)
    r, c, _ = world.pixel_of(flight.positions_ne_m[:, 0], flight.positions_ne_m[:, 1])
    pts = np.column_stack([c, r]).astype(np.int32)
    thick = max(1, round(0.6 / world.metres_per_pixel))
    cv2.polylines(img, [pts], False, (255, 255, 0), thick, cv2.LINE_AA)
    for (n, e), colour in ((start, (0, 255, 0)), (goal, (0, 0, 255))):
        rr, cc, _ = world.pixel_of(n, e)
        cv2.circle(img, (int(cc), int(rr)), 3 * thick + 2, colour, -1)
    cv2.imwrite(path, img)


def run_plan(
    world_dir: Path,
    start: tuple[float, float],
    goal: tuple[float, float],
    planner: str,
    profile_name: str,
    out: Path,
    max_time_s: float = 400.0,
) -> Flight:
    """Fly ``planner`` from start to goal over the world; write trajectory.csv and plan.png."""
    world = load_world(world_dir)
    profile = get_profile(profile_name)
    config = CostMapConfig()
    pmap = site_planning_map(world, profile, config)
    unreliable = np.ascontiguousarray(np.flipud(world.unreliable_mask()))
    flight = fly(pmap, unreliable, start, goal, PlannerConfig(kind=planner), max_time_s=max_time_s)
    out.mkdir(parents=True, exist_ok=True)
    with (out / "trajectory.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["time_s", "north_m", "east_m", "yaw_deg", "speed_m_s", "unreliable"])
        for t, (n, e), yaw, v, bad in zip(
            flight.times_s,
            flight.positions_ne_m,
            flight.yaw_rad,
            flight.speed_m_s,
            flight.unreliable,
            strict=True,
        ):
            w.writerow(
                [
                    f"{t:.2f}",
                    f"{n:.3f}",
                    f"{e:.3f}",
                    f"{math.degrees(yaw):.2f}",
                    f"{v:.3f}",
                    int(bad),
                ]
            )
    draw(world, flight, start, goal, str(out / "plan.png"))
    return flight
