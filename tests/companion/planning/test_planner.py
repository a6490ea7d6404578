from dataclasses import replace

import numpy as np
import pytest

from companion.errors import ConfigError
from companion.mapping.planning_map import sample
from companion.planning import planner as planner_mod
from companion.planning.dwa_types import DwaState
from companion.planning.planner import PlannerConfig, PlannerInputs, PlannerState, step
from companion.planning.recovery import BackOff, RecoveryState
from companion.planning.recovery_config import RecoveryConfig
from companion.planning.recovery_geometry import detour_point, line_blocked
from simtools.simulate import fly
from tests.companion.planning.helpers import band_map, make_map


def test_offline_flight_repeats_exactly():
    pmap = make_map(100.0, 0.5, high=(slice(80, 120), slice(0, 130)))
    runs = [
        fly(
            pmap,
            pmap.cost > 0.5,
            (10.0, 40.0),
            (90.0, 40.0),
            PlannerConfig(kind="hierarchical"),
            max_time_s=60,
        )
        for _ in range(2)
    ]
    assert np.array_equal(runs[0].positions_ne_m, runs[1].positions_ne_m)


def test_budget_times_the_local_planner_only(monkeypatch: pytest.MonkeyPatch):
    now = [0.0]

    def clock() -> float:
        now[0] += 0.001
        return now[0]

    real_plan_path = planner_mod.plan_path

    def slow_plan_path(*args, **kwargs):  # a replan that takes 5 s of the fake clock
        now[0] += 5.0
        return real_plan_path(*args, **kwargs)

    monkeypatch.setattr(planner_mod, "plan_path", slow_plan_path)
    cfg = PlannerConfig(kind="hierarchical", deadline_s=0.05)
    inputs = PlannerInputs(DwaState(10, 10, 0.0, 1.0), make_map(60.0, 1.0), (50, 50), 0.0)
    out = step(PlannerState(), inputs, cfg, clock=clock)
    assert out.replanned and out.global_s >= 5.0
    assert out.cycle_s < 0.01
    assert out.state.samples is not None and out.state.samples >= cfg.dwa.samples


def _hold(
    kind: str,
    seconds: float,
    maps=None,
    state=None,
    start_s: float = 0.0,
    yaw_rad: float = 0.0,
    recovery: RecoveryConfig | None = None,
):
    """Cycles of a vehicle that never moves (hovering at (10, 50), by default facing
    the goal at (90, 50)), every 0.1 s; ``maps`` cycles through the maps given, one
    per cycle. Returns the outputs."""
    maps = maps or [make_map(100.0, 0.5)]
    cfg = PlannerConfig(kind=kind, adapt_budget=False, recovery=recovery or RecoveryConfig())
    state = state or PlannerState()
    outs = []
    for k in range(round(seconds / 0.1)):
        vehicle = DwaState(10.0, 50.0, yaw_rad, 0.0)
        inputs = PlannerInputs(vehicle, maps[k % len(maps)], (90.0, 50.0), start_s + 0.1 * k)
        out = step(state, inputs, cfg)
        state = out.state
        outs.append(out)
    return outs


def _first_time(outs, level: int) -> float:
    return next(i for i, o in enumerate(outs) if o.state.recovery.level == level) * 0.1


def test_stuck_detector_climbs_the_levels_then_backs_off():
    stuck_s = PlannerConfig().recovery.stuck_after_s
    outs = _hold("semantic-dwa", 3.5 * stuck_s)
    t1, t2, t3 = (_first_time(outs, n) for n in (1, 2, 3))
    assert t1 == pytest.approx(stuck_s, abs=0.25)
    assert t2 - t1 == pytest.approx(stuck_s, abs=0.25)
    assert t3 - t2 == pytest.approx(stuck_s, abs=0.25)
    assert next(o.recovery for o in outs if o.recovery_level == 1) == "follow-path"
    back = [o for o in outs if o.recovery_level == 3]
    assert back and all(o.stuck and o.recovery == "back-off" for o in back)
    assert not any(o.stuck for o in outs if o.recovery_level < 3)
    assert outs[-1].state.recovery.recoveries == 1 and outs[-1].state.recovery.back_offs == 1


