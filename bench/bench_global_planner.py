"""Global replan time: one compiled Dijkstra from the goal (scikit-image MCP_Geometric).

On the cost maps of the default worlds (the 400 m Singapore map at 0.5 m is the
target case: <= 20 ms a replan), times, median of ``--repeats`` in this process:

* ``search``: the cost-to-go field from the goal over the whole coarsened map;
* ``replan``: what the planner does when the map changed by more than its share:
  coarsen the new map, search, and read the path from the vehicle (a traceback);
* ``traceback``: a path from another start off the same field (no new search).

    .venv/bin/python bench/bench_global_planner.py [--repeats 30]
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
from companion.planning.global_planner import GlobalConfig, cost_to_go, path_from, plan_path
from simtools.offline import prepare_site

WORLDS = Path(__file__).resolve().parents[1] / "sitl_mock" / "worlds"


def median_ms(fn: Callable[[], object], repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeats", type=int, default=30)
    args = parser.parse_args()
    cfg = GlobalConfig()
    print("| map | grid | search cells | search ms | replan ms | traceback ms |")
    print("|---|---|---|---|---|---|")
    for folder in sorted(WORLDS.glob("*/world.yaml")):
        world = load_world(folder.parent)
        pmap = prepare_site(world, "default").pmap
        size = world.size_north_m
        start, goal = (0.05 * size, 0.05 * size), (0.75 * size, 0.8 * size)
        field = cost_to_go(pmap, goal, cfg)
        assert field is not None
        # A changed map each time (a fresh object, so nothing cached is reused).
        changed = partial(
            lambda pm, a, b: plan_path(replace(pm, cost=np.array(pm.cost)), a, b, cfg)
        )
        search = median_ms(partial(cost_to_go, pmap, goal, cfg), args.repeats)
        full = median_ms(partial(changed, pmap, start, goal), args.repeats)
        trace = median_ms(partial(path_from, field, start), args.repeats)
        g = field.grid
        print(
            f"| {world.name} | {pmap.grid.rows}x{pmap.grid.cols} at {pmap.grid.resolution_m} m "
            f"| {g.rows}x{g.cols} at {g.resolution_m:g} m "
            f"| {search:.1f} | {full:.1f} | {trace:.2f} |"
        )


if __name__ == "__main__":
    main()
