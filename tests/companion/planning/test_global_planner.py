"""The compiled global search, its field, the map-change share, and the lower bound."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from companion.core.grid import GridSpec
from companion.mapping.config import CostMapConfig
from companion.mapping.costs import get_profile
from companion.mapping.inflation import planning_map_from_cost
from companion.mapping.planning_map import PlanningMap, map_changed_fraction
from companion.planning.bound import avoided_share, lower_bound
from companion.planning.global_planner import (
    GlobalConfig,
    lookahead_point,
    path_from,
    plan_path,
)
from companion.planning.planner import PlannerConfig
from simtools.simulate import fly
from tests.companion.planning.helpers import band_map, make_map


def test_one_search_gives_the_path_from_anywhere_and_the_field():
    pmap = band_map((45.0, 60.0), gap_east_m=(70.0, 80.0))
    path, field = plan_path(pmap, (10.0, 30.0), (90.0, 30.0), GlobalConfig())
    assert path.found and field is not None
    pts = path.waypoints_ne_m
    crossing = pts[(pts[:, 0] >= 45) & (pts[:, 0] < 60)]
    assert np.all((crossing[:, 1] >= 70) & (crossing[:, 1] < 80))
    # The field falls along the path, to 0 at the goal.
    along = field.at(pts[:, 0], pts[:, 1])
    assert np.all(np.diff(along) <= 1e-6 + 0.5 * GlobalConfig().cell_m * 21)
    assert along[-1] < 3.0  # bilinear between cell centres: within a cell of 0
    # Another start reads the same search: no new Dijkstra.
    other = path_from(field, (10.0, 90.0))
    assert other.found and other.cost < path.cost


def test_obstacles_are_impassable_and_the_field_stays_finite():
    pmap = make_map(60.0, 0.5, obstacles=[(30, 30, 8.0)])
    path, field = plan_path(pmap, (10.0, 30.0), (50.0, 30.0), GlobalConfig())
    assert path.found and field is not None
    assert np.isfinite(field.field_m).all()
    d = np.hypot(path.waypoints_ne_m[:, 0] - 30, path.waypoints_ne_m[:, 1] - 30)
    assert d.min() > 8.0
    assert field.at(30.0, 30.0) > field.at(30.0, 45.0)  # rises into the obstacle


def test_goal_in_an_obstacle_has_no_path():
    pmap = make_map(60.0, 0.5, obstacles=[(50, 30, 5.0)])
    path, field = plan_path(pmap, (10.0, 30.0), (50.0, 30.0), GlobalConfig())
    assert not path.found and field is None


def test_lookahead_point_walks_along_the_path():
    pmap = make_map(60.0, 0.5)
    path, _ = plan_path(pmap, (10.0, 10.0), (10.0, 50.0), GlobalConfig())
    n, e = lookahead_point(path, (10.0, 10.0), 8.0)
    assert n == pytest.approx(10.0, abs=1.0) and e == pytest.approx(18.0, abs=1.0)


def test_map_changed_fraction_counts_cells_beyond_the_tolerance():
    a = make_map(60.0, 0.5)
    cost = np.array(a.cost)
    cost[:12, :] = 1.0  # 12 of 120 rows: 10 % of the cells
    cost[12:24, :] += 0.04  # within the tolerance (0.05): not a change
    b = replace(a, cost=cost)
    assert map_changed_fraction(a, a) == 0.0
    assert map_changed_fraction(a, b) == pytest.approx(0.1)


def test_lower_bound_takes_the_gap_and_prices_unreliable_ground():
    pmap = band_map((45.0, 60.0), gap_east_m=(70.0, 80.0))
    bad = pmap.cost > 0.5
    b = lower_bound(pmap.grid, bad, pmap.obstacles, (10.0, 30.0), (90.0, 30.0))
    assert b.found and b.unreliable_m == 0.0
    assert b.flight_m > 80.0
    # With k = 0 it goes straight across: 15 m of band.
    b0 = lower_bound(pmap.grid, bad, pmap.obstacles, (10.0, 30.0), (90.0, 30.0), k=0.0)
    assert b0.flight_m == pytest.approx(80.0, abs=1.0)
    assert b0.unreliable_m == pytest.approx(15.0, abs=1.0)
    assert avoided_share(20.0, 11.0, 2.0) == pytest.approx(0.5)
    assert math.isnan(avoided_share(2.0, 2.0, 2.0))


def _wall_with_gap(gap_west_m: float, gap_m: float, inflation_m: float) -> PlanningMap:
    """A 60 m map at 0.5 m, a 1 m thick wall across it at north 30-31 m with a gap
    (east gap_west_m .. + gap_m), inflated by ``inflation_m``."""
    n, res = 120, 0.5
    grid = GridSpec(0.0, 0.0, res, n, n)
    blocked = np.zeros((n, n), bool)
    cn, ce = grid.centre(np.arange(n)[:, None], np.arange(n)[None, :])
    blocked |= (cn >= 30.0) & (cn < 31.0) & ~((ce >= gap_west_m) & (ce < gap_west_m + gap_m))
    cost = np.full((n, n), 0.1, np.float32)
    cfg = CostMapConfig(inflation_m=inflation_m)
    return planning_map_from_cost(grid, cost, blocked, None, get_profile("default"), cfg)


@pytest.mark.parametrize("offset_m", [0.0, 0.5, 1.0, 1.5])
def test_a_gap_just_wider_than_the_inflation_is_open_to_the_search_and_to_dwa(offset_m):
    # 2 x inflation + 1 m: 1 m stays free after inflation, less than one 2 m search block.
    inflation = 1.0
    gap = 2 * inflation + 1.0
    west = 20.0 + offset_m
    pmap = _wall_with_gap(west, gap, inflation)
    centre = west + gap / 2
    start, goal = (10.0, centre), (50.0, centre)
    cfg = GlobalConfig(cell_m=2.0)
    path, ctg = plan_path(pmap, start, goal, cfg)
    assert ctg is not None and ctg.grid.resolution_m == 2.0
    si, sj, _ = ctg.grid.cells(start[0], start[1])
    assert ctg.reachable[int(si), int(sj)], offset_m  # the search itself gets through
    assert path.found and math.isfinite(path.cost)
    assert path.cost < 1.5 * 40.0 * (1 + cfg.cost_weight * 0.1), path.cost  # no way round
    f = fly(
        pmap,
        pmap.cost > 0.5,
        start,
        goal,
        PlannerConfig(kind="hierarchical", global_planner=cfg),
        max_time_s=60.0,
    )
    assert f.reached, offset_m
    crossing = f.positions_ne_m[np.abs(f.positions_ne_m[:, 0] - 30.5) < 0.5]
    assert np.all(np.abs(crossing[:, 1] - centre) < gap / 2), crossing[:, 1]
