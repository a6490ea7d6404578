"""Issue 21's acceptance: a waypoint mission over a map that stops changing moves on to
every next waypoint, with each planner kind, also when a recovery is active at the
moment a waypoint is reached (against a real ArduCopter, semantic-dwa stayed at
waypoint 0 for 300 s: its recovery followed the field toward the old target, and
nothing replanned on a map with no new keyframes).

The planner is driven as the application drives it: one ``step`` per 0.1 s with the
state carried over, the target switched to the next waypoint the cycle the vehicle is
within the goal tolerance (the mission runner's rule), the vehicle flown by the mock's
dynamics (:func:`sitl_mock.dynamics.step`), one map object all along (no keyframes).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
import pytest

from companion.mapping.planning_map import PlanningMap
from companion.planning.dwa_types import DwaState
from companion.planning.planner import (
    PlannerConfig,
    PlannerInputs,
    PlannerState,
    RecoveryConfig,
    step,
)
from sitl_mock.dynamics import KinematicLimits, MotionCommand, VehicleState
from sitl_mock.dynamics import step as dynamics_step
from tests.companion.planning.helpers import band_map, make_map

ALONE = "semantic-dwa-alone"  # semantic-dwa with RecoveryConfig(global_path=False)
KINDS = ("dwa", "semantic-dwa", ALONE, "hierarchical")


def _config(kind: str) -> PlannerConfig:
    if kind == ALONE:
        return PlannerConfig(
            kind="semantic-dwa", adapt_budget=False, recovery=RecoveryConfig(global_path=False)
        )
    return PlannerConfig(kind=kind, adapt_budget=False)


@dataclass(frozen=True)
class Arrival:
    """A waypoint reached: its index, when (s) and the recovery level the planner flew
    in the cycle that found it reached (0: none)."""

    index: int
    time_s: float
    recovery_level: int


def fly_waypoints(
    pmap: PlanningMap,
    start_ne_m: tuple[float, float],
    waypoints: list[tuple[float, float]],
    cfg: PlannerConfig,
    max_time_s: float,
    held: bool = False,
    altitude_m: float = 20.0,
) -> list[Arrival]:
    """The arrivals of one flight through the waypoints in turn, until the last is
    reached or ``max_time_s`` has passed.

    ``held``: the vehicle stays where it starts, its commands not flown (as under the
    autopilot's brake), until the planner flies a recovery: a stall whose recovery
    is under way when the vehicle, released, reaches the first waypoint."""
    limits = KinematicLimits(
        max_speed_xy_m_s=cfg.dwa.max_speed_m_s + 1.0, yawspeed_max_rad_s=cfg.dwa.max_yawrate_rad_s
    )
    first = waypoints[0]
    truth = VehicleState(
        position_ned_m=np.array([start_ne_m[0], start_ne_m[1], -altitude_m]),
        yaw_rad=math.atan2(first[1] - start_ne_m[1], first[0] - start_ne_m[0]),
        on_ground=False,
    )
    state, arrivals, index, t = PlannerState(), [], 0, 0.0
    period = cfg.dwa.dt_s
    while t < max_time_s and index < len(waypoints):
        v_ne = truth.velocity_ned_m_s[:2]
        forward = float(v_ne[0] * math.cos(truth.yaw_rad) + v_ne[1] * math.sin(truth.yaw_rad))
        n, e = float(truth.position_ned_m[0]), float(truth.position_ned_m[1])
        vehicle = DwaState(n, e, truth.yaw_rad, max(0.0, forward), truth.yawspeed_rad_s)
        out = step(state, PlannerInputs(vehicle, pmap, waypoints[index], t), cfg)
        state = out.state
        held = held and out.recovery_level == 0
        # As the mission runner counts: a waypoint within the tolerance, the goal (the
        # last) where the planner says it has arrived (within half of it).
        last = index == len(waypoints) - 1
        if out.at_goal if last else math.dist((n, e), waypoints[index]) < cfg.goal_tolerance_m:
            arrivals.append(Arrival(index, t, out.recovery_level))
            index += 1  # the runner moves on; the planner sees it next cycle
        d = out.decision
        climb = 0.8 * (truth.position_ned_m[2] + altitude_m)
        forward_ne = d.speed_m_s * np.array([math.cos(truth.yaw_rad), math.sin(truth.yaw_rad)])
        cmd = MotionCommand(np.array([*forward_ne, climb]), d.yawrate_rad_s)
        for _ in range(0 if held else 10):
            truth = dynamics_step(truth, cmd, period / 10, limits)
        t += period
    return arrivals


def _legs_s(start: tuple[float, float], waypoints: list[tuple[float, float]]) -> float:
    """Time enough for the mission: four times the straight legs at 1 m/s, plus 30 s."""
    pts = [start, *waypoints]
    return 4.0 * sum(math.dist(a, b) for a, b in itertools.pairwise(pts)) + 30.0


@pytest.mark.parametrize("kind", KINDS)
def test_every_waypoint_is_reached_in_turn(kind: str) -> None:
    # A square over cheap ground: the targets switch, the map never changes.
    pmap = make_map(100.0, 0.5)
    start = (10.0, 10.0)
    square = [(40.0, 10.0), (40.0, 40.0), (10.0, 40.0), (10.0, 15.0)]
    arrivals = fly_waypoints(pmap, start, square, _config(kind), _legs_s(start, square))
    assert [a.index for a in arrivals] == [0, 1, 2, 3], arrivals


@pytest.mark.parametrize("kind", KINDS)
def test_a_waypoint_reached_during_a_recovery_is_left_for_the_next(kind: str) -> None:
    # Held 3 m short of waypoint 0 until the stall starts a recovery, then released:
    # waypoint 0 is reached with the recovery under way (checked), and the planner
    # must leave it for the next ones rather than follow the recovery to the old one.
    pmap = make_map(100.0, 0.5)
    start = (10.0, 10.0)
    waypoints = [(13.0, 10.0), (40.0, 10.0), (40.0, 40.0)]
    time_s = _legs_s(start, waypoints) + 10.0  # the stall first
    arrivals = fly_waypoints(pmap, start, waypoints, _config(kind), time_s, held=True)
    assert arrivals and arrivals[0].index == 0 and arrivals[0].recovery_level >= 1, arrivals
    assert [a.index for a in arrivals] == [0, 1, 2], arrivals


@pytest.mark.parametrize("kind", ["semantic-dwa", ALONE])
def test_a_waypoint_in_a_lake_is_reached_recovering_and_left(kind: str) -> None:
    # Waypoint 0 in the middle of a 30 x 30 m lake of cost 1: the semantic planners
    # dawdle at its shore and commit to it in a recovery, which cannot end on costly
    # ground, so the recovery is active when waypoint 0 is reached (checked).
    lake = band_map((60.0, 90.0), band_east_m=(35.0, 65.0))
    start = (10.0, 50.0)
    waypoints = [(75.0, 50.0), (75.0, 90.0), (20.0, 90.0)]
    arrivals = fly_waypoints(lake, start, waypoints, _config(kind), _legs_s(start, waypoints))
    assert arrivals and arrivals[0].index == 0 and arrivals[0].recovery_level >= 1, arrivals
    assert [a.index for a in arrivals] == [0, 1, 2], arrivals
