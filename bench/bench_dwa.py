"""DWA cycle time: vectorised NumPy against a loop-based PythonRobotics-style planner.

Both score the same 1000 (v, w) samples x 30 steps with the same critics
(progress, exposure, heading, clearance, speed) on the cost maps of the
default worlds (or a synthetic map when no world is available), in this
process, one after the other: once with progress as distance to the goal
(semantic-dwa) and once along the global planner's cost-to-go field
(hierarchical). Prints medians, the ratio and whether both chose the same
sample. Target: a vectorised cycle within 2 ms. A last row per map times the
vectorised cycle with the lookahead that semantic-dwa flies without a field
(``DwaConfig.lookahead_m``; the reference has none, so no comparison).

    .venv/bin/python bench/bench_dwa.py [--repeats 30]
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from companion.core.grid import GridSpec
from companion.mapping.config import CostMapConfig
from companion.mapping.costs import get_profile
from companion.mapping.inflation import planning_map_from_cost
from companion.mapping.planning_map import PlanningMap
from companion.planning.dwa import dynamic_window, plan, sample_controls
from companion.planning.dwa_reference import plan_loop
from companion.planning.dwa_types import DwaConfig, DwaState
from companion.planning.global_planner import GlobalConfig, cost_to_go

WORLDS = Path(__file__).resolve().parents[1] / "sitl_mock" / "worlds"


def maps() -> list[tuple[str, PlanningMap]]:
    out = []
    try:
        from companion.core.sitemap import load_world
        from simtools.offline import site_planning_map

        for folder in sorted(WORLDS.glob("*/world.yaml")):
            world = load_world(folder.parent)
            out.append(
                (
                    world.name,
                    site_planning_map(
                        world,
                        get_profile(world.preset)
                        if world.preset in ("baxall", "singapore")
                        else get_profile("default"),
                        CostMapConfig(),
                    ),
                )
            )
    except Exception as exc:  # no worlds checked in yet: say so and use a synthetic map
        print(f"(default worlds unavailable: {exc})")
    if not out:
        rng = np.random.default_rng(0)
        grid = GridSpec(0, 0, 0.5, 400, 400)
        cost = rng.random((400, 400)).astype(np.float32)
        out.append(
            (
                "synthetic",
                planning_map_from_cost(
                    grid,
                    cost,
                    np.zeros((400, 400), bool),
                    None,
                    get_profile("default"),
                    CostMapConfig(),
                ),
            )
        )
    return out


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeats", type=int, default=30)
    args = parser.parse_args()
    # The loop reference has no lookahead: compared without it, then the lookahead
    # (semantic-dwa's default without a field) timed on its own row.
    look = DwaConfig(samples=1000, horizon_steps=30)
    cfg = replace(look, lookahead_m=0.0)
    header = "| map | progress | samples x steps | vectorised ms | loop ms | ratio | same choice |"
    print(header)
    print("|---|---|---|---|---|---|---|")
    for name, pmap in maps():
        g = pmap.grid
        state = DwaState(
            g.rows * g.resolution_m / 2, g.cols * g.resolution_m / 2, math.radians(30), 2.0, 0.1
        )
        target = (g.rows * g.resolution_m * 0.9, g.cols * g.resolution_m * 0.8)
        v, w = sample_controls(dynamic_window(state, cfg), cfg.samples)
        for label, field in (
            ("distance", None),
            ("field", cost_to_go(pmap, target, GlobalConfig())),
        ):
            fast, slow = [], []
            decision = plan(state, pmap, target, cfg, field=field)
            for _ in range(3):
                plan(state, pmap, target, cfg, field=field)
            for _ in range(args.repeats):
                t0 = time.perf_counter()
                decision = plan(state, pmap, target, cfg, field=field)
                fast.append(time.perf_counter() - t0)
            for _ in range(max(3, args.repeats // 10)):
                t0 = time.perf_counter()
                best, _ = plan_loop(state, pmap, target, cfg, v, w, target, field)
                slow.append(time.perf_counter() - t0)
            f, s = statistics.median(fast) * 1e3, statistics.median(slow) * 1e3
            print(
                f"| {name} | {label} | {len(v)} x {cfg.horizon_steps} | {f:.2f} | {s:.1f} "
                f"| {s / f:.0f}x | {best == decision.chosen_index} |"
            )
        times = []
        plan(state, pmap, target, look)
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            plan(state, pmap, target, look)
            times.append(time.perf_counter() - t0)
        ms = statistics.median(times) * 1e3
        print(
            f"| {name} | distance + {look.lookahead_m:.0f} m lookahead | {len(v)} x "
            f"{cfg.horizon_steps} | {ms:.2f} | | | |"
        )


if __name__ == "__main__":
    main()
