"""The view critic's geometry (issue 21 point 4), worked by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.core.grid import GridSpec
from companion.mapping.planning_map import PlanningMap
from companion.planning.view import ViewConfig, in_view, route_ahead, unseen_points


def test_points_in_the_wedge_ahead_count_and_the_others_do_not() -> None:
    cfg = ViewConfig(near_m=2.0, far_m=20.0, half_angle_rad=math.radians(30))
    pts = np.array([[10.0, 0.0], [10.0, 5.0], [10.0, 6.0], [1.0, 0.0], [25.0, 0.0], [-5.0, 0]])
    # From the origin facing north: (10, 0) yes; (10, 5) is 26.6 deg off, yes; (10, 6)
    # 31.0 deg, no; (1, 0) nearer than 2 m, no; (25, 0) beyond 20 m, no; behind, no.
    share = in_view(np.zeros((2, 2)), np.array([0.0, math.pi / 2]), pts, cfg)
    assert share[0] == pytest.approx(2 / 6)
    # Facing east none of them is within 30 degrees and 2..20 m.
    assert share[1] == 0.0
    assert in_view(np.zeros((1, 2)), np.zeros(1), np.zeros((0, 2)), cfg).tolist() == [0.0]


def test_the_route_is_sampled_every_step_up_to_its_reach() -> None:
    cfg = ViewConfig(route_m=5.0, step_m=1.0, far_m=10.0)
    pts = route_ahead(np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 10.0]]), cfg)
    assert pts.tolist() == [[0, 0], [1, 0], [2, 0], [3, 0], [3, 1]]


def test_only_the_route_points_on_unseen_cells_are_kept() -> None:
    grid = GridSpec(0.0, 0.0, 1.0, 10, 10)
    seen = np.zeros((10, 10), bool)
    seen[:5, :] = True  # north 0..5 m seen
    z = np.zeros((10, 10), np.float32)
    pmap = PlanningMap(grid, z, z.astype(bool), z, 0.0, seen)
    pts = np.array([[2.5, 2.5], [7.5, 2.5], [12.0, 2.0]])
    # (12, 2) is off the map: not a cell the map could have seen, nor one to look at.
    assert unseen_points(pmap, pts).tolist() == [[7.5, 2.5]]
    labels = PlanningMap(grid, z, z.astype(bool), z, 0.0, None)
    assert len(unseen_points(labels, pts)) == 0


def test_the_critic_prefers_the_rollout_that_shows_the_unseen_route() -> None:
    from companion.planning.critics import CriticInputs, view
    from companion.planning.dwa import rollout
    from companion.planning.dwa_types import DwaConfig, DwaState

    cfg = DwaConfig(view=ViewConfig(near_m=2.0, far_m=30.0, half_angle_rad=math.radians(30)))
    state = DwaState(0.0, 0.0, 0.0, 2.0, 0.0)
    # Three rollouts: straight north, turning left (west), turning right (east).
    w = np.array([0.0, -0.25, 0.25])  # 3 s at 0.25 rad/s: 43 degrees either way
    rolls = rollout(state, np.full(3, 2.0), w, cfg)
    # The route's unseen stretch lies north-east of the vehicle, 20 m out.
    unseen = np.array([[14.0, 14.0], [16.0, 16.0], [18.0, 18.0]])
    z = np.zeros((3, cfg.horizon_steps), np.float32)
    inp = CriticInputs(state, (20.0, 20.0), (20.0, 20.0), None, z, z, 10.0, 0.0, None, unseen)
    score = view(rolls, inp, cfg)
    # Turning right (toward it) ends facing it (9 degrees off from the rollout's end):
    # all of it in view, 0; straight on it is 60 degrees off and turning left more: 1.
    assert score.tolist() == [1.0, 1.0, 0.0]
    empty = CriticInputs(state, (20.0, 20.0), (20.0, 20.0), None, z, z, 10.0, 0.0, None, None)
    assert view(rolls, empty, cfg).tolist() == [0.0, 0.0, 0.0]
