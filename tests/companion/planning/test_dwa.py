import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from companion.planning.dwa import (
    adapt_samples,
    dynamic_window,
    gather,
    lookahead_togo,
    plan,
    rollout,
    sample_controls,
    score,
)
from companion.planning.dwa_types import DwaConfig, DwaState
from companion.planning.planner import PlannerConfig, RecoveryConfig
from simtools.simulate import fly
from tests.companion.planning.helpers import band_map, make_map

CFG = DwaConfig(samples=300)
# The limits the tests below check against, from DwaConfig's documented defaults: a
# period of 0.1 s, 2 m/s^2, 120 deg/s^2, 4 m/s and 60 deg/s.
DV_M_S = 2.0 * 0.1
DW_RAD_S = math.radians(120.0) * 0.1
MAX_SPEED_M_S = 4.0
MAX_YAWRATE_RAD_S = math.radians(60.0)


def test_window_respects_acceleration_limits():
    state = DwaState(0, 0, 0, speed_m_s=2.0, yawrate_rad_s=0.2)
    w = dynamic_window(state, CFG)
    assert w.max_speed_m_s - 2.0 <= CFG.max_accel_m_s2 * CFG.dt_s + 1e-12
    assert 2.0 - w.min_speed_m_s <= CFG.max_accel_m_s2 * CFG.dt_s + 1e-12
    assert w.max_yawrate_rad_s - 0.2 <= CFG.max_yaw_accel_rad_s2 * CFG.dt_s + 1e-12
    assert -CFG.max_yawrate_rad_s <= w.min_yawrate_rad_s


@given(speed=st.floats(0, 4), yawrate=st.floats(-1, 1), yaw=st.floats(-3.1, 3.1))
@settings(max_examples=40, deadline=None)
def test_commands_respect_dynamic_limits(speed, yawrate, yaw):
    pmap = make_map(60.0, 1.0)
    state = DwaState(30, 30, yaw, speed, yawrate)
    d = plan(state, pmap, (55, 55), CFG)
    # An open map and rollouts of at most 12 m from its middle: something is always
    # admissible, so the command must lie in the window (a stop outside it would be
    # the no-admissible-rollout rule, which this map never calls for).
    assert d.reason is None, d.reason
    assert abs(d.speed_m_s - speed) <= DV_M_S + 1e-9
    assert abs(d.yawrate_rad_s - yawrate) <= DW_RAD_S + 1e-9
    assert 0 <= d.speed_m_s <= MAX_SPEED_M_S
    assert abs(d.yawrate_rad_s) <= MAX_YAWRATE_RAD_S + 1e-12


@given(
    obstacles=st.lists(
        st.tuples(st.floats(5, 55), st.floats(5, 55), st.floats(0.5, 4)), min_size=1, max_size=8
    ),
    yaw=st.floats(-3.1, 3.1),
    speed=st.floats(0, 4),
)
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_never_picks_a_colliding_rollout_when_a_free_one_exists(obstacles, yaw, speed):
    pmap = make_map(60.0, 0.5, obstacles=obstacles)
    state = DwaState(30, 30, yaw, speed, 0.0)
    window = dynamic_window(state, CFG)
    v, w = sample_controls(window, CFG.samples)
    rolls = rollout(state, v, w, CFG)
    s = score(rolls, gather(state, rolls, pmap, (58, 58), (58, 58), None), CFG)
    d = plan(state, pmap, (58, 58), CFG)
    if s.admissible.any():
        assert d.reason is None
        assert s.admissible[d.chosen_index]
        traj = d.trajectory_ne_m
        # The planner sees the obstacles rasterised on 0.5 m cells, so a circle's edge
        # is known to within half a cell's diagonal (hypothesis found a start 0.38 m
        # from an edge whose chosen rollout came 0.085 m inside the exact circle).
        edge_m = 0.5 * np.sqrt(2.0) / 2.0
        for on, oe, r in obstacles:
            assert np.min(np.hypot(traj[:, 0] - on, traj[:, 1] - oe)) > r - edge_m
    else:
        assert d.reason is not None and d.speed_m_s == 0.0
        assert d.rejected_by.get("clearance") == len(v)


def test_reaches_goal_in_an_empty_world():
    pmap = make_map(100.0, 0.5)
    for kind in ("dwa", "semantic-dwa", "hierarchical"):
        f = fly(
            pmap,
            np.zeros(pmap.cost.shape, bool),
            (10, 10),
            (80, 70),
            PlannerConfig(kind=kind),
            max_time_s=120,
        )
        assert f.reached, kind
        straight = math.hypot(70, 60)
        assert f.flight_m < straight * 1.15, (kind, f.flight_m)


