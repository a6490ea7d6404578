import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from companion.planning.dwa import (
    DwaConfig,
    DwaState,
    adapt_samples,
    dynamic_window,
    plan,
    rollout,
    sample_controls,
    score,
)
from companion.planning.planner import PlannerConfig
from simtools.simulate import fly
from tests.companion.planning.helpers import make_map

CFG = DwaConfig(samples=300)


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
    assert abs(d.speed_m_s - speed) <= CFG.max_accel_m_s2 * CFG.dt_s + 1e-9 or d.reason
    assert abs(d.yawrate_rad_s - yawrate) <= CFG.max_yaw_accel_rad_s2 * CFG.dt_s + 1e-9 or (
        d.reason
    )
    assert 0 <= d.speed_m_s <= CFG.max_speed_m_s
    assert abs(d.yawrate_rad_s) <= CFG.max_yawrate_rad_s + 1e-12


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
    s = score(rolls, pmap, (58, 58), CFG)
    d = plan(state, pmap, (58, 58), CFG)
    if (~s.collides).any() and s.admissible.any():
        assert d.reason is None
        assert not s.collides[d.chosen_index]
        traj = d.trajectory_ne_m
        for on, oe, r in obstacles:
            assert np.min(np.hypot(traj[:, 0] - on, traj[:, 1] - oe)) > r
    else:
        assert d.reason is not None and d.speed_m_s == 0.0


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


def test_semantic_planner_takes_the_corridor_plain_dwa_the_direct_route():
    # A high-cost band across the direct route, with a low-cost gap 25 m to the east.
    pmap = make_map(100.0, 0.5, high=(slice(80, 120), slice(0, 130)))
    unreliable = pmap.cost > 0.5
    start, goal = (10.0, 40.0), (90.0, 40.0)
    plain = fly(pmap, unreliable, start, goal, PlannerConfig(kind="dwa"), max_time_s=150)
    semantic = fly(
        pmap, unreliable, start, goal, PlannerConfig(kind="hierarchical"), max_time_s=150
    )
    assert plain.reached and semantic.reached
    assert plain.unreliable_m > 15.0  # straight across the 20 m band
    assert semantic.unreliable_m < 1.0
    assert semantic.flight_m > plain.flight_m
    # The corridor is the gap east of the band's end (east > 65 m).
    crossing = semantic.positions_ne_m[
        (semantic.positions_ne_m[:, 0] > 40) & (semantic.positions_ne_m[:, 0] < 60)
    ]
    assert np.all(crossing[:, 1] > 65.0)


def test_semantic_term_is_the_discounted_mean_cost():
    pmap = make_map(60.0, 0.5, high=(slice(0, 120), slice(60, 120)))  # east half cost 1
    state = DwaState(30, 10, 0.0, 1.0, 0.0)
    v, w = np.array([1.0]), np.array([0.0])
    rolls = rollout(state, v, w, CFG)
    s = score(rolls, pmap, (50, 10), CFG)
    # Mean cost 0.1 (all in the west half), times the ground covered: v / v_max.
    assert s.semantic[0] == pytest.approx(0.1 * 1.0 / CFG.max_speed_m_s, abs=1e-6)
    state_e = DwaState(30, 40, 0.0, 1.0, 0.0)
    s_e = score(rollout(state_e, v, w, CFG), pmap, (50, 40), CFG)
    assert s_e.semantic[0] == pytest.approx(1.0 / CFG.max_speed_m_s)
    hover = score(rollout(state_e, np.array([0.0]), w, CFG), pmap, (50, 40), CFG)
    assert hover.semantic[0] == 0.0


def test_golden_decision():
    """Pinned: one state, one map, one decision (guards the objective and sampling)."""
    pmap = make_map(60.0, 0.5, high=(slice(50, 70), slice(40, 80)), obstacles=[(40, 22, 2.0)])
    d = plan(DwaState(20, 30, math.radians(80), 1.5, 0.1), pmap, (55, 30), DwaConfig())
    assert d.samples == 1000 and d.admissible == 1000
    assert d.chosen_index == 950
    assert d.speed_m_s == pytest.approx(1.7, abs=1e-9)
    assert d.yawrate_rad_s == pytest.approx(-0.10943951023931953, abs=1e-9)
    assert d.best[0].objective == pytest.approx(1.044169145135422, abs=1e-6)
    assert d.best[0].semantic == pytest.approx(0.04250000063329935, abs=1e-7)
    assert d.best[0].heading == pytest.approx(0.6146691455154019, abs=1e-6)


def test_budget_adapts_sample_count():
    n, changed = adapt_samples(1000, elapsed_s=0.1, deadline_s=0.05)
    assert changed and n == 400
    n, changed = adapt_samples(400, elapsed_s=0.01, deadline_s=0.05)
    assert changed and n == 501
    assert adapt_samples(500, 0.03, 0.05) == (500, False)