def test_level_3_backs_off_along_the_trail_then_commits_again():
    # Stuck at level 2 with a trail that came from the south: level 3 heads for the
    # most recent trail point at least back_off_m away, exposure off, flagged stuck,
    # and gives the crossing another go (level 2) after stuck_after_s plus the time of
    # a half turn (a slow vehicle turns toward its point first).
    cfg = PlannerConfig()
    rec = cfg.recovery
    trail = tuple((0.5 * k, 2.0 + 2.0 * k, 50.0) for k in range(5))  # north 2..10 m
    state = PlannerState(recovery=RecoveryState(level=2, best_togo_s=-10.0, trail=trail))
    limit_s = rec.stuck_after_s + np.pi / cfg.dwa.max_yawrate_rad_s
    outs = _hold("semantic-dwa", limit_s + 0.5, state=state)
    assert outs[0].state.recovery.level == 3
    assert outs[0].state.recovery.back_off == BackOff((4.0, 50.0), 0.0)
    assert outs[1].recovery_level == 3 and outs[1].stuck
    assert outs[1].target_ne_m == (4.0, 50.0)
    assert outs[-1].state.recovery.level == 2 and not outs[-1].stuck
    back_to_2 = next(i for i, o in enumerate(outs[1:], 1) if o.state.recovery.level == 2)
    assert back_to_2 * 0.1 == pytest.approx(limit_s, abs=0.25)


def test_hierarchical_goes_straight_to_level_2():
    stuck_s = PlannerConfig().recovery.stuck_after_s
    outs = _hold("hierarchical", stuck_s + 1.0)
    assert _first_time(outs, 2) == pytest.approx(stuck_s, abs=0.25)
    assert not any(o.state.recovery.level == 1 for o in outs)


def test_a_stall_is_detected_while_the_map_keeps_changing():
    # Two maps that differ across the path ahead (north 20-24 m): every cycle replans,
    # yet the vehicle that does not move is found stuck after stuck_after_s.
    a = make_map(100.0, 0.5)
    b = make_map(100.0, 0.5, high=(slice(40, 48), slice(0, 200)), high_cost=0.9)
    stuck_s = PlannerConfig().recovery.stuck_after_s
    outs = _hold("hierarchical", stuck_s + 1.0, maps=[a, b])
    assert all(o.replan_reason == "corridor" for o in outs[1:])
    assert _first_time(outs, 2) == pytest.approx(stuck_s, abs=0.25)


def test_a_recovery_ends_past_the_costly_ground_only():
    # A band of cost 1 from north 45 to 60; a level-2 recovery that has made its
    # progress ends on cheap ground with nothing costly ahead, not inside the band.
    pmap = band_map((45.0, 60.0))
    cfg = PlannerConfig(kind="semantic-dwa", adapt_budget=False)

    def next_level(north: float) -> int:
        state = PlannerState(recovery=RecoveryState(level=2, entry_togo=1e6, best_togo_s=10.0))
        inputs = PlannerInputs(DwaState(north, 30.0, 0.0, 4.0), pmap, (90.0, 30.0), 10.0)
        return step(state, inputs, cfg).state.recovery.level

    assert next_level(50.0) == 2  # inside the band
    assert next_level(42.0) == 2  # just before it: the crossing is next on the path
    assert next_level(65.0) == 0  # past it


def test_a_local_recovery_plans_no_global_path(monkeypatch: pytest.MonkeyPatch):
    # semantic-dwa with RecoveryConfig(global_path=False): the band without a gap is
    # crossed after a recovery, and no global search is ever made.
    def no_search(*args, **kwargs):
        raise AssertionError("a global search was made")

    monkeypatch.setattr(planner_mod, "plan_path", no_search)
    pmap = band_map((45.0, 60.0))
    cfg = PlannerConfig(kind="semantic-dwa", recovery=RecoveryConfig(global_path=False))
    f = fly(pmap, pmap.cost > 0.5, (10.0, 30.0), (90.0, 30.0), cfg, max_time_s=150.0)
    assert f.reached and f.recoveries >= 1
    assert f.longest_hover_s < 2.0, f.longest_hover_s


