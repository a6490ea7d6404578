"""``companion plan``: fly a planner over a site map before a flight, and score it."""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt

from companion.core.grid import from_north_up
from companion.core.sitemap import World, load_world
from companion.mapping.config import CostMapConfig
from companion.mapping.costs import CostProfile, get_profile
from companion.mapping.inflation import planning_map_from_cost
from companion.mapping.planning_map import PlanningMap
from companion.mapping.static import height_obstacles, static_layer
from companion.planning.bound import BOUND_K, LowerBound, avoided_share, lower_bound
from companion.planning.dwa_types import DwaConfig
from companion.planning.planner import PlannerConfig, RecoveryConfig
from mission.model import MISSION_ALTITUDE_M, Mission, Point
from simtools.simulate import Flight, fly

BoolGrid = npt.NDArray[np.bool_]

DEFAULT_ALTITUDE_M = MISSION_ALTITUDE_M
"""The offline flights' altitude above ground, metres: a mission's default."""


def site_planning_map(
    world: World,
    profile: CostProfile,
    config: CostMapConfig,
    altitude_m: float | None = DEFAULT_ALTITUDE_M,
    static_obstacles: npt.NDArray[np.bool_] | None = None,
) -> PlanningMap:
    """The world's true labels as a planning map (row 0 south), with its GPS shadows.

    Obstacles: the profile's obstacle classes, every structure that reaches within
    ``config.obstacle_height_margin_m`` of ``altitude_m`` (metres above ground; None
    skips the heights), and ``static_obstacles`` (no-fly zones and what lies outside
    the geofence, grid order), all inflated by ``config.inflation_m``.

    The shadow's reach is the site map's ``gps_shadow.radius_m``, not the profile's:
    the site map describes this site, the profile only stands in where there is none.
    Its sources are the site's tall buildings and the profile's shadow classes.
    """
    labels = world.labels_grid()
    cost = profile.cost_of(labels).astype(np.float32)
    obstacles = np.isin(labels, sorted(profile.obstacle_classes))
    if altitude_m is not None:
        obstacles |= height_obstacles(from_north_up(world.heights_m), altitude_m, config)
    if static_obstacles is not None:
        obstacles |= static_obstacles
    tall = from_north_up(world.heights_m >= world.shadow_height_m)
    shadow = tall | np.isin(labels, sorted(profile.shadow_classes))
    site_profile = replace(profile, shadow_radius_m=world.shadow_radius_m)
    return planning_map_from_cost(world.grid, cost, obstacles, shadow, site_profile, config)


