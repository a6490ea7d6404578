"""What a recovery reads off the map: straight rays and path samples, no search.

The recovery state machine (:mod:`companion.planning.recovery`) asks the map
four questions, each answered here by sampling along straight lines or along
the global path every half metre:

* :func:`costly_ahead` – does the path cross costly ground next (commit at once)?
* :func:`straight_cost` – what would the straight line to the goal cost (may a
  recovery of a kind without a field end)?
* :func:`back_off_point` – where, on the recent trail, is a point to back off to?
* :func:`line_blocked`, :func:`detour_point` and :func:`next_detour` – is an
  obstacle across the line to the goal, and which straight ray goes round it (as a
  bug algorithm follows an edge, one side then the other)?

All positions are (north, east) metres in the map frame; angles are radians,
anticlockwise seen from above with north up and east right.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from companion.mapping.planning_map import PlanningMap, sample, sample_clearance_cost
from companion.planning.global_planner import GlobalPath, lookahead_point
from companion.planning.recovery_config import RecoveryConfig

Point = tuple[float, float]
Trail = tuple[tuple[float, float, float], ...]
"""Recent positions of the vehicle: (time s, north m, east m), oldest first."""

STEP_M = 0.5
"""The sample spacing of every ray and path reading, metres."""


def costly_ahead(
    path: GlobalPath,
    here: Point,
    pmap: PlanningMap,
    ahead_m: float,
    min_m: float,
    above_cost: float,
) -> bool:
    """Whether at least ``min_m`` of the path's next ``ahead_m`` metres lie on ground
    costlier than ``above_cost`` (a path that only grazes the corner of costly ground,
    as through a gap, does not count)."""
    steps = max(1, math.ceil(ahead_m / STEP_M))
    pts = np.array([lookahead_point(path, here, STEP_M * (i + 1)) for i in range(steps)])
    cost = sample(pmap.grid, pmap.cost, pts[:, 0], pts[:, 1], 1.0)
    return bool(STEP_M * np.count_nonzero(cost > above_cost) >= min_m)


def straight_cost(pmap: PlanningMap, here: Point, goal: Point, k: float) -> float:
    """Cost-metres of the straight line from here to the goal, 1 + k cost a metre (the
    global planner's price), sampled every half metre."""
    dist = math.hypot(goal[0] - here[0], goal[1] - here[1])
    n = max(1, math.ceil(dist / STEP_M))
    s = (np.arange(n) + 0.5) / n
    cost = sample(
        pmap.grid,
        pmap.cost,
        here[0] + s * (goal[0] - here[0]),
        here[1] + s * (goal[1] - here[1]),
        1.0,
    )
    return float(dist * np.mean(1.0 + k * cost))


def back_off_point(trail: Trail, here: Point, back_off_m: float) -> Point:
    """The most recent trail point at least ``back_off_m`` from here (else the oldest;
    here when the trail is empty)."""
    for _, n, e in reversed(trail):
        if math.hypot(n - here[0], e - here[1]) >= back_off_m:
            return n, e
    return (trail[0][1], trail[0][2]) if trail else here


def free_run_m(
    pmap: PlanningMap,
    here: Point,
    bearing_rad: npt.NDArray[np.float64],
    reach_m: float,
    margin_m: float = 0.0,
) -> npt.NDArray[np.float64]:
    """How far (metres, up to ``reach_m``) straight rays from here at these bearings
    stay ``margin_m`` out of the inflated zone and on the map."""
    s = STEP_M * np.arange(1, math.ceil(reach_m / STEP_M) + 1)
    pn = here[0] + np.cos(bearing_rad)[:, None] * s
    pe = here[1] + np.sin(bearing_rad)[:, None] * s
    clear, _ = sample_clearance_cost(pmap, pn, pe)
    blocked = clear < pmap.inflation_m + margin_m
    first = np.where(blocked.any(axis=1), blocked.argmax(axis=1), len(s))
    return np.asarray(STEP_M * first, dtype=np.float64)


def line_blocked(
    pmap: PlanningMap,
    here: Point,
    goal: Point,
    short_m: float = 0.0,
    margin_m: float = 0.0,
) -> bool:
    """Whether the straight line to the goal, but its last ``short_m`` metres, comes
    within ``margin_m`` of the inflated zone. False when the goal itself lies that
    close to the zone or inside it: every line to it is blocked, and no way round
    reaches it."""
    dist = math.hypot(goal[0] - here[0], goal[1] - here[1]) - short_m
    goal_clear, _ = sample_clearance_cost(pmap, np.array([goal[0]]), np.array([goal[1]]))
    if dist <= 0 or float(goal_clear[0]) < pmap.inflation_m + margin_m:
        return False
    bearing = math.atan2(goal[1] - here[1], goal[0] - here[0])
    return float(free_run_m(pmap, here, np.array([bearing]), dist, margin_m)[0]) < dist


def detour_point(
    pmap: PlanningMap,
    here: Point,
    goal: Point,
    side: int,
    cfg: RecoveryConfig,
) -> Point | None:
    """A way round the obstacle that blocks the straight line to the goal, no search.

    Rays of ``detour_m`` at ``detour_angles_rad`` from the goal's bearing, to the left
    (``side`` +1) or right (-1), tried in that order. The first that is free of the
    inflated zone all along and from whose end the straight line toward the goal
    runs free (``detour_margin_m`` off the zone) to the goal, or ``detour_m`` farther
    than it does from here; failing that, the first free one (on along the obstacle's
    edge, as a bug algorithm goes). Its end, metres; None when no ray is free. The
    rays read obstacles only, not cost: the ground round a tall building is its GPS
    shadow, which a way round must cross.
    """
    dist = math.hypot(goal[0] - here[0], goal[1] - here[1])
    bearing = math.atan2(goal[1] - here[1], goal[0] - here[0])
    reach = min(dist, cfg.detour_m)
    angles = bearing - side * np.asarray(cfg.detour_angles_rad)
    free = free_run_m(pmap, here, angles, reach)
    # Sight with the margin a chained detour asks for (line_blocked's): an end that
    # only grazes past the edge does not count as seeing the goal.
    margin = cfg.detour_margin_m
    seen_here = float(free_run_m(pmap, here, np.array([bearing]), dist, margin)[0])
    along: Point | None = None
    for angle, run in zip(angles, free, strict=True):
        if run < reach:
            continue
        end = (here[0] + reach * math.cos(angle), here[1] + reach * math.sin(angle))
        to_goal = math.hypot(goal[0] - end[0], goal[1] - end[1])
        toward = math.atan2(goal[1] - end[1], goal[0] - end[0])
        seen = float(free_run_m(pmap, end, np.array([toward]), to_goal, margin)[0])
        if seen >= to_goal or seen > seen_here + cfg.detour_m:
            return end
        along = along or end  # no view yet: on along the edge, the next detour goes on
    return along


def detour_side(index: int, cfg: RecoveryConfig) -> int:
    """The side of a recovery's ``index``-th detour (0-based): left (+1) for the first
    ``detours_max``, then right (-1) for as many, and so on."""
    return 1 if (index // cfg.detours_max) % 2 == 0 else -1


def next_detour(
    pmap: PlanningMap,
    here: Point,
    goal: Point,
    detours: int,
    cfg: RecoveryConfig,
    short_m: float,
    margin_m: float,
) -> Point | None:
    """The next detour of a recovery that has flown ``detours`` of them (metres), if the
    line to the goal but its last ``short_m`` is blocked (:func:`line_blocked` with
    ``margin_m``) and not both sides were tried yet; else None."""
    if detours >= 2 * cfg.detours_max or not line_blocked(pmap, here, goal, short_m, margin_m):
        return None
    return detour_point(pmap, here, goal, detour_side(detours, cfg), cfg)
