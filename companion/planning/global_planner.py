"""Global planner: A* over the cost map, then line-of-sight smoothing.

Step cost between neighbouring cells is length x (1 + k * mean cost of the
two cells); obstacle cells are impassable. The search runs on a coarsened
copy of the planning map (``cell_m``) so that a replan fits well inside a
second on a companion board.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from companion.errors import ConfigError
from companion.planning.costmap import GridSpec, PlanningMap, sample

Array = npt.NDArray[np.float64]

_NEIGHBOURS = (
    (1, 0, 1.0),
    (-1, 0, 1.0),
    (0, 1, 1.0),
    (0, -1, 1.0),
    (1, 1, math.sqrt(2)),
    (1, -1, math.sqrt(2)),
    (-1, 1, math.sqrt(2)),
    (-1, -1, math.sqrt(2)),
)


@dataclass(frozen=True)
class GlobalConfig:
    """Attributes: cost weight k, search cell size m, replan period s, change threshold,
    lookahead distance m, and the margin (m) by which high cost is widened for the
    search so that the path keeps clear of it and the local planner can follow."""

    cost_weight: float = 4.0
    cell_m: float = 2.0
    replan_period_s: float = 1.0
    replan_change: float = 0.02
    lookahead_m: float = 8.0
    cost_margin_m: float = 4.0

    def __post_init__(self) -> None:
        if self.cost_weight < 0:
            raise ConfigError("global.cost_weight", "must be >= 0")
        if not self.cell_m > 0 or not self.replan_period_s > 0 or not self.lookahead_m > 0:
            raise ConfigError("global.cell_m/replan_period_s/lookahead_m", "must be > 0")


@dataclass(frozen=True)
class GlobalPath:
    """Waypoints (M, 2 north/east) from start to goal; ``cost`` is the A* path cost."""

    waypoints_ne_m: Array
    cost: float
    found: bool


def widen_cost(pmap: PlanningMap, margin_m: float) -> PlanningMap:
    """The map with each cell's cost raised to the highest within ``margin_m``."""
    r = round(margin_m / pmap.grid.resolution_m)
    if r < 1:
        return pmap
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    wide = cv2.dilate(np.ascontiguousarray(pmap.cost), kernel, borderType=cv2.BORDER_REPLICATE)
    return PlanningMap(pmap.grid, wide.astype(np.float32), pmap.obstacles, pmap.clearance_m)


def coarsen(pmap: PlanningMap, cell_m: float) -> tuple[GridSpec, Array, npt.NDArray[np.bool_]]:
    """Mean cost and any-obstacle over blocks of ``cell_m``."""
    f = max(1, round(cell_m / pmap.grid.resolution_m))
    g = pmap.grid
    rows, cols = g.rows // f, g.cols // f
    cost = pmap.cost[: rows * f, : cols * f].reshape(rows, f, cols, f).mean(axis=(1, 3))
    blocked = pmap.obstacles[: rows * f, : cols * f].reshape(rows, f, cols, f).any(axis=(1, 3))
    grid = GridSpec(g.origin_north_m, g.origin_east_m, g.resolution_m * f, rows, cols)
    return grid, np.asarray(cost, np.float64), np.asarray(blocked, bool)


def astar(
    cost: Array,
    blocked: npt.NDArray[np.bool_],
    start: tuple[int, int],
    goal: tuple[int, int],
    k: float,
) -> tuple[list[tuple[int, int]], float]:
    """8-connected A*; returns cells from start to goal and the path cost ([] if none)."""
    rows, cols = cost.shape
    if blocked[goal] or blocked[start]:
        return [], math.inf
    floor = 1.0 + k * float(cost[~blocked].min()) if (~blocked).any() else 1.0

    def h(c: tuple[int, int]) -> float:
        return floor * math.hypot(c[0] - goal[0], c[1] - goal[1])

    best = {start: 0.0}
    parent: dict[tuple[int, int], tuple[int, int]] = {}
    heap = [(h(start), 0.0, start)]
    closed: set[tuple[int, int]] = set()
    while heap:
        _, g_cost, cell = heapq.heappop(heap)
        if cell in closed:
            continue
        if cell == goal:
            path = [cell]
            while cell in parent:
                cell = parent[cell]
                path.append(cell)
            return path[::-1], g_cost
        closed.add(cell)
        ci, cj = cell
        c0 = cost[ci, cj]
        for di, dj, length in _NEIGHBOURS:
            ni, nj = ci + di, cj + dj
            if not (0 <= ni < rows and 0 <= nj < cols) or blocked[ni, nj]:
                continue
            if di and dj and (blocked[ci + di, cj] or blocked[ci, cj + dj]):
                continue  # no corner cutting past an obstacle
            step = length * (1.0 + k * 0.5 * (c0 + cost[ni, nj]))
            ng = g_cost + step
            nxt = (ni, nj)
            if ng < best.get(nxt, math.inf):
                best[nxt] = ng
                parent[nxt] = cell
                heapq.heappush(heap, (ng + h(nxt), ng, nxt))
    return [], math.inf


