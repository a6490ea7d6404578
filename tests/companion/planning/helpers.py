"""Small synthetic maps for planner tests."""

from __future__ import annotations

import numpy as np

from companion.planning.costmap import CostMapConfig, GridSpec, PlanningMap, planning_map_from_cost
from companion.planning.costs import get_profile


def make_map(
    size_m: float = 100.0,
    resolution_m: float = 0.5,
    base_cost: float = 0.1,
    high: tuple[slice, slice] | None = None,
    obstacles: list[tuple[float, float, float]] = (),
) -> PlanningMap:
    """A square map; ``high`` is a (rows, cols) block of cost 1; obstacles are circles
    (north, east, radius)."""
    n = int(size_m / resolution_m)
    grid = GridSpec(0.0, 0.0, resolution_m, n, n)
    cost = np.full((n, n), base_cost, np.float32)
    if high is not None:
        cost[high] = 1.0
    blocked = np.zeros((n, n), bool)
    cn, ce = grid.centre(np.arange(n)[:, None], np.arange(n)[None, :])
    for on, oe, r in obstacles:
        blocked |= np.hypot(cn - on, ce - oe) <= r
    return planning_map_from_cost(
        grid, cost, blocked, None, get_profile("default"), CostMapConfig(inflation_m=0.0)
    )
