"""When the global field is searched again (issue 21 point 5): a new target, a change in
the corridor ahead, and at least every period on a map that changed at all.

The geometry is worked by hand: a straight path north along east 50 m from the
vehicle at north 10 m; the corridor is the path's next 40 m (north 10-50) widened by
5 m on each side (and round its two ends), on a 0.5 m grid: a cell is in when its
centre is within 5 m of that polyline.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from companion.core.grid import GridSpec
from companion.mapping.planning_map import PlanningMap
from companion.planning.dwa_types import DwaState
from companion.planning.global_planner import GlobalConfig, GlobalPath
from companion.planning.planner import PlannerConfig, PlannerInputs, PlannerState, step
from companion.planning.recovery import BackOff, RecoveryState
from companion.planning.replan import corridor_changed, maps_differ, replan_reason
from tests.companion.planning.helpers import make_map

HERE = (10.0, 50.0)
PATH = GlobalPath(np.array([[10.0, 50.0], [90.0, 50.0]]), 80.0, True)
CFG = GlobalConfig()


def _changed(pmap: PlanningMap, north_m: float, east_m: float, by: float = 0.5) -> PlanningMap:
    """``pmap`` with the cost of the one cell at (north, east) metres raised by ``by``."""
    cost = np.array(pmap.cost)
    i, j, inside = pmap.grid.cells(north_m, east_m)
    assert inside
    cost[int(i), int(j)] += by
    return replace(pmap, cost=cost)


@pytest.mark.parametrize(
    ("north_m", "east_m", "inside"),
    [
        (30.0, 53.0, True),  # 20 m ahead, 3 m beside the path
        (30.0, 54.6, True),  # its cell's centre (east 54.75) 4.75 m beside: just in
        (30.0, 55.1, False),  # its cell's centre 5.25 m beside: just out
        (30.0, 58.0, False),  # 8 m beside
        (48.0, 50.0, True),  # 38 m ahead, on the path
        (60.0, 50.0, False),  # 50 m ahead: past the corridor and its round end
        (2.0, 50.0, False),  # 8 m behind the vehicle
        (12.0, 46.0, True),  # beside the vehicle, 4 m off
    ],
)
def test_a_change_counts_inside_the_corridor_ahead_only(north_m, east_m, inside):
    a = make_map(100.0, 0.5)
    assert corridor_changed(a, _changed(a, north_m, east_m), PATH, HERE, CFG) is inside


def test_what_counts_as_a_change_in_the_corridor():
    a = make_map(100.0, 0.5)
    assert not corridor_changed(a, a, PATH, HERE, CFG)  # the same map
    # A cost moved by less than the tolerance (0.05) is no change; an obstacle is.
    assert not corridor_changed(a, _changed(a, 30.0, 50.0, by=0.04), PATH, HERE, CFG)
    blocked = np.array(a.obstacles)
    blocked[60, 100] = True  # north 30.25, east 50.25: on the path
    assert corridor_changed(a, replace(a, obstacles=blocked), PATH, HERE, CFG)
    # Another grid (a rolling window moved): every cell is another one.
    moved = replace(a, grid=GridSpec(10.0, 0.0, 0.5, a.grid.rows, a.grid.cols))
    assert corridor_changed(a, moved, PATH, HERE, CFG)


def test_the_period_replans_a_map_that_changed_anywhere_and_never_the_same_map():
    a = make_map(100.0, 0.5)
    far = _changed(a, 90.0, 5.0)  # outside the corridor
    assert maps_differ(a, far) and not maps_differ(a, a)
    assert not maps_differ(a, replace(a, cost=np.array(a.cost)))  # equal copies
    period = CFG.replan_period_s
    assert period == 2.0
    assert replan_reason(a, 0.0, PATH, far, HERE, period - 0.1, CFG) is None
    assert replan_reason(a, 0.0, PATH, far, HERE, period, CFG) == "period"
    assert replan_reason(a, 0.0, PATH, a, HERE, 100.0, CFG) is None
    near = _changed(a, 30.0, 50.0)
    assert replan_reason(a, 0.0, PATH, near, HERE, 0.1, CFG) == "corridor"


def _cycle(state, pmap, goal, now, cfg):
    """One cycle of a vehicle hovering at HERE, facing north."""
    return step(state, PlannerInputs(DwaState(*HERE, 0.0, 0.0), pmap, goal, now), cfg)


def test_the_planner_replans_on_a_new_target_and_its_field_leads_there():
    a = make_map(100.0, 0.5)
    cfg = PlannerConfig(kind="hierarchical", adapt_budget=False)
    first = _cycle(PlannerState(), a, (90.0, 50.0), 0.0, cfg)
    assert first.replanned and first.replan_reason == "no-field"
    same = _cycle(first.state, a, (90.0, 50.0), 10.0, cfg)
    assert not same.replanned  # the same map, long after: no search
    nudged = _cycle(same.state, a, (90.3, 50.0), 10.1, cfg)  # 0.3 m: within retarget_m
    assert not nudged.replanned
    new = _cycle(nudged.state, a, (10.0, 90.0), 10.2, cfg)
    assert new.replanned and new.replan_reason == "target"
    assert new.state.field is not None and new.state.field.goal_ne_m == (10.0, 90.0)
    # The path leaves east, toward the new goal (the old one was north).
    assert new.target_ne_m[1] > 50.0 + 5.0 and abs(new.target_ne_m[0] - 10.0) < 1.0


def test_the_planner_replans_on_a_change_ahead_at_once_and_elsewhere_after_the_period():
    a = make_map(100.0, 0.5)
    cfg = PlannerConfig(kind="hierarchical", adapt_budget=False)
    state = _cycle(PlannerState(), a, (90.0, 50.0), 0.0, cfg).state
    far = _changed(a, 90.0, 5.0)
    # Each cycle from the state planned at 0 s, on a map changed outside the corridor.
    early = [_cycle(state, far, (90.0, 50.0), 0.1 * k, cfg) for k in range(1, 20)]
    assert not any(o.replanned for o in early)
    late = _cycle(state, far, (90.0, 50.0), 2.0, cfg)
    assert late.replanned and late.replan_reason == "period"
    near = _cycle(state, _changed(a, 30.0, 50.0), (90.0, 50.0), 0.1, cfg)
    assert near.replanned and near.replan_reason == "corridor"


def test_a_new_target_ends_the_recovery_aimed_at_the_old_one():
    # dwa at level 3, backing off toward a point behind, with a field toward the old
    # goal in the north: the new goal, east, is flown at level 0, straight to it (dwa
    # follows no field outside a recovery), and the stall clock starts afresh.
    a = make_map(100.0, 0.5)
    cfg = PlannerConfig(kind="dwa", adapt_budget=False)
    level_1 = PlannerState(recovery=RecoveryState(level=1, best_togo_s=-10.0))
    held = _cycle(level_1, a, (90.0, 50.0), 0.0, cfg)
    assert held.recovery_level == 1 and held.state.field is not None
    backing = replace(
        held.state,
        recovery=replace(held.state.recovery, level=3, back_off=BackOff((5.0, 50.0), 0.0)),
    )
    out = _cycle(backing, a, (10.0, 90.0), 0.1, cfg)
    assert out.recovery_level == 0 and out.recovery == "" and not out.stuck
    assert out.target_ne_m == (10.0, 90.0)
    assert out.state.field is None and out.state.goal_ne_m == (10.0, 90.0)
    assert out.state.recovery.back_off is None and out.state.recovery.best_togo_s == 0.1
    assert out.state.recovery.recoveries == held.state.recovery.recoveries  # counts stay


def test_progress_along_a_field_replanned_every_cycle_is_no_stall():
    # Two maps that differ in a strip 3 m east of the path (cost 0.1 or 0.3): every
    # cycle replans. A vehicle moved north along the path at 3 m/s for 10 s (more than
    # twice stuck_after_s) makes progress on every field and must never be found stuck
    # (each replan re-prices where its best was reached, rather than forgetting it).
    a = make_map(100.0, 0.5)
    b = make_map(100.0, 0.5, high=(slice(0, 200), slice(106, 108)), high_cost=0.3)
    cfg = PlannerConfig(kind="hierarchical", adapt_budget=False)
    state, outs = PlannerState(), []
    for k in range(100):
        vehicle = DwaState(10.0 + 0.3 * k, 50.0, 0.0, 3.0)
        out = step(state, PlannerInputs(vehicle, (a, b)[k % 2], (90.0, 50.0), 0.1 * k), cfg)
        state = out.state
        outs.append(out)
    assert all(o.replan_reason == "corridor" for o in outs[1:])
    assert max(o.recovery_level for o in outs) == 0
    # The same vehicle held still on those maps stalls (the clock still runs).
    held = PlannerState()
    for k in range(60):
        vehicle = DwaState(10.0, 50.0, 0.0, 0.0)
        held = step(held, PlannerInputs(vehicle, (a, b)[k % 2], (90.0, 50.0), 0.1 * k), cfg).state
    assert held.recovery.level >= 1
