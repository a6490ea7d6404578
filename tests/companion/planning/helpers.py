"""Small synthetic maps for planner tests."""

from __future__ import annotations

import numpy as np

from companion.core.grid import GridSpec
from companion.mapping.config import CostMapConfig
from companion.mapping.costs import get_profile
from companion.mapping.inflation import planning_map_from_cost
from companion.mapping.planning_map import PlanningMap


def make_map(
    size_m: float = 100.0,
    resolution_m: float = 0.5,
    base_cost: float = 0.1,
    high: tuple[slice, slice] | None = None,
    obstacles: list[tuple[float, float, float]] = (),
    high_cost: float = 1.0,
    inflation_m: float = 1.0,
) -> PlanningMap:
    """A square map; ``high`` is a (rows, cols) block of cost ``high_cost``; obstacles are
    circles (north, east, radius), inflated by ``inflation_m`` (the vehicle's radius)."""
    n = int(size_m / resolution_m)
    grid = GridSpec(0.0, 0.0, resolution_m, n, n)
    cost = np.full((n, n), base_cost, np.float32)
    if high is not None:
        cost[high] = high_cost
    blocked = np.zeros((n, n), bool)
    cn, ce = grid.centre(np.arange(n)[:, None], np.arange(n)[None, :])
    for on, oe, r in obstacles:
        blocked |= np.hypot(cn - on, ce - oe) <= r
    return planning_map_from_cost(
        grid, cost, blocked, None, get_profile("default"), CostMapConfig(inflation_m=inflation_m)
    )


def band_map(
    band_north_m: tuple[float, float],
    band_east_m: tuple[float, float] = (0.0, 100.0),
    gap_east_m: tuple[float, float] | None = None,
    band_cost: float = 1.0,
    size_m: float = 100.0,
    resolution_m: float = 0.5,
) -> PlanningMap:
    """A band of ``band_cost`` across the map between two norths (metres), over an east
    range, with an optional gap (east range) of base cost."""
    n = int(size_m / resolution_m)

    def cells(a: float, b: float) -> slice:
        return slice(round(a / resolution_m), round(b / resolution_m))

    rows = cells(*band_north_m)
    cost = np.full((n, n), 0.1, np.float32)
    cost[rows, cells(*band_east_m)] = band_cost
    if gap_east_m is not None:
        cost[rows, cells(*gap_east_m)] = 0.1
    grid = GridSpec(0.0, 0.0, resolution_m, n, n)
    return planning_map_from_cost(
        grid,
        cost,
        np.zeros((n, n), bool),
        None,
        get_profile("default"),
        CostMapConfig(inflation_m=1.0),
    )
