"""The compiled global search, its field, replanning on change, and the lower bound."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from companion.planning.bound import avoided_share, lower_bound
from companion.planning.costmap import map_changed_fraction
from companion.planning.dwa import DwaState
from companion.planning.global_planner import (
    GlobalConfig,
    lookahead_point,
    path_from,
    plan_path,
    should_replan,
)
from companion.planning.planner import PlannerConfig, PlannerInputs, PlannerState, step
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


def test_map_changed_fraction_and_replanning_on_a_share():
    a = make_map(60.0, 0.5)
    cost = np.array(a.cost)
    cost[:12, :] = 1.0  # 10 % of the cells
    b = replace(a, cost=cost)
    assert map_changed_fraction(a, a) == 0.0
    assert map_changed_fraction(a, b) == pytest.approx(0.1)
    cfg = GlobalConfig(replan_change=0.05)
    assert should_replan(None, 0.0, 0.0, cfg)
    assert not should_replan(0.0, 100.0, 0.04, cfg)  # no period by default
    assert should_replan(0.0, 0.1, 0.1, cfg)


def test_planner_replans_only_when_the_map_changed_enough():
    a = make_map(60.0, 0.5)
    cfg = PlannerConfig(kind="hierarchical")
    v = DwaState(10, 10, 0.0, 1.0)
    out = step(PlannerState(), PlannerInputs(v, a, (50, 50), 0.0), cfg)
    assert out.replanned
    out2 = step(out.state, PlannerInputs(v, a, (50, 50), 5.0), cfg)
    assert not out2.replanned and out2.map_changed_fraction == 0.0
    small = np.array(a.cost)
    small[:1, :] = 1.0  # under 2 %
    out3 = step(out2.state, PlannerInputs(v, replace(a, cost=small), (50, 50), 6.0), cfg)
    assert not out3.replanned and 0 < out3.map_changed_fraction < 0.02
    big = np.array(a.cost)
    big[:20, :] = 1.0
    out4 = step(out3.state, PlannerInputs(v, replace(a, cost=big), (50, 50), 7.0), cfg)
    assert out4.replanned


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
