"""``seed_with_world`` (companion/runtime/mission_setup.py): the site map as the cost
map's prior. Golden values worked by hand from the cell centres below."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from companion.core.grid import GridSpec
from companion.core.sitemap import DriftParams, World
from companion.core.taxonomy import NUM_CLASSES
from companion.mapping.costs import CostProfile
from companion.mapping.fusion import empty_costmap
from companion.runtime.mission_setup import seed_with_world

# A 2-pixel-wide, 3-pixel-tall world of 2 m pixels: north 0..6 m, east 0..4 m.
# North-up rows (row 0 the north edge, north 4..6 m):
LABELS = np.array([[3, 2], [1, 0], [0, 0]], np.uint8)
COST = {0: 0.25, 1: 0.5, 2: 0.75, 3: 1.0}  # per class, exact in binary


def world() -> World:
    return World(
        "tiny",
        2.0,
        51.0,
        0.0,
        0.0,
        frozenset(),
        1000.0,
        0.0,
        DriftParams(),
        LABELS,
        np.zeros((3, 2, 3), np.uint8),
        np.zeros((3, 2), np.float32),
    )


def profile() -> CostProfile:
    costs = np.full(NUM_CLASSES, 0.125)
    for index, cost in COST.items():
        costs[index] = cost
    return CostProfile("hand", costs)


def test_each_cell_starts_with_the_cost_of_the_world_class_under_its_centre() -> None:
    # The map: 2 m cells from the home (its NED origin), 4 rows (north) x 3 columns
    # (east); cell centres at north 1, 3, 5, 7 and east 1, 3, 5 m. Home lies at world
    # (1, -1) m, so the centres fall at world north 2, 4, 6, 8 and east 0, 2, 4:
    #   north 2 -> pixel row 1 (2..4 m), north 4 -> row 0 (4..6 m), 6 and 8 -> off;
    #   east 0 -> column 0 (0..2 m), east 2 -> column 1 (2..4 m), east 4 -> off.
    grid = GridSpec(0.0, 0.0, 2.0, 4, 3)
    before = empty_costmap(grid)
    # One earlier observation of cost 0.2 everywhere: the prior adds to it.
    before = replace(
        before, cost_sum=np.full((4, 3), 0.2, np.float32), weight=np.ones((4, 3), np.float32)
    )
    after = seed_with_world(before, world(), (1.0, -1.0), profile(), weight=2.0)
    inside = np.zeros((4, 3), bool)
    inside[0:2, 0:2] = True
    # cell (0, 0): row 1, col 0 -> class 1, cost 0.5; (0, 1): row 1, col 1 -> class 0,
    # 0.25; (1, 0): row 0, col 0 -> class 3, 1.0; (1, 1): row 0, col 1 -> class 2, 0.75.
    expected_cost_sum = np.full((4, 3), 0.2)
    expected_cost_sum[0, 0] = 0.2 + 2.0 * 0.5
    expected_cost_sum[0, 1] = 0.2 + 2.0 * 0.25
    expected_cost_sum[1, 0] = 0.2 + 2.0 * 1.0
    expected_cost_sum[1, 1] = 0.2 + 2.0 * 0.75
    np.testing.assert_allclose(after.cost_sum, expected_cost_sum, rtol=1e-6)
    np.testing.assert_array_equal(after.weight, np.where(inside, 3.0, 1.0))
    # The mean cost the planner reads: the 1.0 road cell worth two observations over
    # one of 0.2: (0.2 + 2) / 3.
    assert float(after.cost_sum[1, 0] / after.weight[1, 0]) == pytest.approx(2.2 / 3)
    # Nothing else of the map changes, and the input map is left as it was.
    np.testing.assert_array_equal(after.obstacle_sum, before.obstacle_sum)
    np.testing.assert_array_equal(after.shadow_sum, before.shadow_sum)
    np.testing.assert_array_equal(after.static_obstacles, before.static_obstacles)
    assert float(before.cost_sum.max()) == pytest.approx(0.2)
    assert float(before.weight.max()) == 1.0


def test_the_default_weight_is_one_observation() -> None:
    grid = GridSpec(0.0, 0.0, 2.0, 4, 3)
    after = seed_with_world(empty_costmap(grid), world(), (1.0, -1.0), profile())
    assert float(after.weight[1, 1]) == 1.0 and float(after.cost_sum[1, 1]) == 0.75
    assert float(after.weight[3, 2]) == 0.0 and float(after.cost_sum[3, 2]) == 0.0


def test_a_site_maps_heights_become_obstacles_within_the_margin_of_the_altitude() -> None:
    from companion.mapping.config import CostMapConfig
    from companion.mapping.static import heights_at_cells
    from companion.runtime.mission_setup import with_height_obstacles

    # The tiny world's heights, north-up: 30 m in its north-west pixel, 14.5 m and 15.5 m
    # in the middle row. Home at world (1, 1), a grid of 2 m cells from (-3, -3): cell
    # (i, j)'s centre is at world north 2i - 1, east 2j - 1.
    heights = np.array([[30.0, 0.0], [14.5, 15.5], [0.0, 0.0]], np.float32)
    w = replace(world(), heights_m=heights)
    grid = GridSpec(-3.0, -3.0, 2.0, 4, 3)
    at = heights_at_cells(w, grid, (1.0, 1.0))
    # World north -1, 1, 3, 5 and east -1, 1, 3: north 5 is image row 0, 3 row 1, 1 row 2;
    # east 1 is column 0, 3 column 1; north -1 and east -1 are off the world (NaN).
    expected = np.array(
        [
            [np.nan, np.nan, np.nan],
            [np.nan, 0.0, 0.0],
            [np.nan, 14.5, 15.5],
            [np.nan, 30.0, 0.0],
        ],
        np.float32,
    )
    assert np.array_equal(at, expected, equal_nan=True)
    # 20 m up, 5 m margin: taller than 15 m is an obstacle; unknown (NaN) is not.
    cmap = with_height_obstacles(empty_costmap(grid), at, 20.0, CostMapConfig())
    assert np.argwhere(cmap.static_obstacles).tolist() == [[2, 2], [3, 1]]
    assert with_height_obstacles(cmap, None, 20.0, CostMapConfig()) is cmap