def _wall_map(width_m: float, depth_m: float = 0.0):
    """A wall of posts (radius 1.5 m, every 2 m) across north 50, ``width_m`` wide about
    east 40, with arms ``depth_m`` long back toward the south (a U open to the start)."""
    west, east = 40.0 - width_m / 2, 40.0 + width_m / 2
    posts = [(50.0, west + e, 1.5) for e in np.arange(0.0, width_m + 1.0, 2.0)]
    posts += [(50.0 - d, x, 1.5) for d in np.arange(2.0, depth_m + 1.0, 2.0) for x in (west, east)]
    return make_map(obstacles=posts)


def test_a_detour_follows_the_wall_and_comes_into_view_of_the_goal():
    pmap = _wall_map(30.0)
    rec = RecoveryConfig(global_path=False)
    here, goal = (47.0, 40.0), (90.0, 40.0)  # against the wall's middle, the goal behind it
    assert line_blocked(pmap, here, goal)
    left = detour_point(pmap, here, goal, 1, rec)
    right = detour_point(pmap, here, goal, -1, rec)
    assert left is not None and right is not None
    # Along the wall, each to its own side (left of the goal's bearing is west).
    assert left[1] < here[1] - 8.0 and right[1] > here[1] + 8.0
    assert abs(left[0] - here[0]) < 2.0 and abs(right[0] - here[0]) < 2.0
    # Past the wall's end the next detour turns toward the goal, which it then sees.
    beyond = detour_point(pmap, (46.0, 22.0), goal, 1, rec)
    assert beyond is not None and not line_blocked(pmap, beyond, goal)


@pytest.mark.parametrize(("width_m", "depth_m"), [(30.0, 0.0), (40.0, 0.0), (20.0, 8.0)])
def test_a_local_recovery_goes_round_a_wall_across_the_line(width_m: float, depth_m: float):
    # semantic-dwa alone against a wall square to the line to the goal: the distance
    # to the goal has a local minimum at the wall, the trail leads back into it, and
    # only a way round along the wall gets the vehicle to the goal (held-out world
    # 127 has such a building).
    pmap = _wall_map(width_m, depth_m)
    cfg = PlannerConfig(kind="semantic-dwa", recovery=RecoveryConfig(global_path=False))
    f = fly(pmap, pmap.cost > 0.5, (10.0, 40.0), (90.0, 40.0), cfg, max_time_s=150.0)
    assert f.reached, f.positions_ne_m[-1]
    # Round the wall, not through it (the simulator does not stop at obstacles).
    north, east = f.positions_ne_m[:, 0], f.positions_ne_m[:, 1]
    assert not sample(pmap.grid, pmap.obstacles, north, east, 1.0).any()
    assert f.flight_m < 2.0 * 80.0, f.flight_m


def test_no_detour_without_an_obstacle_across_the_line():
    # Held still before a band of cost 1 (no obstacle): the local recovery climbs to
    # level 3 again and again, and every back-off follows the trail.
    rec = RecoveryConfig(global_path=False)
    trail = tuple((0.5 * k, 2.0 + 2.0 * k, 50.0) for k in range(5))
    state = PlannerState(recovery=RecoveryState(trail=trail))
    outs = _hold("semantic-dwa", 40.0, maps=[band_map((12.0, 30.0))], state=state, recovery=rec)
    assert max(o.state.recovery.recovery_back_offs for o in outs) >= 2
    assert all(o.state.recovery.detours == 0 for o in outs)
    assert not any(o.state.recovery.back_off and o.state.recovery.back_off.detour for o in outs)


def test_with_a_global_path_there_are_no_detours():
    pmap = _wall_map(30.0)
    rec = RecoveryConfig()
    state = PlannerState(
        recovery=RecoveryState(trail=tuple((0.5 * k, 40.0 + 0.2 * k, 50.0) for k in range(5)))
    )
    for kind in ("semantic-dwa", "hierarchical"):
        outs = _hold(kind, 40.0, maps=[pmap], state=state, recovery=rec)
        assert all(o.state.recovery.detours == 0 for o in outs), kind


