"""The lower bound on unreliable distance: what a planner that knew the truth could do.

A minimum-cost path over a site's *true* unreliable mask (the world's classes
plus its GPS shadow), 8-connected, a metre costing 1 + k on unreliable ground
and 1 elsewhere (k = 10 by default), around the obstacles every planner must
respect. Computed the same way as the global planner (one compiled Dijkstra,
scikit-image's ``MCP_Geometric``), on the map's own cells. A planner is
scored by the share of the avoidable unreliable distance it avoided,
``(dwa - planner) / (dwa - bound)`` (:func:`avoided_share`).

The path runs through cell centres, so its length includes the 8-connected
grid's detour (up to 8 % over a straight line at 22.5 degrees).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from companion.core.grid import GridSpec
from companion.planning.global_planner import search_from

Array = npt.NDArray[np.float64]

BOUND_K = 10.0
"""The bound's k: a metre over unreliable ground costs 1 + 10 (the issue's definition of
the bound, a scoring rule; the planner's own k is ``defaults.SEMANTIC_K``, 20)."""


@dataclass(frozen=True)
class LowerBound:
    """The bound's path (M, 2 north/east, metres), its length and its length over
    unreliable ground (metres, by each segment's end cell), its cost (cost-metres)
    and the k it used; ``found`` is False when the goal cannot be reached."""

    path_ne_m: Array
    flight_m: float
    unreliable_m: float
    cost_m: float
    k: float
    found: bool


def lower_bound(
    grid: GridSpec,
    unreliable: npt.NDArray[np.bool_],
    obstacles: npt.NDArray[np.bool_],
    start_ne_m: tuple[float, float],
    goal_ne_m: tuple[float, float],
    k: float = BOUND_K,
) -> LowerBound:
    """The minimum-cost path from start to goal (metres) over ``unreliable`` (grid order,
    row 0 south), impassable ``obstacles``; see the module docstring."""
    per_m = np.where(obstacles, np.inf, 1.0 + k * unreliable.astype(np.float64))
    nothing = LowerBound(
        np.array([start_ne_m, goal_ne_m], float), math.inf, math.inf, math.inf, k, False
    )
    ctg = search_from(grid, per_m, goal_ne_m, k)
    si, sj, inside = grid.cells(start_ne_m[0], start_ne_m[1])
    if ctg is None or not bool(inside) or not ctg.reachable[int(si), int(sj)]:
        return nothing
    cells = np.asarray(ctg.search.traceback((int(si), int(sj))), dtype=np.intp)[::-1]
    n, e = grid.centre(cells[:, 0], cells[:, 1])
    pts = np.column_stack([n, e])
    pts = np.vstack([np.asarray(start_ne_m, float)[None, :], pts[1:-1], [goal_ne_m]])
    seg = np.hypot(*np.diff(pts, axis=0).T)
    bad = unreliable[cells[:, 0], cells[:, 1]]
    return LowerBound(
        pts,
        float(seg.sum()),
        float(seg[bad[1:]].sum()),
        float(ctg.field_m[int(si), int(sj)]),
        k,
        True,
    )


def avoided_share(
    dwa_unreliable_m: float, planner_unreliable_m: float, bound_unreliable_m: float
) -> float:
    """(dwa - planner) / (dwa - bound): the share of the avoidable unreliable distance a
    planner avoided (1 = as little as the bound, 0 = as much as plain DWA, < 0 = more);
    nan when nothing was avoidable (dwa already at the bound)."""
    avoidable = dwa_unreliable_m - bound_unreliable_m
    if avoidable <= 1e-9:
        return math.nan
    return (dwa_unreliable_m - planner_unreliable_m) / avoidable