def test_golden_decision():
    """One state, one map, one decision, its values worked out by hand.

    The vehicle at (20, 30) m, heading 80 deg (almost east), 1.5 m/s, 0.1 rad/s; the
    goal due north at (55, 30). Its window: 1.3..1.7 m/s, 0.1 -/+ 12 deg/s. Within
    its 3 s rollouts (at most 5.1 m, north at most 21.7 m) all ground costs 0.1 (the
    costly block starts at north 25 m) and the obstacle (40, 22) lies 19 m off, beyond
    the clearance cap (10 m): every sample is admissible, exposure is the same for all
    (it prices time, not distance), clearance scores 0, so the best sample is the one
    that closes on the goal and its bearing most: top speed, hardest right turn, a
    corner of the window, sample 19 x 50 + 0 of the 20 x 50 grid. Without the
    lookahead (``lookahead_m=0``; it has its own tests below).
    """
    pmap = make_map(60.0, 0.5, high=(slice(50, 70), slice(40, 80)), obstacles=[(40, 22, 2.0)])
    cfg = DwaConfig(lookahead_m=0.0)
    state, goal = DwaState(20, 30, math.radians(80), 1.5, 0.1), (55.0, 30.0)
    d = plan(state, pmap, goal, cfg)
    v, w = 1.5 + DV_M_S, 0.1 - DW_RAD_S
    assert d.samples == 1000 and d.admissible == 1000
    assert d.chosen_index == 19 * 50 + 0
    assert d.speed_m_s == pytest.approx(v, abs=1e-12)
    assert d.yawrate_rad_s == pytest.approx(w, abs=1e-12)
    # The rollout as PythonRobotics integrates it: yaw first, then the position.
    k = np.arange(1, 31)
    yaw = math.radians(80) + w * 0.1 * k
    north = 20.0 + v * 0.1 * np.cumsum(np.cos(yaw))
    east = 30.0 + v * 0.1 * np.cumsum(np.sin(yaw))
    assert north.max() < 25.0  # never over the costly block: the premise above
    # The critics by their definitions (module critics), weights 1, 80, 2, 2, 1.
    progress = math.hypot(goal[0] - north[-1], goal[1] - east[-1]) - 35.0
    exposure = 80.0 * sum(0.1 * math.exp(-0.2 * 0.1 * i) * 0.1 for i in range(1, 31))
    off = math.atan2(goal[1] - east[-1], goal[0] - north[-1]) - yaw[-1]
    heading = 2.0 * abs(math.atan2(math.sin(off), math.cos(off))) / math.pi
    speed = 1.0 * (1.0 - v / 4.0)
    scores = d.best[0].scores
    assert set(scores) == {"progress", "exposure", "heading", "clearance", "speed", "view"}
    assert scores["view"] == 0.0  # a map made from labels: nothing on any route is unseen
    # rel 1e-6: the map stores cost 0.1 as a float32 (0.1 + 1.5e-9).
    assert scores["exposure"] == pytest.approx(exposure, rel=1e-6)
    assert scores["progress"] == pytest.approx(progress, abs=1e-9)
    assert scores["heading"] == pytest.approx(heading, abs=1e-9)
    assert scores["clearance"] == 0.0
    assert scores["speed"] == pytest.approx(speed, abs=1e-12)
    assert d.best[0].objective == pytest.approx(progress + exposure + heading + speed, rel=1e-6)


def test_budget_adapts_sample_count():
    n, changed = adapt_samples(1000, elapsed_s=0.1, deadline_s=0.05)
    assert changed and n == 400
    n, changed = adapt_samples(400, elapsed_s=0.01, deadline_s=0.05)
    assert changed and n == 501
    assert adapt_samples(500, 0.03, 0.05) == (500, False)


def test_lookahead_on_uniform_ground_is_the_priced_distance():
    # Cost 0.1 everywhere: every continuation metre and the rest cost 1 + 20 * 0.1 = 3.
    pmap = make_map(200.0, 0.5)
    cfg = DwaConfig(lookahead_k=20.0)
    state = DwaState(20.0, 30.0, 0.0, 2.0, 0.0)
    v, w = sample_controls(dynamic_window(state, cfg), cfg.samples)
    rolls = rollout(state, v, w, cfg)
    goal = (150.0, 90.0)
    togo, here = lookahead_togo(state, rolls, pmap, goal, cfg)
    end = rolls.positions_ne_m[:, -1, :]
    dist = np.hypot(goal[0] - end[:, 0], goal[1] - end[:, 1])
    np.testing.assert_allclose(togo, 3.0 * dist, rtol=1e-5)
    assert here == pytest.approx(3.0 * math.hypot(130.0, 60.0), rel=1e-5)


def test_lookahead_turns_toward_a_gap_beyond_the_rollout_horizon():
    # A band of cost 1 from north 45 to 60 m with a gap 16-28 m east of the line to
    # the goal; the vehicle 25 m short of it, beyond what its 3 s rollouts reach.
    pmap = band_map((45.0, 60.0), gap_east_m=(46.0, 58.0))
    local = PlannerConfig(kind="semantic-dwa", recovery=RecoveryConfig(global_path=False)).local
    state, goal = DwaState(20.0, 30.0, 0.0, 3.0, 0.0), (90.0, 30.0)
    reach = local.max_speed_m_s * local.dt_s * local.horizon_steps
    assert reach < 45.0 - state.north_m
    seen = plan(state, pmap, goal, local, goal_ne_m=goal)
    blind = plan(state, pmap, goal, replace(local, lookahead_m=0.0), goal_ne_m=goal)
    # With the lookahead it turns east, toward the gap; without, it flies straight on.
    assert seen.yawrate_rad_s > 0.1, seen.yawrate_rad_s
    assert seen.trajectory_ne_m[-1, 1] > 31.0
    assert abs(blind.yawrate_rad_s) < 0.05, blind.yawrate_rad_s
    assert "progress" in seen.best[0].scores


def test_only_semantic_dwa_alone_has_the_lookahead():
    alone = RecoveryConfig(global_path=False)
    assert PlannerConfig(kind="dwa", recovery=alone).local.lookahead_m == 0.0
    assert PlannerConfig(kind="semantic-dwa", recovery=alone).local.lookahead_m > 0.0
    assert PlannerConfig(kind="semantic-dwa").local.lookahead_m == 0.0