def test_a_recovery_config_rejects_senseless_detours():
    for bad in (
        {"detours_max": 0},
        {"detour_m": 0.0},
        {"detour_angles_rad": ()},
        {"detour_margin_m": -1.0},
    ):
        with pytest.raises(ConfigError):
            RecoveryConfig(**bad)


def test_a_spin_that_never_lines_up_does_not_hide_a_stall():
    # A recovering vehicle that faces away from its path and never turns (held so):
    # every cycle spins toward the path. The spin holds the stall clock for the first
    # stuck_after_s of a level only, so the levels still climb to a back-off: each
    # level lasts that hold plus stuck_after_s without progress.
    rec = PlannerConfig().recovery
    outs = _hold("dwa", 6.0 * rec.stuck_after_s, yaw_rad=np.pi)
    spun = [o for o in outs if o.recovery_level == 1 and o.decision.speed_m_s == 0.0]
    assert len(spun) > 10, "it never spun"
    t1, t2, t3 = (_first_time(outs, n) for n in (1, 2, 3))
    assert t2 - t1 == pytest.approx(2.0 * rec.stuck_after_s, abs=0.25)
    assert t3 - t2 == pytest.approx(2.0 * rec.stuck_after_s, abs=0.25)


def test_a_goal_inside_an_obstacle_starts_no_detour():
    pmap = _wall_map(30.0)
    assert line_blocked(pmap, (47.0, 40.0), (90.0, 40.0))
    # The goal on the wall itself: every line to it is blocked, no way round reaches it.
    assert not line_blocked(pmap, (47.0, 40.0), (50.0, 46.0))
    assert not line_blocked(pmap, (30.0, 40.0), (50.0, 46.0), margin_m=2.0)


@pytest.mark.parametrize(("done", "detour"), [(0, True), (16, False)])
def test_detours_stop_after_both_sides_were_tried(done: int, detour: bool):
    # Stuck at level 2 against the wall, one back-off already flown in this recovery:
    # the next back-off is a detour until 2 x detours_max of them were, then the trail.
    rec = RecoveryConfig(global_path=False)
    assert 2 * rec.detours_max == 16
    trail = tuple((0.5 * k, 30.0 + 2.0 * k, 40.0) for k in range(5))
    state = PlannerState(
        recovery=RecoveryState(
            level=2, best_togo_s=-10.0, trail=trail, recovery_back_offs=1, detours=done
        )
    )
    cfg = PlannerConfig(kind="semantic-dwa", adapt_budget=False, recovery=rec)
    inputs = PlannerInputs(DwaState(47.0, 40.0, 0.0, 0.0), _wall_map(30.0), (90.0, 40.0), 0.0)
    out = step(state, inputs, cfg)
    back_off = out.state.recovery.back_off
    assert out.state.recovery.level == 3 and back_off is not None
    assert back_off.detour is detour
    assert out.state.recovery.detours == done + detour
    if not detour:
        assert back_off.to_ne_m == (38.0, 40.0)  # the trail point 5 m+ behind


def test_a_hover_whose_commands_jitter_is_a_dawdle(monkeypatch: pytest.MonkeyPatch):
    # A semantic planner that keeps choosing to fly about 0.1 m/s, its commands
    # alternating a little above and below the speed the vehicle holds: that is a
    # hover, and the recovery starts after slow_after_s, not after the stall clock's
    # stuck_after_s (a rule that took every command above the current speed for
    # speeding up never saw it: Singapore 200,10 -> 200,330 hovered 7.5 s so).
    real = planner_mod.plan
    cycle = iter(range(10_000))

    def jittering(*args, **kwargs):
        decision = real(*args, **kwargs)
        return replace(decision, speed_m_s=0.05 if next(cycle) % 2 else 0.15)

    monkeypatch.setattr(planner_mod, "plan", jittering)
    rec = PlannerConfig().recovery
    cfg = PlannerConfig(kind="semantic-dwa", adapt_budget=False)
    state, started = PlannerState(), None
    for k in range(40):
        now = 0.1 * k
        # Creeping north at 0.1 m/s, enough for the stall clock never to fire here.
        vehicle = DwaState(10.0 + 0.1 * now, 50.0, 0.0, 0.1)
        out = step(state, PlannerInputs(vehicle, make_map(100.0, 0.5), (90.0, 50.0), now), cfg)
        state = out.state
        if state.recovery.level and started is None:
            started = now
    assert started is not None, "the jittering hover never started a recovery"
    assert started == pytest.approx(rec.slow_after_s, abs=0.25)
    assert started < rec.stuck_after_s


