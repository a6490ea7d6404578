"""Lockstep evaluation speed: simulated seconds per wall second, learned segmentation.

Flies the Baxall route (10,10 -> 150,150) with hierarchical, the learned gate and
learned segmentation (ONNX Runtime, one thread), as ``companion eval flights``
does, and prints the ratio beside the >= 10x target, with where the time went
(segmentation per keyframe, planner cycle). Baseline in the same run: the same
flight with oracle segmentation (no network), which shows what the network costs.

    .venv/bin/python bench/bench_eval.py
"""

from __future__ import annotations

import statistics

from simtools.evaluation.lockstep import FlightSetup, fly
from simtools.evaluation.suite import load_models, named_site

TARGET = 10.0


def main() -> None:
    site = named_site("baxall")
    models = load_models()
    print(
        "| segmentation | simulated s | wall s | ratio | keyframes | segment ms p50 "
        "| planner cycle ms p50 |"
    )
    print("|---|---|---|---|---|---|---|")
    ratios = {}
    for segmentation in ("learned", "oracle"):
        setup = FlightSetup(
            site.start_ne_m,
            site.goal_ne_m,
            planner="hierarchical",
            prior="site",
            segmentation=segmentation,
        )
        r = fly(site.world, setup, models)
        ratio = r.score.duration_s / r.wall_s
        ratios[segmentation] = ratio
        seg = statistics.median(r.segment_ms) if r.segment_ms else float("nan")
        print(
            f"| {segmentation} | {r.score.duration_s:.1f} | {r.wall_s:.1f} | {ratio:.1f}x "
            f"| {r.keyframes}/{r.frames} | {seg:.1f} | {statistics.median(r.cycle_ms):.2f} |"
        )
    met = "met" if ratios["learned"] >= TARGET else "NOT met"
    print(f"ratio={ratios['learned']:.1f} (learned segmentation; target >= {TARGET:g}x: {met})")


if __name__ == "__main__":
    main()