def _segment_cost(pmap: PlanningMap, a: Array, b: Array, k: float) -> tuple[float, bool]:
    length = float(np.hypot(*(b - a)))
    n = max(2, int(length / (0.5 * pmap.grid.resolution_m)) + 1)
    s = np.linspace(0.0, 1.0, n)
    pts = a[None, :] + s[:, None] * (b - a)[None, :]
    c = sample(pmap.grid, pmap.cost, pts[:, 0], pts[:, 1], 1.0)
    hit = sample(pmap.grid, pmap.obstacles, pts[:, 0], pts[:, 1], 1.0)
    return length * (1.0 + k * float(c.mean())), bool(hit.max() > 0.5)


def smooth(pmap: PlanningMap, points: Array, k: float) -> Array:
    """Greedy line-of-sight shortcuts that cost no more than the path they replace."""
    if len(points) <= 2:
        return points
    seg = [_segment_cost(pmap, points[i], points[i + 1], k)[0] for i in range(len(points) - 1)]
    along = np.concatenate([[0.0], np.cumsum(seg)])
    out = [points[0]]
    i = 0
    while i < len(points) - 1:
        j = len(points) - 1
        while j > i + 1:
            c, hit = _segment_cost(pmap, points[i], points[j], k)
            if not hit and c <= (along[j] - along[i]) * 1.01:
                break
            j -= 1
        out.append(points[j])
        i = j
    return np.array(out)


def plan_path(
    pmap: PlanningMap,
    start_ne_m: tuple[float, float],
    goal_ne_m: tuple[float, float],
    cfg: GlobalConfig,
) -> GlobalPath:
    """A* from start to goal on the widened, coarsened map, smoothed on the widened one."""
    key = (cfg.cost_margin_m, cfg.cell_m)
    cache = pmap.derived
    if key not in cache:  # once per map: replans from new positions reuse it
        wide = widen_cost(pmap, cfg.cost_margin_m)
        cache[key] = (wide, *coarsen(wide, cfg.cell_m))
    pmap, grid, cost, blocked = cache[key]
    si, sj, s_in = grid.cells(start_ne_m[0], start_ne_m[1])
    gi, gj, g_in = grid.cells(goal_ne_m[0], goal_ne_m[1])
    if not (bool(s_in) and bool(g_in)):
        return GlobalPath(np.array([start_ne_m, goal_ne_m], float), math.inf, False)
    start, goal = (int(si), int(sj)), (int(gi), int(gj))
    # The vehicle may sit in an inflated cell (drift); let it leave.
    blocked = blocked.copy()
    blocked[start] = False
    cells, total = astar(cost, blocked, start, goal, cfg.cost_weight)
    if not cells:
        return GlobalPath(np.array([start_ne_m, goal_ne_m], float), math.inf, False)
    n, e = grid.centre([c[0] for c in cells], [c[1] for c in cells])
    pts = np.column_stack([n, e])
    pts[0] = start_ne_m
    pts[-1] = goal_ne_m
    return GlobalPath(smooth(pmap, pts, cfg.cost_weight), total, True)


def lookahead_point(
    path: GlobalPath, here_ne_m: tuple[float, float], lookahead_m: float
) -> tuple[float, float]:
    """The point ``lookahead_m`` along the path past the point nearest to ``here``."""
    pts = path.waypoints_ne_m
    if len(pts) == 1:
        return float(pts[0, 0]), float(pts[0, 1])
    a, b = pts[:-1], pts[1:]
    ab = b - a
    seg_len2 = np.maximum((ab**2).sum(axis=1), 1e-12)
    p = np.asarray(here_ne_m, dtype=np.float64)
    t = np.clip(((p - a) * ab).sum(axis=1) / seg_len2, 0.0, 1.0)
    proj = a + t[:, None] * ab
    k = int(np.argmin(((proj - p) ** 2).sum(axis=1)))
    remaining = lookahead_m
    point = proj[k]
    for idx in range(k, len(pts) - 1):
        start = point if idx == k else pts[idx]
        seg = pts[idx + 1] - start
        length = float(np.hypot(*seg))
        if length >= remaining:
            q = start + seg * (remaining / max(length, 1e-12))
            return float(q[0]), float(q[1])
        remaining -= length
    return float(pts[-1, 0]), float(pts[-1, 1])


def should_replan(
    last_plan_s: float | None, now_s: float, changed_fraction: float, cfg: GlobalConfig
) -> bool:
    """Replan when there is no plan, the map changed enough, or a period has passed."""
    if last_plan_s is None:
        return True
    return changed_fraction >= cfg.replan_change or now_s - last_plan_s >= cfg.replan_period_s
