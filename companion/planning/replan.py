"""When to search the global field again: a new target, a change ahead, and a period.

A search (:func:`companion.planning.global_planner.plan_path`: coarsen, one
Dijkstra, a traceback) takes about 13 ms on the Singapore grid
(``bench/bench_global_planner.py``), a traceback off the kept field well under
one; so the planner searches only when what it would find may differ from what
it has. The reasons, in the order the planner asks (:data:`REASONS`):

* ``no-field`` – there is no field (never searched, or the goal was unreachable);
* ``target`` – the goal moved: the field descends to the old one, so the planner
  drops it (:attr:`companion.planning.planner.PlannerConfig.retarget_m`);
* ``corridor`` – the map changed a cell within ``corridor_half_width_m`` of the
  path's next ``corridor_ahead_m`` (from the point nearest the vehicle): what the
  vehicle is about to fly through (:func:`corridor_changed`);
* ``period`` – ``replan_period_s`` have passed since the last search and the map
  differs from the one searched in any cell: a change elsewhere may open a
  cheaper way (on the very same map a search would make the same field again).

Why: against a real ArduCopter a waypoint mission flown by semantic-dwa stayed
at waypoint 0 for 300 s after the runner had moved on; a new goal replanned
nothing, and the old rule (2 % of the whole grid changed) never fired on a map
that no longer changed (2 keyframes in 3349 frames).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from companion.mapping.planning_map import PlanningMap
from companion.planning.global_planner import GlobalConfig, GlobalPath, path_ahead

Array = npt.NDArray[np.float64]

REASONS = ("no-field", "target", "corridor", "period")
"""Why a cycle searched anew (``PlannerOutput.replan_reason``; "" when it did not)."""


def corridor_changed(
    old: PlanningMap,
    new: PlanningMap,
    path: GlobalPath,
    here_ne_m: tuple[float, float],
    cfg: GlobalConfig,
) -> bool:
    """Whether a cell within ``corridor_half_width_m`` of the path's next
    ``corridor_ahead_m`` metres changed from ``old`` to ``new`` (cost by more than
    ``change_tolerance``, or the obstacle flag). True when the grids differ (a rolling
    window moved: every cell is another); False for the same map object."""
    if old is new:
        return False
    if old.grid != new.grid:
        return True
    g, half = new.grid, cfg.corridor_half_width_m
    line = path_ahead(path, here_ne_m, cfg.corridor_ahead_m)
    # The corridor's bounding box in cells; only changed cells in it are measured.
    lo_i, lo_j, _ = g.cells(line[:, 0].min() - half, line[:, 1].min() - half)
    hi_i, hi_j, _ = g.cells(line[:, 0].max() + half, line[:, 1].max() + half)
    i0, i1 = max(0, int(lo_i)), min(g.rows, int(hi_i) + 1)
    j0, j1 = max(0, int(lo_j)), min(g.cols, int(hi_j) + 1)
    if i0 >= i1 or j0 >= j1:
        return False  # the corridor lies off the map
    window = (slice(i0, i1), slice(j0, j1))
    moved = np.abs(old.cost[window] - new.cost[window]) > cfg.change_tolerance
    ci, cj = np.nonzero(moved | (old.obstacles[window] != new.obstacles[window]))
    if len(ci) == 0:
        return False
    n, e = g.centre(ci + i0, cj + j0)
    return bool((_distance_to_polyline(np.column_stack([n, e]), line) <= half).any())


def _distance_to_polyline(points: Array, line: Array) -> Array:
    """Each point's distance (metres) to a polyline (M >= 1 vertices), both (., 2)."""
    if len(line) == 1:
        return np.asarray(np.hypot(*(points - line[0]).T), dtype=np.float64)
    a, ab = line[:-1], np.diff(line, axis=0)
    rel = points[:, None, :] - a[None, :, :]
    t = np.clip((rel * ab).sum(axis=2) / np.maximum((ab**2).sum(axis=1), 1e-12), 0.0, 1.0)
    gap = rel - t[:, :, None] * ab[None, :, :]
    return np.asarray(np.hypot(gap[..., 0], gap[..., 1]).min(axis=1), dtype=np.float64)


def maps_differ(old: PlanningMap, new: PlanningMap) -> bool:
    """Whether two maps differ in any cell (cost or obstacle), or in their grids."""
    if old is new:
        return False
    if old.grid != new.grid:
        return True
    return not (np.array_equal(old.cost, new.cost) and np.array_equal(old.obstacles, new.obstacles))


def replan_reason(
    planned_on: PlanningMap,
    last_plan_s: float,
    path: GlobalPath,
    pmap: PlanningMap,
    here_ne_m: tuple[float, float],
    now_s: float,
    cfg: GlobalConfig,
) -> str | None:
    """Whether a field planned on ``planned_on`` at ``last_plan_s`` (s), whose path from
    here is ``path``, must be searched again on ``pmap`` now: "corridor", "period", or
    None (keep it). The reasons before these, "no-field" and "target", are the
    planner's to see (it holds the target)."""
    if corridor_changed(planned_on, pmap, path, here_ne_m, cfg):
        return "corridor"
    if now_s - last_plan_s >= cfg.replan_period_s and maps_differ(planned_on, pmap):
        return "period"
    return None
