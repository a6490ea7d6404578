"""Global replan time: one compiled Dijkstra from the goal (scikit-image MCP_Geometric).

On the cost maps of the default worlds (the 400 m Singapore map at 0.5 m is the
target case: <= 20 ms a replan), times, median of ``--repeats`` in this process,
measured with ``--clock`` (``cpu``: this process's CPU time, ``time.process_time``,
which a shared machine's load does not inflate; ``wall``: ``time.perf_counter``):

* ``search``: the cost-to-go field from the goal over the whole coarsened map;
* ``baseline replan``: what the planner did on a new map before issue 21's rule:
  the share of the whole grid changed, then coarsen, search, and the path from
  the vehicle (a traceback);
* ``replan``: the planner's global step (``planner.step``'s ``global_s``) on a
  new map with one cell changed on the path ahead: the traceback off the kept
  field, the corridor check that finds the change, the search and the path;
* ``kept``: the same step on a new map changed outside the corridor (before the
  period): the checks and the traceback, no search;
* ``traceback``: a path from another start off the same field (no new search).

    .venv/bin/python bench/bench_global_planner.py [--repeats 30] [--clock cpu|wall]
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from dataclasses import replace
from functools import partial
from pathlib import Path

import numpy as np

from companion.core.sitemap import load_world
from companion.mapping.planning_map import PlanningMap, map_changed_fraction
from companion.planning.dwa_types import DwaState
from companion.planning.global_planner import (
    GlobalConfig,
    cost_to_go,
    lookahead_point,
    path_from,
    plan_path,
)
from companion.planning.planner import PlannerConfig, PlannerInputs, PlannerState, step
from simtools.offline import prepare_site

WORLDS = Path(__file__).resolve().parents[1] / "sitl_mock" / "worlds"


CLOCKS: dict[str, Callable[[], float]] = {"cpu": time.process_time, "wall": time.perf_counter}


def median_ms(fn: Callable[[], object], repeats: int, clock: Callable[[], float]) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = clock()
        fn()
        times.append(clock() - t0)
    return statistics.median(times) * 1e3


def with_cell_raised(pmap: PlanningMap, point_ne_m: tuple[float, float]) -> PlanningMap:
    """A fresh map object (nothing cached is reused) with one cell's cost raised by 0.5."""
    cost = np.array(pmap.cost)
    i, j, _ = pmap.grid.cells(point_ne_m[0], point_ne_m[1])
    cost[int(i), int(j)] = min(1.0, float(cost[int(i), int(j)]) + 0.5)
    return replace(pmap, cost=cost)


def step_global_ms(
    state: PlannerState,
    pmap: PlanningMap,
    changed_at: tuple[float, float],
    start: tuple[float, float],
    goal: tuple[float, float],
    cfg: PlannerConfig,
    reason: str,
    repeats: int,
    clock: Callable[[], float],
) -> float:
    """Median ``global_s`` (ms) of one planner cycle from ``state`` on a fresh map with a
    cell changed at ``changed_at``, checked to have replanned for ``reason`` ("" none)."""
    times = []
    vehicle = DwaState(start[0], start[1], 0.0, 0.0)
    for _ in range(repeats + 1):
        new = with_cell_raised(pmap, changed_at)
        out = step(state, PlannerInputs(vehicle, new, goal, 0.1), cfg, clock=clock)
        assert out.replan_reason == reason, (out.replan_reason, reason)
        times.append(out.global_s)
    return statistics.median(times[1:]) * 1e3


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--clock", choices=sorted(CLOCKS), default="cpu")
    args = parser.parse_args()
    clock = CLOCKS[args.clock]
    cfg = GlobalConfig()
    planner = PlannerConfig(kind="hierarchical", global_planner=cfg, adapt_budget=False)
    print(
        "| map | grid | search cells | search ms | baseline replan ms | replan ms "
        "| kept ms | traceback ms |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for folder in sorted(WORLDS.glob("*/world.yaml")):
        world = load_world(folder.parent)
        pmap = prepare_site(world, "default").pmap
        size = world.size_north_m
        start, goal = (0.05 * size, 0.05 * size), (0.75 * size, 0.8 * size)
        field = cost_to_go(pmap, goal, cfg)
        assert field is not None

        def baseline(
            pm: PlanningMap = pmap,
            a: tuple[float, float] = start,
            b: tuple[float, float] = goal,
        ) -> object:
            new = with_cell_raised(pm, a)
            map_changed_fraction(pm, new)
            return plan_path(new, a, b, cfg)

        search = median_ms(partial(cost_to_go, pmap, goal, cfg), args.repeats, clock)
        before = median_ms(baseline, args.repeats, clock)
        first = PlannerInputs(DwaState(*start, 0.0), pmap, goal, 0.0)
        planned = step(PlannerState(), first, planner)
        path = planned.state.path
        assert path is not None and path.found
        ahead = lookahead_point(path, start, 20.0)  # on the path, 20 m ahead
        far = (0.95 * size, 0.05 * size)  # a corner away from the route
        timed = partial(step_global_ms, planned.state, pmap, start=start, goal=goal)
        now = timed(ahead, cfg=planner, reason="corridor", repeats=args.repeats, clock=clock)
        kept = timed(far, cfg=planner, reason="", repeats=args.repeats, clock=clock)
        trace = median_ms(partial(path_from, field, start), args.repeats, clock)
        g = field.grid
        print(
            f"| {world.name} | {pmap.grid.rows}x{pmap.grid.cols} at {pmap.grid.resolution_m} m "
            f"| {g.rows}x{g.cols} at {g.resolution_m:g} m "
            f"| {search:.1f} | {before:.1f} | {now:.1f} | {kept:.1f} | {trace:.2f} |"
        )


if __name__ == "__main__":
    main()
