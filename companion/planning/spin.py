"""Turning in place: what a cycle flies instead of its decision when nothing is
admissible, or when a slow recovering vehicle faces away from where it must go
(:mod:`companion.planning.recovery`'s spins). A rotation cannot collide."""

from __future__ import annotations

import math
from dataclasses import replace

from companion.planning.dwa_types import DwaConfig, DwaResult, DwaState
from companion.planning.global_planner import GlobalPath, lookahead_point
from companion.planning.recovery_config import RecoveryConfig
from companion.planning.recovery_geometry import Point


def _bearing_off(v: DwaState, target: Point) -> float:
    """The target's bearing from the vehicle minus its yaw, radians in (-pi, pi]."""
    bearing = math.atan2(target[1] - v.east_m, target[0] - v.north_m)
    return math.atan2(math.sin(bearing - v.yaw_rad), math.cos(bearing - v.yaw_rad))


def _rotate_toward(decision: DwaResult, v: DwaState, target: Point, cfg: DwaConfig) -> DwaResult:
    """Turn in place toward the target at up to the full rate, within one period's
    yaw acceleration, instead of hovering facing the same way."""
    err = _bearing_off(v, target)
    step = cfg.max_yaw_accel_rad_s2 * cfg.dt_s
    wanted = max(-cfg.max_yawrate_rad_s, min(cfg.max_yawrate_rad_s, err / cfg.dt_s))
    w = max(v.yawrate_rad_s - step, min(v.yawrate_rad_s + step, wanted))
    return replace(decision, speed_m_s=0.0, yawrate_rad_s=w)


def turn_in_place(
    decision: DwaResult,
    v: DwaState,
    level: int,
    path: GlobalPath | None,
    target: Point,
    local: DwaConfig,
    rec: RecoveryConfig,
) -> tuple[DwaResult, bool]:
    """The decision, or a turn in place instead of it, and whether that turn is a spin
    toward the path (which holds the stall clock, :func:`advance`).

    Nothing admissible: turn toward the target. Recovering slowly along a path
    (levels 1, 2): the rollouts of a slow vehicle are too short to see past a ridge
    of the field (an exit from costly ground that lies to the side), so turn toward
    where the path leaves first (Nav2's spin). Backing off or going round slowly
    (level 3), pressed against what stopped it: the turn the critics choose slows as
    it nears the heading (the heading critic scores a rollout's end), never reaching
    the heading that would leave the edge, so turn at the full rate first.
    """
    slow = max(v.speed_m_s, decision.speed_m_s) < rec.spin_below_m_s
    if decision.reason is not None:
        return _rotate_toward(decision, v, target, local), False
    if level in (1, 2) and path is not None and path.found and slow:
        near = lookahead_point(path, (v.north_m, v.east_m), rec.spin_lookahead_m)
        if abs(_bearing_off(v, near)) > rec.spin_above_rad:
            return _rotate_toward(decision, v, near, local), True
        return decision, False
    if level == 3 and slow and abs(_bearing_off(v, target)) > rec.spin_above_rad:
        return _rotate_toward(decision, v, target, local), False
    return decision, False
