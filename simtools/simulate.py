"""Closed-loop offline flight: the planner against a known site map and the mock's dynamics.

No camera and no sockets: the planner reads the site's true cost map, its
(v, w) command drives :func:`sitl_mock.dynamics.step` at held altitude, and
the flight is scored by the world's own definition of unreliable ground.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from companion.planning.costmap import PlanningMap, sample
from companion.planning.dwa import DwaState
from companion.planning.planner import PlannerConfig, PlannerInputs, PlannerState, step
from sitl_mock.dynamics import KinematicLimits, MotionCommand, VehicleState
from sitl_mock.dynamics import step as dynamics_step

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Flight:
    """A flown trajectory. ``unreliable`` is per step (over unreliable ground)."""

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


def path_lengths(positions_ne_m: Array, unreliable: npt.NDArray[np.bool_]) -> tuple[float, float]:
    """Total length and length over unreliable ground (by each segment's end point)."""
    seg = np.hypot(*np.diff(positions_ne_m, axis=0).T)
    return float(seg.sum()), float(seg[unreliable[1:]].sum())


def fly(
    pmap: PlanningMap,
    unreliable_grid: npt.NDArray[np.bool_],
    start_ne_m: tuple[float, float],
    goal_ne_m: tuple[float, float],
    cfg: PlannerConfig,
    altitude_m: float = 20.0,
    max_time_s: float = 300.0,
    physics_hz: float = 100.0,
) -> Flight:
    """Fly from start to goal; stop at the goal or at ``max_time_s``.

    The compute-budget controller is switched off (the configured sample count is
    used every cycle) so that a flight repeats exactly, whatever the machine's load.
    """
    cfg = replace(cfg, adapt_budget=False)
    limits = KinematicLimits(
        max_speed_xy_m_s=cfg.dwa.max_speed_m_s + 1.0, yawspeed_max_rad_s=cfg.dwa.max_yawrate_rad_s
    )
    yaw0 = math.atan2(goal_ne_m[1] - start_ne_m[1], goal_ne_m[0] - start_ne_m[0])
    truth = VehicleState(
        position_ned_m=np.array([start_ne_m[0], start_ne_m[1], -altitude_m]),
        yaw_rad=yaw0,
        on_ground=False,
    )
    pstate = PlannerState()
    period = cfg.dwa.dt_s
    substeps = max(1, round(period * physics_hz))
    t = 0.0
    times, pos, yaws, speeds, cycles = [0.0], [start_ne_m], [yaw0], [0.0], []
    reached, stops = False, 0
    while t < max_time_s:
        v_ne = truth.velocity_ned_m_s[:2]
        forward = float(v_ne[0] * math.cos(truth.yaw_rad) + v_ne[1] * math.sin(truth.yaw_rad))
        vehicle = DwaState(
            float(truth.position_ned_m[0]),
            float(truth.position_ned_m[1]),
            truth.yaw_rad,
            max(0.0, forward),
            truth.yawspeed_rad_s,
        )
        out = step(pstate, PlannerInputs(vehicle, pmap, goal_ne_m, t), cfg)
        pstate = out.state
        cycles.append(out.cycle_s)
        if out.at_goal:
            reached = True
            break
        if out.decision.reason is not None:
            stops += 1
        d = out.decision
        cmd = MotionCommand(
            np.array(
                [
                    d.speed_m_s * math.cos(truth.yaw_rad),
                    d.speed_m_s * math.sin(truth.yaw_rad),
                    0.8 * (truth.position_ned_m[2] + altitude_m),
                ]
            ),
            d.yawrate_rad_s,
        )
        for _ in range(substeps):
            truth = dynamics_step(truth, cmd, 1.0 / physics_hz, limits)
        t += period
        times.append(t)
        pos.append((float(truth.position_ned_m[0]), float(truth.position_ned_m[1])))
        yaws.append(truth.yaw_rad)
        speeds.append(float(np.hypot(*truth.velocity_ned_m_s[:2])))
    positions = np.array(pos, dtype=np.float64)
    bad = (
        sample(pmap.grid, unreliable_grid.astype(np.float64), positions[:, 0], positions[:, 1], 0.0)
        > 0.5
    )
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
    )
