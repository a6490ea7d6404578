"""The acceptance scenarios of issue 11, flown closed-loop against the mock's dynamics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.core.grid import GridSpec
from companion.mapping.config import CostMapConfig
from companion.mapping.costs import get_profile
from companion.mapping.inflation import planning_map_from_cost
from companion.mapping.static import height_obstacles
from companion.planning.planner import PlannerConfig, RecoveryConfig
from simtools.simulate import Flight, fly
from tests.companion.planning.helpers import band_map

SEMANTIC = ("semantic-dwa", "hierarchical")
# semantic-dwa with no global search anywhere (`companion plan --local-recovery`). It
# crosses the bands that a way round needs a search to find (the gap 16 m to the
# side, the band's end 20 m off), so it flies the scenarios that need none.
ALONE = "semantic-dwa-alone"
CRUISE_M_S = PlannerConfig().dwa.max_speed_m_s
STUCK_S = PlannerConfig().recovery.stuck_after_s


def _fly(pmap, start, goal, kind, max_time_s=150.0) -> Flight:
    if kind == ALONE:
        cfg = PlannerConfig(kind="semantic-dwa", recovery=RecoveryConfig(global_path=False))
    else:
        cfg = PlannerConfig(kind=kind)
    return fly(pmap, pmap.cost > 0.5, start, goal, cfg, max_time_s=max_time_s)


def _in_band(flight: Flight, north: tuple[float, float]) -> np.ndarray:
    n = flight.positions_ne_m[:, 0]
    return (n >= north[0]) & (n < north[1])


@pytest.mark.parametrize("kind", SEMANTIC)
def test_band_of_cost_one_with_a_gap_is_crossed_through_the_gap(kind: str) -> None:
    # Cost 1.0 from north 45 to 60 m across the map, a 12 m gap 16 m east of the line.
    north, gap = (45.0, 60.0), (40.0, 52.0)
    pmap = band_map(north, gap_east_m=gap)
    f = _fly(pmap, (10.0, 30.0), (90.0, 30.0), kind)
    assert f.reached
    crossing = f.positions_ne_m[_in_band(f, north)]
    assert len(crossing) > 0
    assert np.all((crossing[:, 1] >= gap[0]) & (crossing[:, 1] < gap[1])), crossing[:, 1].min()
    assert f.unreliable_m < 0.5
    assert f.longest_hover_s < STUCK_S + 2.0, f.longest_hover_s


@pytest.mark.parametrize("kind", [*SEMANTIC, ALONE])
def test_band_without_a_gap_is_crossed_fast_and_straight(kind: str) -> None:
    north = (45.0, 60.0)
    pmap = band_map(north)
    f = _fly(pmap, (10.0, 30.0), (90.0, 30.0), kind)
    assert f.reached
    over = _in_band(f, north)
    # Never hovers: above half the cruise speed over all of the band, and no stretch
    # below the hover speed longer than the start's (the take-off from rest) anywhere.
    assert f.speed_m_s[over].min() > 0.5 * CRUISE_M_S, f.speed_m_s[over].min()
    assert f.longest_hover_s < 2.0, f.longest_hover_s
    # Perpendicular: the shortest way across, within 1.15 x the band's width.
    idx = np.flatnonzero(over)
    seg = np.hypot(*np.diff(f.positions_ne_m[idx[0] - 1 : idx[-1] + 1], axis=0).T)
    assert seg.sum() < 1.15 * (north[1] - north[0]), seg.sum()


@pytest.mark.parametrize("kind", SEMANTIC)
def test_band_of_cost_08_with_a_short_detour_is_avoided(kind: str) -> None:
    # Cost 0.8 from north 45 to 60, east 0..55; start and goal at east 35: going round
    # the band's east end is 17 % longer than the 80 m straight line.
    north = (45.0, 60.0)
    pmap = band_map(north, band_east_m=(0.0, 55.0), band_cost=0.8)
    start, goal = (10.0, 35.0), (90.0, 35.0)
    detour = math.hypot(35, 22) + 15 + math.hypot(30, 22)
    assert detour < 1.2 * 80.0
    f = _fly(pmap, start, goal, kind)
    assert f.reached
    assert f.unreliable_m < 1.0, f.unreliable_m
    assert f.longest_hover_s < STUCK_S + 2.0, f.longest_hover_s
    # The local planner alone finds the way round by recovering along a global path.
    assert f.flight_m < (1.25 if kind == "hierarchical" else 1.35) * 80.0, f.flight_m


@pytest.mark.parametrize("kind", ["dwa", *SEMANTIC, ALONE])
def test_a_goal_inside_water_is_reached(kind: str) -> None:
    # A 30 x 30 m lake of cost 1 with the goal at its middle.
    pmap = band_map((60.0, 90.0), band_east_m=(35.0, 65.0))
    f = _fly(pmap, (10.0, 50.0), (75.0, 50.0), kind)
    assert f.reached, kind
    assert f.longest_hover_s < STUCK_S + 2.0, f.longest_hover_s


def _building_map(height_m: float) -> tuple:
    n, res = 200, 0.5
    grid = GridSpec(0.0, 0.0, res, n, n)
    heights = np.zeros((n, n), np.float32)
    footprint = (slice(90, 110), slice(80, 120))  # north 45-55 m, east 40-60 m
    heights[footprint] = height_m
    cfg = CostMapConfig(inflation_m=2.0)
    blocked = height_obstacles(heights, 20.0, cfg)
    cost = np.full((n, n), 0.1, np.float32)
    pmap = planning_map_from_cost(grid, cost, blocked, None, get_profile("default"), cfg)
    return pmap, footprint


@pytest.mark.parametrize("kind", ["dwa", *SEMANTIC, ALONE])
def test_a_building_taller_than_the_altitude_is_never_entered(kind: str) -> None:
    pmap, _ = _building_map(40.0)  # 40 m tall, flown at 20 m: straight on the line
    f = _fly(pmap, (10.0, 50.0), (90.0, 50.0), kind)
    assert f.reached
    n, e = f.positions_ne_m[:, 0], f.positions_ne_m[:, 1]
    # The footprint plus the vehicle's radius (1 m of the 2 m inflation).
    inside = (n > 44.0) & (n < 56.0) & (e > 39.0) & (e < 61.0)
    assert not inside.any(), f.positions_ne_m[inside][:3]


def test_a_low_building_is_no_obstacle() -> None:
    pmap, footprint = _building_map(10.0)
    assert not pmap.obstacles.any()
    tall, _ = _building_map(16.0)  # within the 5 m margin of 20 m
    assert tall.obstacles[footprint].all()
