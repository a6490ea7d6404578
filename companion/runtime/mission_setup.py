"""A flight's set-up from its mission: the grid, the static obstacles, the cost
profile, the planner's configuration, the failsafe settings, the site prior and the
obstacles a site map's building heights make at the mission's altitude.

Pure functions of the mission (and, for the prior, a site map); the app, the
lockstep evaluation and the demo build their flights with these.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import numpy.typing as npt

from companion.core.camera_model import CameraModel, footprint_ahead_m
from companion.core.grid import GridSpec
from companion.core.sitemap import World
from companion.core.taxonomy import class_index
from companion.mapping.config import CostMapConfig
from companion.mapping.costs import CostProfile, get_profile
from companion.mapping.fusion import CostMap
from companion.mapping.static import height_obstacles, static_layer
from companion.planning.critic_weights import objective_weights
from companion.planning.dwa_types import DwaConfig
from companion.planning.global_planner import GlobalConfig
from companion.planning.planner import PlannerConfig
from companion.runtime.config import AppConfig
from mission.model import Mission


def mission_grid(mission: Mission, resolution_m: float, margin_m: float) -> GridSpec:
    """A NED grid covering the geofence (or home and the targets) plus a margin."""
    if mission.geofence is not None:
        pts = [(p.north_m, p.east_m) for p in mission.geofence.polygon]
    else:
        pts = [(0.0, 0.0), *((p.north_m, p.east_m) for p in mission.targets)]
    arr = np.asarray(pts, np.float64)
    lo = arr.min(axis=0) - margin_m
    hi = arr.max(axis=0) + margin_m
    return GridSpec.covering(
        float(lo[0]), float(lo[1]), float(hi[0] - lo[0]), float(hi[1] - lo[1]), resolution_m
    )


def mission_static_obstacles(mission: Mission, grid: GridSpec) -> npt.NDArray[np.bool_]:
    """Cells the planner must never enter: outside the fence, inside no-fly polygons."""
    fence = (
        None
        if mission.geofence is None
        else [(p.north_m, p.east_m) for p in mission.geofence.polygon]
    )
    zones = tuple([(p.north_m, p.east_m) for p in zone] for zone in mission.no_fly)
    return static_layer(grid, fence, zones)


def seed_with_world(
    cmap: CostMap,
    world: World,
    world_home_ne_m: tuple[float, float],
    profile: CostProfile,
    weight: float = 1.0,
) -> CostMap:
    """The site map as a prior: every cell it covers starts with its class's cost,
    worth ``weight`` observations (camera evidence then takes over).

    ``world_home_ne_m``: where the map's home (its NED origin) lies in the world's
    metres. Cells off the world are left as they were."""
    labels, inside = world.labels_at_cells(cmap.grid, world_home_ne_m)
    cost = profile.costs[labels].astype(np.float32)
    seeded = np.where(inside, weight, 0.0).astype(np.float32)
    return replace(
        cmap,
        cost_sum=(cmap.cost_sum + np.where(inside, cost * weight, 0.0)).astype(np.float32),
        weight=(cmap.weight + seeded).astype(np.float32),
    )


def with_height_obstacles(
    cmap: CostMap,
    heights_m: npt.NDArray[np.float32] | None,
    altitude_m: float,
    config: CostMapConfig,
) -> CostMap:
    """``cmap`` with every cell whose structure reaches within the margin of
    ``altitude_m`` (metres above home; :func:`companion.mapping.static.height_obstacles`)
    added to its static obstacle layer, which inflation then widens. ``heights_m``: per
    cell of ``cmap``'s grid, metres above ground, NaN unknown; None: no heights known."""
    if heights_m is None:
        return cmap
    tall = height_obstacles(heights_m, altitude_m, config)
    return replace(cmap, static_obstacles=cmap.static_obstacles | tall)


BLIND_MARGIN_M = 1.0
"""Added to the camera's near edge for the speed bound's blind strip, metres: the
vehicle's attitude moves the near edge (nose-up while braking moves it farther ahead)."""


def planner_config(mission: Mission, camera: CameraModel | None = None) -> PlannerConfig:
    """The mission's planner at the mission's cruise speed, with its critic weights
    and exposure discount where it sets them (the others stay the objective's).
    ``camera`` (None: a nadir camera, no blind strip) sets the speed bound's blind strip:
    the ground between the vehicle and the near edge of the footprint at the mission's
    altitude (:func:`companion.core.camera_model.footprint_ahead_m`), and the view
    critic's footprint (None: the view critic scores nothing)."""
    dwa = replace(DwaConfig(), max_speed_m_s=mission.cruise_m_s)
    if camera is not None:
        near_m, far_m = footprint_ahead_m(camera, mission.altitude_m)
        if near_m > 0:
            dwa = replace(dwa, seen=replace(dwa.seen, blind_m=near_m + BLIND_MARGIN_M))
        view = replace(
            dwa.view, near_m=max(near_m, 0.0), far_m=far_m, half_angle_rad=camera.hfov_rad / 2
        )
        dwa = replace(dwa, view=view)
    weights = mission.planner_weights
    field_discount = PlannerConfig.field_discount_per_s
    if weights.discount_per_s is not None:
        # A mission's discount is every kind's, the hierarchical planner's too.
        dwa = replace(dwa, discount_per_s=weights.discount_per_s)
        field_discount = weights.discount_per_s
    overrides = weights.critic_overrides()
    global_planner = GlobalConfig()
    if overrides:
        base = objective_weights(dwa.objective, dwa.max_speed_m_s, global_planner.cost_weight)
        dwa = replace(dwa, weights=replace(base, **overrides))
    return PlannerConfig(
        kind=mission.planner,
        dwa=dwa,
        global_planner=global_planner,
        goal_tolerance_m=mission.goal_tolerance_m,
        field_discount_per_s=field_discount,
    )


def mission_profile(mission: Mission) -> CostProfile:
    """The mission's cost profile with its per-class overrides."""
    profile = get_profile(mission.cost_profile)
    if not mission.cost_overrides:
        return profile
    costs = profile.costs.copy()
    for name, cost in mission.cost_overrides.items():
        costs[class_index(name)] = cost
    return replace(profile, costs=costs)


def mission_app_config(config: AppConfig, mission: Mission) -> AppConfig:
    """``config`` with the mission's failsafe settings over its own."""
    overrides = mission.failsafe.overrides()
    if not overrides:
        return config
    # The same merge mission control checks at upload (FailsafeConfig.with_overrides).
    return replace(config, failsafe=config.failsafe.with_overrides(overrides))


__all__ = [
    "mission_app_config",
    "mission_grid",
    "mission_profile",
    "mission_static_obstacles",
    "planner_config",
    "seed_with_world",
    "with_height_obstacles",
]
