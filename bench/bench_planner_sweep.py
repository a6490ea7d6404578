"""The planners over seeded random worlds, against the lower bound (issue 11).

For each seed N (0..--worlds-1): ``sitl_mock.worldgen.generate("random", N, size)``
(the same world as ``sitl-mock world generate --preset random --seed N``), a
side of 120, 140 or 160 m by the seed, and one start/goal pair drawn from
``numpy.random.default_rng(N)``: start in the south-west quarter, goal in the
north-east quarter, neither inside an obstacle. Flies dwa, semantic-dwa and
hierarchical (``companion plan``'s defaults, cost profile ``default``), semantic-dwa
alone (``--local-recovery``: no global path) and the
lower bound, and prints per world and the means:
unreliable metres, flight over the straight line, and the avoided share
(dwa - planner) / (dwa - bound); worlds where dwa is already at the bound
(nothing avoidable) are left out of the mean share and counted.

    .venv/bin/python bench/bench_planner_sweep.py [--worlds 30]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
import numpy.typing as npt

from companion.planning.planner import PlannerConfig, RecoveryConfig
from simtools.offline import evaluate, prepare_site
from sitl_mock.worldgen import generate

KINDS = ("semantic-dwa", "semantic-dwa-alone", "hierarchical")
"""semantic-dwa recovers along a global path; semantic-dwa-alone is the same kind with
``RecoveryConfig(global_path=False)``: no global search anywhere (``--local-recovery``)."""
LOCAL = PlannerConfig(recovery=RecoveryConfig(global_path=False))


def pair(
    seed: int, size_m: float, obstacles: npt.NDArray[np.bool_], res_m: float
) -> tuple[tuple[float, float], tuple[float, float]]:
    """A start in the south-west quarter and a goal in the north-east one, off obstacles."""
    rng = np.random.default_rng(seed)
    out = []
    for lo in (0.05, 0.7):
        while True:
            p = rng.uniform(lo * size_m, (lo + 0.25) * size_m, 2)
            if not obstacles[int(p[0] / res_m), int(p[1] / res_m)]:
                out.append((round(float(p[0]), 1), round(float(p[1]), 1)))
                break
    return out[0], out[1]


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--worlds", type=int, default=30)
    parser.add_argument("--first-seed", type=int, default=0)
    args = parser.parse_args()
    print(
        "| seed | preset | size m | start | goal | bound U m | dwa U m "
        "| semantic-dwa U m (F/straight) | semantic-dwa alone U m (F/straight) "
        "| hierarchical U m (F/straight) | avoided s-dwa / alone / hier |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    shares: dict[str, list[float]] = {k: [] for k in KINDS}
    ratio: dict[str, list[float]] = {k: [] for k in ("dwa", *KINDS)}
    unrel: dict[str, list[float]] = {k: [] for k in ("bound", "dwa", *KINDS)}
    unreached: list[str] = []
    nothing_avoidable = 0
    t0 = time.perf_counter()
    for seed in range(args.first_seed, args.first_seed + args.worlds):
        size = 120.0 + 20.0 * (seed % 3)
        world = generate("random", seed, size)
        site = prepare_site(world, "default")
        start, goal = pair(seed, size, site.pmap.obstacles, site.pmap.grid.resolution_m)
        reports = {}
        dwa = None
        for kind in KINDS:
            if kind == "semantic-dwa-alone":
                r = evaluate(site, start, goal, "semantic-dwa", 300.0, dwa=dwa, config=LOCAL)
            else:
                r = evaluate(site, start, goal, kind, max_time_s=300.0, dwa=dwa)
            dwa, reports[kind] = r.dwa, r
        r0 = reports[KINDS[0]]
        unrel["bound"].append(r0.bound.unreliable_m)
        unrel["dwa"].append(r0.dwa.unreliable_m)
        ratio["dwa"].append(r0.dwa.flight_m / r0.straight_m)
        if not r0.dwa.reached:
            unreached.append(f"{seed}:dwa")
        for kind, r in reports.items():
            unrel[kind].append(r.flight.unreliable_m)
            ratio[kind].append(r.flight.flight_m / r.straight_m)
            if not r.flight.reached:
                unreached.append(f"{seed}:{kind}")
            if not math.isnan(r.avoided):
                shares[kind].append(r.avoided)
        if math.isnan(r0.avoided):
            nothing_avoidable += 1
        cells = " | ".join(
            f"{reports[k].flight.unreliable_m:.1f} "
            f"({reports[k].flight.flight_m / r0.straight_m:.2f}x)"
            + ("" if reports[k].flight.reached else " NOT REACHED")
            for k in KINDS
        )
        avoided = " / ".join(f"{reports[k].avoided:.2f}" for k in KINDS)
        print(
            f"| {seed} | {world.preset} | {size:.0f} | {start[0]:.0f},{start[1]:.0f} "
            f"| {goal[0]:.0f},{goal[1]:.0f} | {r0.bound.unreliable_m:.1f} "
            f"| {r0.dwa.unreliable_m:.1f} | {cells} | {avoided} |",
            flush=True,
        )
    print()
    n = args.worlds
    print(
        f"worlds={n} seeds={args.first_seed}..{args.first_seed + n - 1} "
        f"wall_s={time.perf_counter() - t0:.0f}"
    )
    print("mean unreliable_m: " + " ".join(f"{k}={np.mean(v):.1f}" for k, v in unrel.items()))
    print("mean flight/straight: " + " ".join(f"{k}={np.mean(v):.2f}" for k, v in ratio.items()))
    for kind in KINDS:
        print(
            f"{kind}: mean avoided={np.mean(shares[kind]):.2f} "
            f"(median {np.median(shares[kind]):.2f}, min {np.min(shares[kind]):.2f}, "
            f"over {len(shares[kind])} worlds; {nothing_avoidable} with nothing avoidable)"
        )
    print(f"reached: all={not unreached}" + (f" missed={','.join(unreached)}" if unreached else ""))


if __name__ == "__main__":
    main()
