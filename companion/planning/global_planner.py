"""Global planner: one Dijkstra from the goal over the whole (coarsened) cost map.

The search is scikit-image's compiled ``MCP_Geometric`` run once from the
goal: it gives every cell's cost-to-go, so one search serves both the path
from wherever the vehicle is (a traceback, no new search) and the progress
field the local planner's progress critic descends
(:mod:`companion.planning.critics`).

Cost of a metre through a cell = 1 + k * cost (k = ``cost_weight``, cost
0..1 from the map); a move between neighbours costs its length times the
mean of the two cells' costs per metre (8-connected). Obstacle cells
(already inflated by the map's one inflation radius) are impassable. The
search runs on blocks of ``cell_m`` (mean cost; impassable when all its
cells are obstacle, :func:`coarsen`), so that a
replan on a 400 m map stays within 20 ms (``bench/bench_global_planner.py``).

Replanning is needed only when the target or the map changes (the field covers
the whole map, so the vehicle moving never invalidates it); when is decided in
:mod:`companion.planning.replan`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
from scipy import ndimage
from skimage.graph import MCP_Geometric

from companion.core.grid import GridSpec
from companion.errors import ConfigError
from companion.mapping.planning_map import PlanningMap
from companion.planning.defaults import SEMANTIC_K

Array = npt.NDArray[np.float64]


HIERARCHICAL_COST_MARGIN_M = 2.0
"""The hierarchical planner's global cost margin, metres: chosen on the camera-only
tuning worlds (random seeds 2000-2007, 120 m, ``bench/tune_camera_only.py``: mean
avoided share 0.71 against 0.66 with none), never on a reported world."""


@dataclass(frozen=True)
class GlobalConfig:
    """Attributes:
    cost_weight: k in cost per metre = 1 + k * cost (dimensionless).
    cell_m: the finest search cell, metres (rounded to a multiple of the map's cells).
    max_cells: coarser cells where the map would otherwise have more search cells
        than this (keeps a replan on a 400 m map at 0.5 m within 20 ms: 200 x 200).
    corridor_ahead_m, corridor_half_width_m: replan on a map in which a cell within
        ``corridor_half_width_m`` of the path's next ``corridor_ahead_m`` changed,
        metres (:mod:`companion.planning.replan`).
    change_tolerance: a cell changed when its cost moved by more than this (0..1) or
        its obstacle flag flipped.
    replan_period_s: and replan at least this often, seconds, on a map that differs in
        any cell from the one planned on (on the same map a search would make the
        same field again).
    lookahead_m: how far along the path the heading critic's target lies, metres.
    cost_margin_m: each cell's cost is raised to the highest within this distance,
        metres, before the search, so that the path and the field keep this far off
        costly ground and the local planner's tracking error does not cut into it.
        The hierarchical planner's (:data:`HIERARCHICAL_COST_MARGIN_M`); semantic-dwa's
        recovery path has its own (``RecoveryConfig.path_margin_m``), plain DWA none.
    partial_penalty: a search block partly inside the inflated zone (share s of its
        cells) costs (1 + penalty s) times more per metre (:func:`coarsen`).
    """

    cost_weight: float = SEMANTIC_K
    cell_m: float = 1.0
    max_cells: int = 40_000
    corridor_ahead_m: float = 40.0
    corridor_half_width_m: float = 5.0
    change_tolerance: float = 0.05
    replan_period_s: float = 2.0
    lookahead_m: float = 8.0
    cost_margin_m: float = HIERARCHICAL_COST_MARGIN_M
    partial_penalty: float = 10.0

    def __post_init__(self) -> None:
        if self.partial_penalty < 0:
            raise ConfigError("global.partial_penalty", "must be >= 0")
        if self.cost_weight < 0:
            raise ConfigError("global.cost_weight", "must be >= 0")
        if not self.cell_m > 0 or not self.lookahead_m > 0:
            raise ConfigError("global.cell_m/lookahead_m", "must be > 0")
        if not self.replan_period_s > 0:
            raise ConfigError("global.replan_period_s", "must be > 0")
        if not self.corridor_ahead_m > 0 or self.corridor_half_width_m < 0:
            raise ConfigError("global.corridor_ahead_m/half_width_m", "must be > 0 / >= 0")
        if not 0 <= self.change_tolerance < 1:
            raise ConfigError("global.change_tolerance", "must be in [0, 1)")
        if self.cost_margin_m < 0:
            raise ConfigError("global.cost_margin_m", "must be >= 0")


@dataclass(frozen=True)
class CostToGo:
    """The cost-to-go field of one search, cost-metres to the goal per coarse cell.

    ``field_m`` is finite everywhere: cells the search could not reach (obstacles,
    enclosed pockets) hold their nearest reachable cell's value plus the distance
    to it at the highest cost per metre, so the field keeps rising into obstacles
    and the progress critic never meets an infinity. ``reachable`` marks the cells
    the search did reach. ``k`` is the cost weight it was computed with.
    """

    grid: GridSpec
    field_m: Array
    reachable: npt.NDArray[np.bool_]
    goal_ne_m: tuple[float, float]
    k: float
    search: Any  # the MCP object, for tracebacks from any start

    def at(self, north_m: npt.ArrayLike, east_m: npt.ArrayLike) -> Array:
        """Cost-to-go (cost-metres) at points of any shape: bilinear between cell
        centres, clamped at the map's edge, and never below the straight-line
        distance to the goal (within a cell of the goal the field is flat)."""
        g = self.grid
        n = np.asarray(north_m, dtype=np.float64)
        e = np.asarray(east_m, dtype=np.float64)
        u = np.clip((n - g.origin_north_m) / g.resolution_m - 0.5, 0.0, g.rows - 1.0)
        v = np.clip((e - g.origin_east_m) / g.resolution_m - 0.5, 0.0, g.cols - 1.0)
        i0 = np.minimum(u.astype(np.intp), g.rows - 2)
        j0 = np.minimum(v.astype(np.intp), g.cols - 2)
        fu, fv = u - i0, v - j0
        f = self.field_m
        top = f[i0, j0] * (1 - fv) + f[i0, j0 + 1] * fv
        bottom = f[i0 + 1, j0] * (1 - fv) + f[i0 + 1, j0 + 1] * fv
        value = top * (1 - fu) + bottom * fu
        dist = np.hypot(n - self.goal_ne_m[0], e - self.goal_ne_m[1])
        return np.asarray(np.maximum(value, dist), dtype=np.float64)


@dataclass(frozen=True)
class GlobalPath:
    """Waypoints (M, 2 north/east, metres) from start to goal; ``cost`` in cost-metres."""

    waypoints_ne_m: Array
    cost: float
    found: bool


def widen_cost(
    cost: npt.NDArray[np.float32], resolution_m: float, margin_m: float
) -> npt.NDArray[np.float32]:
    """Each cell's cost raised to the highest within ``margin_m`` metres (a disc)."""
    r = round(margin_m / resolution_m)
    if r < 1:
        return cost
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    wide = cv2.dilate(
        np.ascontiguousarray(cost, np.float32), kernel, borderType=cv2.BORDER_REPLICATE
    )
    return np.asarray(wide, np.float32)


def coarsen(
    pmap: PlanningMap, cell_m: float, cost_margin_m: float = 0.0, max_cells: int | None = None
) -> tuple[GridSpec, Array, Array]:
    """Mean (widened) cost and obstacle share (0..1) over blocks of about ``cell_m`` metres, or
    larger blocks where the map would have more than ``max_cells`` of them.

    A block is impassable only when all its cells are: the map's obstacles are
    already inflated by the one inflation radius, so a block with a free cell
    may hold the free strip of a gap that the local planner (which checks the
    map's own cells) can pass, and blocking it would close the gap to the
    search at some alignments of the blocks. The inflation (at least a block
    wide) keeps every wall at least one whole block thick. A block partly
    inside the inflated zone costs more per metre, (1 + k cost)(1 +
    ``partial_penalty`` x share), so that the path keeps off walls where it
    can and the local planner, which may not enter the zone, can follow it."""
    g = pmap.grid
    f = max(1, round(cell_m / g.resolution_m))
    if max_cells is not None:
        f = max(f, math.ceil(math.sqrt(g.rows * g.cols / max_cells)))
    rows, cols = max(2, g.rows // f), max(2, g.cols // f)
    if rows * f > g.rows or cols * f > g.cols:  # a map smaller than two blocks: no coarsening
        f, rows, cols = 1, g.rows, g.cols
    fine = widen_cost(pmap.cost, g.resolution_m, cost_margin_m)[: rows * f, : cols * f]
    # OpenCV's area resampling by a whole factor is the exact block mean, ~20x faster
    # than a NumPy reshape-mean here; on 0/1 floats it is 1 exactly when all are set.
    cost = cv2.resize(np.ascontiguousarray(fine), (cols, rows), interpolation=cv2.INTER_AREA)
    hit = pmap.obstacles[: rows * f, : cols * f].astype(np.float32)
    share = np.asarray(cv2.resize(hit, (cols, rows), interpolation=cv2.INTER_AREA), np.float64)
    grid = GridSpec(g.origin_north_m, g.origin_east_m, g.resolution_m * f, rows, cols)
    return grid, np.asarray(cost, np.float64), np.clip(share, 0.0, 1.0)


def search_from(
    grid: GridSpec,
    cost_per_m: Array,
    goal_ne_m: tuple[float, float],
    k: float,
) -> CostToGo | None:
    """One Dijkstra from the goal over ``cost_per_m`` (inf = impassable), or None when
    the goal lies off the grid or in an impassable cell."""
    gi, gj, inside = grid.cells(goal_ne_m[0], goal_ne_m[1])
    goal = (int(gi), int(gj))
    if not bool(inside) or not math.isfinite(cost_per_m[goal]):
        return None
    mcp = MCP_Geometric(cost_per_m, fully_connected=True, sampling=(grid.resolution_m,) * 2)
    cumulative, _ = mcp.find_costs([goal])
    reachable = np.isfinite(cumulative)
    field = np.asarray(cumulative, dtype=np.float64)
    if not reachable.all():
        # Fill each unreachable cell from its nearest reachable one, rising at the
        # highest cost per metre, so that the field is finite and climbs into walls.
        dist, (ii, jj) = ndimage.distance_transform_edt(
            ~reachable, sampling=grid.resolution_m, return_indices=True
        )
        field = np.where(reachable, field, field[ii, jj] + dist * (1.0 + k))
    return CostToGo(grid, field, reachable, goal_ne_m, k, mcp)


def cost_to_go(
    pmap: PlanningMap, goal_ne_m: tuple[float, float], cfg: GlobalConfig
) -> CostToGo | None:
    """The field from one search from ``goal_ne_m`` over the coarsened map (None if the
    goal is off the map or inside an obstacle)."""
    grid, cost, share = coarsen(pmap, cfg.cell_m, cfg.cost_margin_m, cfg.max_cells)
    blocked = share > 1.0 - 1e-4
    per_m = np.where(
        blocked, np.inf, (1.0 + cfg.cost_weight * cost) * (1.0 + cfg.partial_penalty * share)
    )
    # The goal's own block may hold an inflated edge: the goal itself is where the
    # operator wants to be, so its block stays passable unless it is all obstacle.
    gi, gj, inside = grid.cells(goal_ne_m[0], goal_ne_m[1])
    if bool(inside) and blocked[int(gi), int(gj)]:
        ci, cj, c_in = pmap.grid.cells(goal_ne_m[0], goal_ne_m[1])
        if bool(c_in) and not pmap.obstacles[int(ci), int(cj)]:
            per_m[int(gi), int(gj)] = 1.0 + cfg.cost_weight * cost[int(gi), int(gj)]  # no penalty
    return search_from(grid, per_m, goal_ne_m, cfg.cost_weight)


def path_from(ctg: CostToGo, start_ne_m: tuple[float, float]) -> GlobalPath:
    """The minimum-cost path from ``start_ne_m`` to the goal, read off the search.

    A start in an unreachable cell (the vehicle drifted into an inflated edge)
    leaves through its nearest reachable cell.
    """
    g = ctg.grid
    si, sj, inside = g.cells(start_ne_m[0], start_ne_m[1])
    i = int(np.clip(si, 0, g.rows - 1))
    j = int(np.clip(sj, 0, g.cols - 1))
    if not ctg.reachable[i, j]:
        if not ctg.reachable.any():
            return GlobalPath(np.array([start_ne_m, ctg.goal_ne_m], float), math.inf, False)
        ri, rj = np.nonzero(ctg.reachable)
        k = int(np.argmin((ri - i) ** 2 + (rj - j) ** 2))
        i, j = int(ri[k]), int(rj[k])
    cells = np.asarray(ctg.search.traceback((i, j)), dtype=np.float64)[::-1]
    n, e = g.centre(cells[:, 0], cells[:, 1])
    pts = np.column_stack([n, e])
    pts = np.vstack([np.asarray(start_ne_m, float)[None, :], pts[1:-1], [ctg.goal_ne_m]])
    return GlobalPath(pts, float(ctg.field_m[i, j]), bool(inside))


def plan_path(
    pmap: PlanningMap,
    start_ne_m: tuple[float, float],
    goal_ne_m: tuple[float, float],
    cfg: GlobalConfig,
) -> tuple[GlobalPath, CostToGo | None]:
    """Search from the goal, then read the path from the start: (path, field)."""
    ctg = cost_to_go(pmap, goal_ne_m, cfg)
    if ctg is None:
        return GlobalPath(np.array([start_ne_m, goal_ne_m], float), math.inf, False), None
    return path_from(ctg, start_ne_m), ctg


def _along(path: GlobalPath, here_ne_m: tuple[float, float]) -> tuple[Array, float]:
    """The distance along the path of each vertex (metres, from the start) and of the
    path point nearest to ``here``."""
    pts = path.waypoints_ne_m
    a, b = pts[:-1], pts[1:]
    ab = b - a
    seg_len = np.hypot(ab[:, 0], ab[:, 1])
    p = np.asarray(here_ne_m, dtype=np.float64)
    t = np.clip(((p - a) * ab).sum(axis=1) / np.maximum(seg_len**2, 1e-12), 0.0, 1.0)
    proj = a + t[:, None] * ab
    k = int(np.argmin(((proj - p) ** 2).sum(axis=1)))
    # Distance along the path of every vertex, then one interpolation: no Python loop.
    along = np.concatenate([[0.0], np.cumsum(seg_len)])
    return along, float(along[k] + t[k] * seg_len[k])


def lookahead_point(
    path: GlobalPath, here_ne_m: tuple[float, float], lookahead_m: float
) -> tuple[float, float]:
    """The point ``lookahead_m`` along the path past the point nearest to ``here``."""
    pts = path.waypoints_ne_m
    if len(pts) == 1:
        return float(pts[0, 0]), float(pts[0, 1])
    along, s_here = _along(path, here_ne_m)
    s = min(s_here + lookahead_m, along[-1])
    n = float(np.interp(s, along, pts[:, 0]))
    e = float(np.interp(s, along, pts[:, 1]))
    return n, e


def path_ahead(path: GlobalPath, here_ne_m: tuple[float, float], ahead_m: float) -> Array:
    """The path's next ``ahead_m`` metres from the point nearest to ``here``, as a
    polyline (M, 2 north/east, metres): that point, the vertices within, the end."""
    pts = path.waypoints_ne_m
    if len(pts) == 1:
        return np.asarray(pts, dtype=np.float64)
    along, s0 = _along(path, here_ne_m)
    s1 = min(s0 + ahead_m, float(along[-1]))
    inner = (along > s0) & (along < s1)
    s = np.concatenate([[s0], along[inner], [s1]])
    return np.column_stack([np.interp(s, along, pts[:, 0]), np.interp(s, along, pts[:, 1])])