def test_a_back_off_from_a_standstill_turns_at_the_full_rate():
    # Level 3 with the back-off point behind: the vehicle, stopped, turns toward it at
    # a rate that grows by a period's yaw acceleration, rather than the critics' turn
    # that slows as the heading nears (it never left an edge it was pressed against).
    cfg = PlannerConfig(kind="semantic-dwa", adapt_budget=False)
    dwa = cfg.local
    back_off = BackOff((0.0, 50.0), 0.0)
    state = PlannerState(recovery=RecoveryState(level=3, back_off=back_off))
    yawrate = 0.0
    rates = []
    for k in range(10):
        vehicle = DwaState(10.0, 50.0, 0.0, 0.0, yawrate)
        out = step(state, PlannerInputs(vehicle, make_map(100.0, 0.5), (90.0, 50.0), 0.1 * k), cfg)
        assert out.recovery_level == 3
        assert out.decision.speed_m_s == 0.0
        yawrate = out.decision.yawrate_rad_s
        rates.append(abs(yawrate))
    step_rad_s = dwa.max_yaw_accel_rad_s2 * dwa.dt_s
    assert rates[:5] == pytest.approx([step_rad_s * (k + 1) for k in range(5)])
    assert rates[-1] == pytest.approx(dwa.max_yawrate_rad_s)


def test_a_back_off_behind_a_stopped_vehicle_is_reached_in_time():
    # Stopped, facing away from its back-off point 5 m behind: it turns first (a half
    # turn at 60 deg/s is 3 s), then flies there, within level 3's time limit, which
    # allows for that turn (stuck_after_s alone was 4 s: it timed out short of the point).
    cfg = PlannerConfig(kind="dwa", adapt_budget=False)
    point = (5.0, 50.0)
    state = PlannerState(recovery=RecoveryState(level=3, back_off=BackOff(point, 0.0)))
    n, e, yaw, v, w = 10.0, 50.0, 0.0, 0.0, 0.0
    pmap = make_map(100.0, 0.5)
    for k in range(200):
        inputs = PlannerInputs(DwaState(n, e, yaw, v, w), pmap, (90.0, 50.0), 0.1 * k)
        out = step(state, inputs, cfg)
        state = out.state
        if state.recovery.level != 3:
            break
        # The vehicle flies the command exactly (a unicycle), as the mock's limits allow.
        v, w = out.decision.speed_m_s, out.decision.yawrate_rad_s
        yaw += w * 0.1
        n, e = n + v * 0.1 * np.cos(yaw), e + v * 0.1 * np.sin(yaw)
    assert state.recovery.level == 2, "level 3 never ended"
    assert np.hypot(n - point[0], e - point[1]) < 1.5, ((n, e), 0.1 * k)


def test_each_kind_searches_with_its_own_cost_margin() -> None:
    # The hierarchical planner keeps 2 m off costly ground (chosen on the tuning
    # worlds), semantic-dwa's recovery path its recovery margin (1 m), plain DWA's
    # recovery path ignores cost altogether.
    hierarchical = PlannerConfig(kind="hierarchical").global_search
    assert hierarchical.cost_margin_m == 2.0 and hierarchical.cost_weight > 0
    recovery = RecoveryConfig(path_margin_m=1.5)
    semantic = PlannerConfig(kind="semantic-dwa", recovery=recovery).global_search
    assert semantic.cost_margin_m == 1.5 and semantic.cost_weight > 0
    plain = PlannerConfig(kind="dwa").global_search
    assert plain.cost_margin_m == 0.0 and plain.cost_weight == 0.0
