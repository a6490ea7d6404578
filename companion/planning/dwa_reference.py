"""A loop-based DWA in the style of PythonRobotics' dynamic_window_approach.py.

Per sample and per step in plain Python, scoring the same terms as
:mod:`companion.planning.dwa`. It exists to check the vectorised planner's
decisions and to benchmark against (bench/bench_dwa.py); do not fly it.
"""

from __future__ import annotations

import math

import numpy as np

from companion.planning.costmap import PlanningMap
from companion.planning.dwa import DwaConfig, DwaState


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
    i = math.floor((x - g.origin_north_m) / g.resolution_m)
    j = math.floor((y - g.origin_east_m) / g.resolution_m)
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
) -> tuple[float, bool]:
    """Objective and admissibility of one sample, the PythonRobotics way."""
    traj = predict_trajectory(state, v, w, cfg)
    fx, fy, fyaw = traj[-1]
    angle = math.atan2(target[1] - fy, target[0] - fx) - fyaw
    heading = 1.0 - abs(math.atan2(math.sin(angle), math.cos(angle))) / math.pi
    min_clear = math.inf
    semantic, norm = 0.0, 0.0
    for k, (x, y, _) in enumerate(traj):
        min_clear = min(min_clear, _lookup(pmap, pmap.clearance_m, x, y, 0.0))
        discount = math.exp(-cfg.discount_per_s * (k + 1) * cfg.dt_s)
        semantic += discount * _lookup(pmap, pmap.cost, x, y, 1.0)
        norm += discount
    collides = min_clear < cfg.robot_radius_m
    room = max(min_clear - cfg.robot_radius_m, 0.0)
    admissible = not collides and v <= math.sqrt(2.0 * cfg.max_accel_m_s2 * room) + 1e-9
    clearance = min(min_clear, cfg.clearance_cap_m) / cfg.clearance_cap_m
    objective = (
        cfg.heading_weight * heading
        + cfg.clearance_weight * clearance
        + cfg.velocity_weight * v / cfg.max_speed_m_s
        - cfg.semantic_weight * semantic / norm
    )
    return objective, admissible


def plan_loop(
    state: DwaState,
    pmap: PlanningMap,
    target: tuple[float, float],
    cfg: DwaConfig,
    speeds: np.ndarray,
    yawrates: np.ndarray,
) -> tuple[int, float]:
    """Index of the best admissible sample and its objective (-1, -inf if none)."""
    best, best_g = -1, -math.inf
    for k in range(len(speeds)):
        g, ok = evaluate(state, float(speeds[k]), float(yawrates[k]), pmap, target, cfg)
        if ok and g > best_g:
            best, best_g = k, g
    return best, best_g
