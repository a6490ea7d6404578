"""From fused evidence or a labelled site map to a :class:`PlanningMap`.

Obstacles (the static layer and cells whose evidence says obstacle class)
are inflated by the one safety radius ``CostMapConfig.inflation_m``;
clearance is the Euclidean distance field to the nearest raw obstacle;
GPS shadow classes raise the cost of the ground within the profile's reach.
Pure functions: inputs are never modified.
"""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt

from companion.core.grid import GridSpec
from companion.mapping.config import CostMapConfig
from companion.mapping.costs import CostProfile
from companion.mapping.fusion import CostMap
from companion.mapping.planning_map import PlanningMap

F32 = npt.NDArray[np.float32]
BoolGrid = npt.NDArray[np.bool_]


def _distance_to(mask: BoolGrid, resolution_m: float) -> F32:
    """Metres from each cell to the nearest True cell (inf if none)."""
    if not mask.any():
        return np.full(mask.shape, np.inf, np.float32)
    free = (~mask).astype(np.uint8)
    dist = cv2.distanceTransform(free, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return (dist * resolution_m).astype(np.float32)


def planning_map_from_cost(
    grid: GridSpec,
    cost: npt.ArrayLike,
    obstacles: BoolGrid,
    shadow_sources: BoolGrid | None,
    profile: CostProfile,
    config: CostMapConfig,
    seen: BoolGrid | None = None,
    unseen_cost: float | None = None,
) -> PlanningMap:
    """Inflate obstacles and GPS shadows into a :class:`PlanningMap`. ``seen``/``unseen_cost``
    as :class:`PlanningMap` has them (None: everything known; the prior cost)."""
    out = np.asarray(cost, dtype=np.float32).copy()
    if shadow_sources is not None and shadow_sources.any() and profile.shadow_radius_m > 0:
        near = _distance_to(shadow_sources, grid.resolution_m) <= profile.shadow_radius_m
        out = np.where(near, np.maximum(out, config.shadow_cost), out).astype(np.float32)
    clearance = _distance_to(obstacles, grid.resolution_m)
    blocked = obstacles | (clearance < config.inflation_m)
    unseen = config.prior_cost if unseen_cost is None else unseen_cost
    return PlanningMap(grid, out, blocked, clearance, config.inflation_m, seen, unseen)


SEEN_WEIGHT = 1e-3
"""A cell whose (decayed) evidence weighs more than this counts as seen."""


def unseen_price(cmap: CostMap, config: CostMapConfig) -> float:
    """What a never-seen cell costs, 0..1: the expected cost of ground on this site.

    ``seen-mean``: the mean over the cells seen so far of their observed mean cost,
    with the base rate ``prior_cost`` counted as ``seen_mean_cells`` cells more, so that
    it holds until enough ground has been seen and then gives way; ``prior``: the flat
    ``prior_cost``. A site mostly of grass prices the unknown low, and a road seen once
    stands out against it; a site mostly of road prices it high, and the seen grass
    blocks are the way through.
    """
    if config.unseen_cost == "prior":
        return config.prior_cost
    seen = cmap.weight > SEEN_WEIGHT
    observed = float((cmap.cost_sum[seen] / cmap.weight[seen]).sum())
    n = float(seen.sum())
    return (observed + config.prior_cost * config.seen_mean_cells) / max(
        n + config.seen_mean_cells, 1e-9
    )


def to_planning_map(cmap: CostMap, profile: CostProfile, config: CostMapConfig) -> PlanningMap:
    """The fused map as cost, obstacles and clearance. A seen cell's cost is its observed
    mean pulled toward the unseen price by ``prior_weight`` observations; an unseen cell
    holds the unseen price (:func:`unseen_price`)."""
    w = cmap.weight
    price = unseen_price(cmap, config)
    cost = (cmap.cost_sum + price * config.prior_weight) / (w + config.prior_weight)
    seen = w > SEEN_WEIGHT
    obstacle = seen & (cmap.obstacle_sum > 0.5 * w)
    shadow = seen & (cmap.shadow_sum > 0.5 * w)
    return planning_map_from_cost(
        cmap.grid, cost, cmap.static_obstacles | obstacle, shadow, profile, config, seen, price
    )