def draw(
    world: World,
    flight: Flight,
    start: tuple[float, float],
    goal: tuple[float, float],
    path: str,
    bound_ne_m: npt.NDArray[np.float64] | None = None,
) -> None:
    """Orthophoto with unreliable ground tinted red, the trajectory (cyan) and, if given,
    the lower bound's path (white) drawn on it."""
    img = cv2.cvtColor(world.ortho, cv2.COLOR_RGB2BGR).astype(np.float32)
    bad = world.unreliable_mask()
    img[bad] = 0.55 * img[bad] + 0.45 * np.array([40, 40, 230], np.float32)
    img = img.astype(np.uint8)
    r, c, _ = world.pixel_of(flight.positions_ne_m[:, 0], flight.positions_ne_m[:, 1])
    pts = np.column_stack([c, r]).astype(np.int32)
    thick = max(1, round(0.6 / world.metres_per_pixel))
    if bound_ne_m is not None:
        br, bc, _ = world.pixel_of(bound_ne_m[:, 0], bound_ne_m[:, 1])
        bpts = np.column_stack([bc, br]).astype(np.int32)
        cv2.polylines(img, [bpts], False, (255, 255, 255), max(1, thick // 2), cv2.LINE_AA)
    cv2.polylines(img, [pts], False, (255, 255, 0), thick, cv2.LINE_AA)
    for (n, e), colour in ((start, (0, 255, 0)), (goal, (0, 0, 255))):
        rr, cc, _ = world.pixel_of(n, e)
        cv2.circle(img, (int(cc), int(rr)), 3 * thick + 2, colour, -1)
    cv2.imwrite(path, img)


def mission_obstacles(world: World, mission: Mission, home_ne_m: tuple[float, float]) -> BoolGrid:
    """The mission's static layer on the world's grid (grid order): everything outside
    its geofence and inside its no-fly polygons. Mission positions are metres from
    home; ``home_ne_m`` is home in world metres."""

    def world_frame(poly: tuple[Point, ...]) -> list[tuple[float, float]]:
        return [(p.north_m + home_ne_m[0], p.east_m + home_ne_m[1]) for p in poly]

    fence = None if mission.geofence is None else world_frame(mission.geofence.polygon)
    return static_layer(world.grid, fence, tuple(world_frame(z) for z in mission.no_fly))


@dataclass(frozen=True)
class Site:
    """A world made ready for offline flights: its planning map and its true unreliable
    ground (grid order), by the world's own definition (classes and GPS shadow)."""

    world: World
    pmap: PlanningMap
    unreliable: BoolGrid


def prepare_site(
    world: World,
    profile_name: str,
    altitude_m: float = DEFAULT_ALTITUDE_M,
    static_obstacles: BoolGrid | None = None,
    config: CostMapConfig | None = None,
) -> Site:
    """The planning map of ``world`` under a cost profile, and its unreliable mask."""
    cfg = config or CostMapConfig()
    pmap = site_planning_map(world, get_profile(profile_name), cfg, altitude_m, static_obstacles)
    return Site(world, pmap, np.asarray(from_north_up(world.unreliable_mask()), bool))


@dataclass(frozen=True)
class PlanReport:
    """One flight beside the lower bound and plain DWA for the same start and goal.

    ``avoided`` is (dwa - flight) / (dwa - bound) over unreliable metres (nan when
    dwa is already at the bound; 0 for the dwa flight itself). ``bound_at_k`` is the
    same bound at the planner's own k (``GlobalConfig.cost_weight``, 20 by default:
    a metre over unreliable ground priced as the global planner prices a metre over
    cost-1 ground), and ``avoided_at_k`` the share against it: the bound's k decides
    how much flight distance it trades for unreliable metres.
    """

    flight: Flight
    bound: LowerBound
    dwa: Flight
    avoided: float
    straight_m: float
    bound_at_k: LowerBound | None = None
    avoided_at_k: float = math.nan


def evaluate(
    site: Site,
    start: tuple[float, float],
    goal: tuple[float, float],
    planner: str,
    max_time_s: float = 400.0,
    k: float = BOUND_K,
    dwa: Flight | None = None,
    config: PlannerConfig | None = None,
) -> PlanReport:
    """Fly ``planner`` and (unless given) plain dwa, and compute the lower bound over the
    site's true unreliable ground around the planning map's obstacles.

    ``config`` overrides the planner's configuration (its ``kind`` is set to ``planner``).
    """
    cfg = PlannerConfig(kind=planner) if config is None else replace(config, kind=planner)
    flight = fly(site.pmap, site.unreliable, start, goal, cfg, max_time_s=max_time_s)
    if dwa is None:
        dwa = (
            flight
            if planner == "dwa"
            else fly(
                site.pmap,
                site.unreliable,
                start,
                goal,
                # The baseline recovers as always (a local-only recovery is the
                # semantic planner's variant, not the baseline's).
                replace(cfg, kind="dwa", recovery=replace(cfg.recovery, global_path=True)),
                max_time_s=max_time_s,
            )
        )
    grid, unreliable, obstacles = site.pmap.grid, site.unreliable, site.pmap.obstacles
    bound = lower_bound(grid, unreliable, obstacles, start, goal, k)
    avoided = avoided_share(dwa.unreliable_m, flight.unreliable_m, bound.unreliable_m)
    planner_k = cfg.global_planner.cost_weight
    at_k = (
        bound
        if planner_k == k
        else lower_bound(grid, unreliable, obstacles, start, goal, planner_k)
    )
    avoided_k = avoided_share(dwa.unreliable_m, flight.unreliable_m, at_k.unreliable_m)
    straight = math.hypot(goal[0] - start[0], goal[1] - start[1])
    return PlanReport(flight, bound, dwa, avoided, straight, at_k, avoided_k)


def write_trajectory(flight: Flight, path: Path) -> None:
    """The flight as CSV: time (s), position (m), yaw (deg), speed (m/s), unreliable (0/1)."""
    with path.open("w", newline="") as f:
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


def run_plan(
    world_dir: Path,
    start: tuple[float, float],
    goal: tuple[float, float],
    planner: str,
    profile_name: str,
    out: Path,
    max_time_s: float = 400.0,
    altitude_m: float = DEFAULT_ALTITUDE_M,
    mission: Mission | None = None,
    home_ne_m: tuple[float, float] | None = None,
    objective: str = "progress",
    local_recovery: bool = False,
) -> PlanReport:
    """Fly ``planner`` from start to goal over the world (and dwa beside it, for the
    avoided share); write trajectory.csv and plan.png.

    ``mission``'s geofence and no-fly polygons become obstacles, placed with home at
    ``home_ne_m`` (world metres; default the start). ``objective`` names the local
    planner's objective (``progress``, or the paper's literal ``paper``);
    ``local_recovery`` keeps semantic-dwa's recoveries free of a global path
    (``RecoveryConfig.global_path`` False).
    """
    world = load_world(world_dir)
    static = None
    if mission is not None:
        static = mission_obstacles(world, mission, home_ne_m or start)
    site = prepare_site(world, profile_name, altitude_m, static)
    config = PlannerConfig(
        dwa=DwaConfig(objective=objective),
        recovery=RecoveryConfig(global_path=not local_recovery),
    )
    report = evaluate(site, start, goal, planner, max_time_s, config=config)
    out.mkdir(parents=True, exist_ok=True)
    write_trajectory(report.flight, out / "trajectory.csv")
    draw(world, report.flight, start, goal, str(out / "plan.png"), report.bound.path_ne_m)
    return report
