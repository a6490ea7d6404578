"""Closed-loop offline flight: the planner against a known site map and the mock's dynamics.

No camera and no sockets: the planner reads the site's true cost map; the app's
own step (:func:`companion.runtime.steps.fly_cycle`: the pose as the planner's
state, the planner, the inadmissible -> zero rule, the altitude hold) drives
:func:`sitl_mock.dynamics.step`, and the flight is scored by the world's own
definition of unreliable ground.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

from companion.core.camera_model import Pose
from companion.core.grid import GridSpec
from companion.mapping.planning_map import PlanningMap
from companion.planning.planner import PlannerConfig, PlannerState
from companion.runtime.config import AppConfig
from companion.runtime.steps import Motion, fly_cycle
from companion.runtime.timebase import PoseEstimate
from mission.model import MISSION_ALTITUDE_M
from sitl_mock.dynamics import KinematicLimits, MotionCommand, VehicleState
from sitl_mock.dynamics import step as dynamics_step

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Flight:
    """A flown trajectory. ``unreliable`` is per step (over unreliable ground).

    ``flight_m``/``unreliable_m``: metres flown, in all and over unreliable ground.
    ``stops``: cycles with no admissible rollout. ``recoveries``: recoveries
    started by the stuck detector; ``recovery_s`` seconds flown in one.
    ``longest_hover_s``: the longest stretch below ``HOVER_M_S``, seconds.
    ``altitude_m``: the altitude above home per step, metres.
    """

    times_s: Array
    positions_ne_m: Array
    yaw_rad: Array
    speed_m_s: Array
    unreliable: npt.NDArray[np.bool_]
    reached: bool
    flight_m: float
    unreliable_m: float
    cycle_s_median: float
    stops: int
    recoveries: int = 0
    recovery_s: float = 0.0
    longest_hover_s: float = 0.0
    altitude_m: Array = field(default_factory=lambda: np.zeros(0))

    @property
    def duration_s(self) -> float:
        return float(self.times_s[-1])


HOVER_M_S = 0.5
"""Below this ground speed, m/s, the vehicle counts as hovering."""


def longest_run_s(flags: npt.NDArray[np.bool_], period_s: float) -> float:
    """Longest run of consecutive True flags, in seconds of ``period_s`` each."""
    if not flags.any():
        return 0.0
    padded = np.concatenate([[0], flags.astype(np.int8), [0]])
    edges = np.flatnonzero(np.diff(padded))
    return float((edges[1::2] - edges[::2]).max() * period_s)


def path_lengths(positions_ne_m: Array, unreliable: npt.NDArray[np.bool_]) -> tuple[float, float]:
    """Total length and length over unreliable ground (by each segment's end point), metres."""
    seg = np.hypot(*np.diff(positions_ne_m, axis=0).T)
    return float(seg.sum()), float(seg[unreliable[1:]].sum())


def over_unreliable(
    grid: GridSpec, unreliable_grid: npt.NDArray[np.bool_], positions_ne_m: Array
) -> npt.NDArray[np.bool_]:
    """Per position (metres): whether its cell of ``unreliable_grid`` (grid order, row 0
    south) is unreliable; positions off the grid count as reliable."""
    i, j, inside = grid.cells(positions_ne_m[:, 0], positions_ne_m[:, 1])
    bad = np.zeros(len(positions_ne_m), bool)
    bad[inside] = unreliable_grid[i[inside], j[inside]]
    return bad


def estimated_pose(
    truth: VehicleState, est_ne_m: tuple[float, float], time_s: float
) -> PoseEstimate:
    """What the app would read of the vehicle: the estimated horizontal position
    (metres, map frame), the true altitude, heading, velocity and yaw rate (the mock's
    drift moves the horizontal estimate only)."""
    p, v = truth.position_ned_m, truth.velocity_ned_m_s
    pose = Pose(est_ne_m[0], est_ne_m[1], float(p[2]), 0.0, 0.0, truth.yaw_rad)
    return PoseEstimate(time_s, pose, float(v[0]), float(v[1]), float(v[2]), truth.yawspeed_rad_s)


def motion_command(yaw_rad: float, motion: Motion, down_m_s: float) -> MotionCommand:
    """A body-frame command (forward along the true heading ``yaw_rad``, the yaw rate,
    the down speed) as the mock's NED velocity command: what the app's setpoint does."""
    speed = motion.forward_m_s
    return MotionCommand(
        np.array([speed * math.cos(yaw_rad), speed * math.sin(yaw_rad), down_m_s]),
        motion.yawspeed_rad_s,
    )


def fly(
    pmap: PlanningMap,
    unreliable_grid: npt.NDArray[np.bool_],
    start_ne_m: tuple[float, float],
    goal_ne_m: tuple[float, float],
    cfg: PlannerConfig,
    altitude_m: float = MISSION_ALTITUDE_M,
    max_time_s: float = 300.0,
    physics_hz: float = 100.0,
    start_altitude_m: float | None = None,
    app: AppConfig | None = None,
) -> Flight:
    """Fly from start to goal at ``altitude_m`` (held by the app's altitude hold, with
    ``app``'s gain and climb cap; None: the app's defaults; the flight starts at
    ``start_altitude_m``, None: at ``altitude_m``); stop at the goal or at
    ``max_time_s``.

    The compute-budget controller is switched off (the configured sample count is
    used every cycle) so that a flight repeats exactly, whatever the machine's load.
    """
    cfg = replace(cfg, adapt_budget=False)
    app = app or AppConfig()
    limits = KinematicLimits(
        max_speed_xy_m_s=cfg.dwa.max_speed_m_s + 1.0, yawspeed_max_rad_s=cfg.dwa.max_yawrate_rad_s
    )
    yaw0 = math.atan2(goal_ne_m[1] - start_ne_m[1], goal_ne_m[0] - start_ne_m[0])
    start_up_m = altitude_m if start_altitude_m is None else start_altitude_m
    truth = VehicleState(
        position_ned_m=np.array([start_ne_m[0], start_ne_m[1], -start_up_m]),
        yaw_rad=yaw0,
        on_ground=False,
    )
    pstate = PlannerState()
    period = cfg.dwa.dt_s
    substeps = max(1, round(period * physics_hz))
    t = 0.0
    times, pos, yaws, speeds, cycles = [0.0], [start_ne_m], [yaw0], [0.0], []
    altitudes = [-float(truth.position_ned_m[2])]
    reached, stops, recovery_cycles = False, 0, 0
    while t < max_time_s:
        here = (float(truth.position_ned_m[0]), float(truth.position_ned_m[1]))
        cycle = fly_cycle(
            pstate, estimated_pose(truth, here, t), pmap, goal_ne_m, cfg, altitude_m, app
        )
        out = cycle.output
        pstate = out.state
        cycles.append(out.cycle_s)
        if out.at_goal:
            reached = True
            break
        if not cycle.motion.admissible:
            stops += 1
        recovery_cycles += out.recovery_level > 0
        cmd = motion_command(truth.yaw_rad, cycle.motion, cycle.down_m_s)
        for _ in range(substeps):
            truth = dynamics_step(truth, cmd, 1.0 / physics_hz, limits)
        t += period
        times.append(t)
        pos.append((float(truth.position_ned_m[0]), float(truth.position_ned_m[1])))
        yaws.append(truth.yaw_rad)
        speeds.append(float(np.hypot(*truth.velocity_ned_m_s[:2])))
        altitudes.append(-float(truth.position_ned_m[2]))
    positions = np.array(pos, dtype=np.float64)
    bad = over_unreliable(pmap.grid, unreliable_grid, positions)
    flight_m, unreliable_m = path_lengths(positions, bad)
    return Flight(
        np.array(times),
        positions,
        np.array(yaws),
        np.array(speeds),
        bad,
        reached,
        flight_m,
        unreliable_m,
        float(np.median(cycles)),
        stops,
        pstate.recoveries,
        recovery_cycles * period,
        longest_run_s(np.array(speeds) < HOVER_M_S, period),
        np.array(altitudes, np.float64),
    )
