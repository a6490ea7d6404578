"""The speed bound from the ground seen ahead (issue 21 point 3), on hand-made maps."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.core.grid import GridSpec
from companion.mapping.planning_map import PlanningMap
from companion.planning.seen_ahead import (
    SeenSpeedConfig,
    bound_speeds,
    seen_ahead_m,
    stopping_speed_m_s,
)

GRID = GridSpec(0.0, 0.0, 1.0, 40, 40)  # 1 m cells, 40 x 40 m, south-west corner at 0


def seen_map(seen: np.ndarray) -> PlanningMap:
    shape = (GRID.rows, GRID.cols)
    z = np.zeros(shape, np.float32)
    return PlanningMap(GRID, z, np.zeros(shape, bool), np.full(shape, 99.0, np.float32), 0.0, seen)


def north_strip(rows: int) -> np.ndarray:
    seen = np.zeros((GRID.rows, GRID.cols), bool)
    seen[:rows, :] = True  # cells north 0 .. rows m seen
    return seen


def test_the_stopping_speed_solves_delay_plus_braking_by_hand() -> None:
    # d = 12 m, delay 1 s, 2 m/s^2: v + v^2 / 4 = 12, v^2 + 4 v - 48 = 0, v = -2 + sqrt(52).
    assert stopping_speed_m_s(np.array([12.0]), 1.0, 2.0)[0] == pytest.approx(-2 + math.sqrt(52))
    # No delay: v = sqrt(2 a d) = sqrt(48).
    assert stopping_speed_m_s(np.array([12.0]), 0.0, 2.0)[0] == pytest.approx(math.sqrt(48))
    assert stopping_speed_m_s(np.array([0.0, -3.0]), 1.0, 2.0).tolist() == [0.0, 0.0]


def test_the_seen_stretch_ends_at_the_first_unseen_cell_along_the_heading() -> None:
    pmap = seen_map(north_strip(25))
    cfg = SeenSpeedConfig(range_m=30.0, step_m=0.5)
    # From (5, 5): north, ground is seen up to north 25 m, 20 m on; east, all 30 m (the
    # map's edge is 35 m off); south, 5 m to the map's edge (off the map is unseen).
    d = seen_ahead_m(pmap, 5.0, 5.0, np.array([0.0, math.pi / 2, math.pi]), cfg)
    assert d.tolist() == pytest.approx([20.0, 30.0, 5.0], abs=0.5)


def test_unseen_ground_nearer_than_the_blind_strip_does_not_end_it() -> None:
    seen = north_strip(25)
    seen[:8, :] = False  # the strip under and just ahead of the vehicle: never seen
    near = seen_ahead_m(seen_map(seen), 5.0, 20.0, np.array([0.0]), SeenSpeedConfig())
    blind = seen_ahead_m(seen_map(seen), 5.0, 20.0, np.array([0.0]), SeenSpeedConfig(blind_m=4.0))
    assert near[0] == pytest.approx(0.0, abs=0.5)
    assert blind[0] == pytest.approx(20.0, abs=0.5)


def test_each_sample_is_clipped_to_its_headings_bound_never_below_the_floor() -> None:
    pmap = seen_map(north_strip(25))
    cfg = SeenSpeedConfig(range_m=30.0, step_m=0.5)
    v = np.array([9.0, 9.0, 1.0])
    w = np.array([0.0, math.pi / 2 / 0.1, 0.0])  # north; east after one 0.1 s period
    out, limit = bound_speeds(v, w, 0.5, pmap, 5.0, 5.0, 0.0, 0.1, 2.0, cfg)
    north_limit = -2 + math.sqrt(4 + 4 * 20.0)  # 20 m seen, 1 s, 2 m/s^2
    east_limit = -2 + math.sqrt(4 + 4 * 30.0)
    assert limit.tolist() == pytest.approx([north_limit, east_limit, north_limit], abs=0.15)
    assert out.tolist() == pytest.approx([north_limit, 9.0, 1.0], abs=0.15)
    tight, _ = bound_speeds(v, w, 8.5, pmap, 5.0, 5.0, 0.0, 0.1, 2.0, cfg)
    assert tight[0] == 8.5  # the window cannot slow below 8.5 by then


def test_a_map_made_from_labels_is_seen_wherever_it_lies() -> None:
    pmap = seen_map(north_strip(0))
    known = PlanningMap(pmap.grid, pmap.cost, pmap.obstacles, pmap.clearance_m, 0.0, None)
    cfg = SeenSpeedConfig(range_m=30.0)
    assert seen_ahead_m(known, 5.0, 20.0, np.array([0.0]), cfg)[0] == 30.0
    assert seen_ahead_m(pmap, 5.0, 20.0, np.array([0.0]), cfg)[0] == 0.0
