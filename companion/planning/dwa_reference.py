"""A loop-based DWA in the style of PythonRobotics' dynamic_window_approach.py.

Per sample and per step in plain Python, scoring the same critics with the
same weights as :mod:`companion.planning.dwa` (the ``progress`` and the
``paper`` objectives alike). It exists to check the vectorised planner's
decisions and to benchmark against (bench/bench_dwa.py); do not fly it.
"""

from __future__ import annotations

import math

import numpy as np

from companion.core.grid import cell_index_scalar
from companion.mapping.planning_map import PlanningMap
from companion.planning.dwa_types import DwaConfig, DwaState
from companion.planning.global_planner import CostToGo


def predict_trajectory(state: DwaState, v: float, w: float, cfg: DwaConfig) -> list[list[float]]:
    x, y, yaw = state.north_m, state.east_m, state.yaw_rad
    traj = []
    for _ in range(cfg.horizon_steps):
        yaw += w * cfg.dt_s
        x += v * math.cos(yaw) * cfg.dt_s
        y += v * math.sin(yaw) * cfg.dt_s
        traj.append([x, y, yaw])
    return traj


def _lookup(pmap: PlanningMap, layer: np.ndarray, x: float, y: float, outside: float) -> float:
    g = pmap.grid
    i = cell_index_scalar(x, g.origin_north_m, g.resolution_m)
    j = cell_index_scalar(y, g.origin_east_m, g.resolution_m)
    if 0 <= i < g.rows and 0 <= j < g.cols:
        return float(layer[i, j])
    return outside


def evaluate(
    state: DwaState,
    v: float,
    w: float,
    pmap: PlanningMap,
    target: tuple[float, float],
    cfg: DwaConfig,
    goal: tuple[float, float] | None = None,
    field: CostToGo | None = None,
) -> tuple[float, bool]:
    """Objective (lower is better) and admissibility of one sample, one step at a time."""
    goal = target if goal is None else goal
    wts = cfg.critic_weights
    traj = predict_trajectory(state, v, w, cfg)
    fx, fy, fyaw = traj[-1]
    angle = math.atan2(target[1] - fy, target[0] - fx) - fyaw
    heading = abs(math.atan2(math.sin(angle), math.cos(angle))) / math.pi
    here_clear = _lookup(pmap, pmap.clearance_m, state.north_m, state.east_m, 0.0)
    near_goal = math.hypot(goal[0] - state.north_m, goal[1] - state.east_m) <= (
        cfg.goal_exempt_m + cfg.max_speed_m_s * cfg.horizon_steps * cfg.dt_s
    )
    min_clear = math.inf
    exposure, paper_sum = 0.0, 0.0
    for k, (x, y, _) in enumerate(traj):
        min_clear = min(min_clear, _lookup(pmap, pmap.clearance_m, x, y, 0.0))
        discount = math.exp(-cfg.discount_per_s * (k + 1) * cfg.dt_s)
        f = _lookup(pmap, pmap.cost, x, y, 1.0)
        if near_goal and math.hypot(x - goal[0], y - goal[1]) < cfg.goal_exempt_m:
            f = 0.0  # the goal-exemption rule of the critics
        exposure += cfg.dt_s * discount * f
        paper_sum += discount * f
    limit = min(pmap.inflation_m, here_clear)
    inside = min_clear <= 0.0 or min_clear < limit - cfg.clearance_slack_m
    room = max(min_clear - limit, 0.0)
    approaching = min_clear < here_clear - cfg.clearance_slack_m
    late = approaching and v > math.sqrt(2.0 * cfg.max_accel_m_s2 * room) + 1e-9
    admissible = not inside and not late
    clearance = 1.0 - min(min_clear, cfg.clearance_cap_m) / cfg.clearance_cap_m
    if field is not None:
        progress = float(field.at(fx, fy)) - float(field.at(state.north_m, state.east_m))
    else:
        progress = math.hypot(goal[0] - fx, goal[1] - fy) - math.hypot(
            goal[0] - state.north_m, goal[1] - state.east_m
        )
    objective = (
        wts.progress * progress
        + wts.exposure * exposure
        + wts.heading * heading
        + wts.clearance * clearance
        + wts.speed * (1.0 - v / cfg.max_speed_m_s)
        + wts.paper_cost * paper_sum
    )
    return objective, admissible


def plan_loop(
    state: DwaState,
    pmap: PlanningMap,
    target: tuple[float, float],
    cfg: DwaConfig,
    speeds: np.ndarray,
    yawrates: np.ndarray,
    goal: tuple[float, float] | None = None,
    field: CostToGo | None = None,
) -> tuple[int, float]:
    """Index of the best admissible sample and its objective (-1, inf if none)."""
    best, best_g = -1, math.inf
    for k in range(len(speeds)):
        g, ok = evaluate(
            state, float(speeds[k]), float(yawrates[k]), pmap, target, cfg, goal, field
        )
        if ok and g < best_g:
            best, best_g = k, g
    return best, best_g
