"""The critics one by one, the decision record, and the loop reference."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.planning import critics
from companion.planning.dwa import (
    choose,
    dynamic_window,
    gather,
    plan,
    rollout,
    sample_controls,
    score,
)
from companion.planning.dwa_reference import plan_loop
from companion.planning.dwa_types import DwaConfig, DwaState
from companion.planning.global_planner import GlobalConfig, cost_to_go
from tests.companion.planning.helpers import make_map

CFG = DwaConfig(samples=300)


def _inputs(state, v, w, pmap, target=(50.0, 10.0), field=None, cfg=CFG):
    rolls = rollout(state, np.asarray(v, float), np.asarray(w, float), cfg)
    return rolls, gather(state, rolls, pmap, target, target, field)


def test_exposure_is_per_unit_of_time_so_hovering_over_bad_ground_costs():
    pmap = make_map(60.0, 0.5, high=(slice(0, 120), slice(60, 120)))  # east half cost 1
    discounted_s = float(np.sum(CFG.dt_s * np.exp(-0.2 * CFG.dt_s * np.arange(1, 31))))
    # Over cost-1 ground every rollout that stays on it costs the same per second,
    # hovering included: slowing down never makes it cheaper.
    rolls, inp = _inputs(DwaState(30, 45, 0.0, 0.0), [0.0, 1.0, 4.0], [0.0] * 3, pmap)
    e = critics.exposure(rolls, inp, CFG)
    assert e == pytest.approx([discounted_s] * 3, rel=1e-5)
    # Over cost-0.1 ground it is a tenth of that.
    rolls, inp = _inputs(DwaState(30, 10, 0.0, 0.0), [0.0], [0.0], pmap)
    assert critics.exposure(rolls, inp, CFG)[0] == pytest.approx(0.1 * discounted_s, rel=1e-5)


def test_crossing_fast_is_cheaper_than_slowly():
    # A rollout that leaves the costly half early meets less exposure than one that
    # dawdles in it: the exposure critic rewards leaving bad ground quickly.
    pmap = make_map(60.0, 0.5, high=(slice(0, 120), slice(60, 120)))
    rolls, inp = _inputs(DwaState(30, 32, -math.pi / 2, 2.0), [1.0, 4.0], [0.0, 0.0], pmap)
    slow, fast = critics.exposure(rolls, inp, CFG)
    assert fast < slow


def test_goal_exemption_lets_a_goal_in_water_be_reached():
    pmap = make_map(60.0, 0.5, base_cost=1.0)
    state = DwaState(30, 30, 0.0, 2.0)
    rolls, inp = _inputs(state, [2.0], [0.0], pmap, target=(35.0, 30.0))
    assert critics.exposure(rolls, inp, CFG)[0] == 0.0  # all of it within 8 m of the goal
    far = gather(state, rolls, pmap, (35.0, 30.0), (58.0, 58.0), None)
    assert critics.exposure(rolls, far, CFG)[0] > 0.0


def test_progress_follows_the_field_not_the_straight_line():
    # A wall of cost 1 between start and goal, open in the east: the field says the
    # way on is east, the straight line says north.
    pmap = make_map(60.0, 0.5, high=(slice(60, 100), slice(0, 90)))  # north 30-50, east < 45
    field = cost_to_go(pmap, (56.0, 10.0), GlobalConfig())
    state = DwaState(20, 10, 0.0, 2.0)
    rolls, inp = _inputs(state, [2.0, 2.0], [0.0, -0.0], pmap, field=field)
    north = critics.progress(rolls, inp, CFG)[0]
    east_state = DwaState(20, 10, math.pi / 2, 2.0)
    rolls_e, inp_e = _inputs(east_state, [2.0], [0.0], pmap, field=field)
    east = critics.progress(rolls_e, inp_e, CFG)[0]
    assert east < north  # more progress (more negative) toward the opening
    no_field = critics.progress(rolls, gather(state, rolls, pmap, (56, 10), (56, 10), None), CFG)
    assert no_field[0] == pytest.approx(-6.0, abs=0.01)  # 2 m/s x 3 s straight at the goal


def test_paper_objective_counts_the_cost_against_a_trajectory():
    pmap = make_map(60.0, 0.5, high=(slice(0, 120), slice(60, 120)))
    cfg = DwaConfig(samples=300, objective="paper")
    state = DwaState(30, 30, 0.0, 2.0)
    # Two rollouts identical but for the ground they cross: the costly one scores worse.
    rolls_w, inp_w = _inputs(DwaState(30, 10, 0.0, 2.0), [2.0], [0.0], pmap, (50, 10), cfg=cfg)
    rolls_e, inp_e = _inputs(DwaState(30, 40, 0.0, 2.0), [2.0], [0.0], pmap, (50, 40), cfg=cfg)
    west = score(rolls_w, inp_w, cfg)
    east = score(rolls_e, inp_e, cfg)
    assert east.objective[0] > west.objective[0]
    assert set(west.by_critic) == {"heading", "clearance", "speed", "paper_cost"}
    # C is the literal discounted sum over the steps.
    c = critics.paper_cost(rolls_e, inp_e, cfg)[0]
    assert c == pytest.approx(float(np.exp(-0.2 * 0.1 * np.arange(1, 31)).sum()), rel=1e-5)
    assert plan(state, pmap, (50, 30), cfg).reason is None


def test_decision_records_per_critic_scores_and_who_rejected_everything():
    pmap = make_map(60.0, 0.5)
    d = plan(DwaState(30, 30, 0.0, 1.0), pmap, (50, 30), CFG)
    assert d.reason is None and len(d.best) == CFG.top_k
    top = d.best[0]
    assert top.objective == pytest.approx(sum(top.scores.values()))
    assert [c.objective for c in d.best] == sorted(c.objective for c in d.best)
    # Boxed in by an obstacle ring: nothing admissible, and the clearance critic says so.
    boxed = make_map(60.0, 0.5, obstacles=[(30, 30, 3.0)])
    d = plan(DwaState(30, 30, 0.0, 1.0), boxed, (50, 30), CFG)
    assert d.reason is not None and d.admissible == 0
    assert d.rejected_by == {"clearance": d.samples}
    assert "clearance rejected" in d.reason


def test_vehicle_inside_the_inflated_zone_may_leave_it():
    # 1.5 m from an obstacle with a 2 m inflation: rollouts moving away stay admissible.
    pmap = make_map(60.0, 0.5, obstacles=[(30, 28.0, 0.5)], inflation_m=2.0)
    state = DwaState(30, 30.0, math.pi / 2, 0.5)  # facing east, away from it
    d = plan(state, pmap, (30, 55), CFG)
    assert d.reason is None and d.speed_m_s > 0


@pytest.mark.parametrize("objective", ["progress", "paper"])
@pytest.mark.parametrize("with_field", [False, True])
def test_loop_reference_makes_the_same_choice(objective, with_field):
    pmap = make_map(60.0, 0.5, high=(slice(50, 70), slice(40, 80)), obstacles=[(40, 22, 2.0)])
    cfg = DwaConfig(samples=300, objective=objective)
    state = DwaState(20, 30, math.radians(80), 1.5, 0.1)
    goal = (55.0, 30.0)
    field = cost_to_go(pmap, goal, GlobalConfig()) if with_field else None
    v, w = sample_controls(dynamic_window(state, cfg), cfg.samples)
    rolls = rollout(state, v, w, cfg)
    fast = choose(rolls, score(rolls, gather(state, rolls, pmap, goal, goal, field), cfg), cfg)
    best, g = plan_loop(state, pmap, goal, cfg, v, w, goal, field)
    assert best == fast.chosen_index
    assert g == pytest.approx(fast.best[0].objective, rel=1e-4, abs=1e-4)
