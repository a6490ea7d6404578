"""Tune the camera-only settings on worlds that are never reported.

Flies dwa and hierarchical (learned segmentation and gate, ``--prior none``) on
random worlds of seeds 2000.. (the reported random worlds are 1000..1029,
:data:`simtools.evaluation.suite.RANDOM_SEED_BASE`; the default worlds Baxall
and Singapore are reported too and are not flown here), for each variant of
the map and camera settings, and prints the avoided share per world and its
mean. A variant is ``name:key=value,key=value`` with keys ``tilt_deg``,
``prior_weight``, ``unseen`` (``seen-mean``/``prior``), ``seen_cells``,
``altitude_m``, ``view`` (the view critic's weight), ``disc`` (the exposure
discount, 1/s), ``k`` (the global planner's cost weight), ``margin`` (its cost
margin, metres).

    python bench/tune_camera_only.py --worlds 8 --size-m 120 \
        base:tilt_deg=0,unseen=prior mean:tilt_deg=0 tilt30:tilt_deg=30

The settings are applied by replacing the lockstep evaluation's map
configuration and camera for the run (the code's defaults are what a variant
without keys flies).
"""

from __future__ import annotations

import argparse
import math
import statistics
from dataclasses import replace
from pathlib import Path
from typing import Any

from companion.mapping.config import CostMapConfig
from simtools.evaluation import lockstep
from simtools.evaluation.lockstep import FlightSetup, fly
from simtools.evaluation.suite import Row, Site, draw_trajectories, load_models

TUNE_SEED_BASE = 2000
ORIGINAL_PLANNER_CONFIG = lockstep.eval_planner_config


def tuning_site(index: int, size_m: float) -> Site:
    from sitl_mock.worldgen import generate

    seed = TUNE_SEED_BASE + index
    world = generate("random", seed, size_m)
    start, goal = (10.0, 10.0), (size_m - 10.0, size_m - 10.0)
    return Site(f"tune-{seed}", world, start, goal, lockstep.flight_bound(world, start, goal), True)


def parse_variant(text: str) -> tuple[str, dict[str, str]]:
    name, _, rest = text.partition(":")
    keys = dict(kv.split("=", 1) for kv in rest.split(",") if kv)
    return name, keys


def apply(keys: dict[str, str], models: Any) -> tuple[Any, dict[str, Any]]:
    cm: dict[str, Any] = {}
    if "prior_weight" in keys:
        cm["prior_weight"] = float(keys["prior_weight"])
    if "unseen" in keys:
        cm["unseen_cost"] = keys["unseen"]
    if "seen_cells" in keys:
        cm["seen_mean_cells"] = float(keys["seen_cells"])
    lockstep.CostMapConfig = lambda: CostMapConfig(**cm)  # type: ignore[misc,assignment]
    base_config = ORIGINAL_PLANNER_CONFIG

    def planner_config(mission: Any, setup: Any, camera: Any = None) -> Any:
        cfg = base_config(mission, setup, camera)
        if "view" in keys:
            weights = replace(cfg.local.critic_weights, view=float(keys["view"]))
            cfg = replace(cfg, dwa=replace(cfg.dwa, weights=weights))
        if "k" in keys:
            glob = replace(cfg.global_planner, cost_weight=float(keys["k"]))
            cfg = replace(cfg, global_planner=glob)
        if "margin" in keys:
            glob = replace(cfg.global_planner, cost_margin_m=float(keys["margin"]))
            cfg = replace(cfg, global_planner=glob)
        if "disc" in keys:
            disc = float(keys["disc"])
            cfg = replace(cfg, dwa=replace(cfg.dwa, discount_per_s=disc), field_discount_per_s=disc)
        return cfg

    lockstep.eval_planner_config = planner_config  # type: ignore[assignment]
    camera = models.camera
    if "tilt_deg" in keys:
        camera = replace(camera, mount_pitch_rad=math.radians(float(keys["tilt_deg"])))
    setup_keys: dict[str, Any] = {}
    if "altitude_m" in keys:
        setup_keys["altitude_m"] = float(keys["altitude_m"])
    return replace(models, camera=camera), setup_keys


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("variants", nargs="+")
    ap.add_argument("--worlds", type=int, default=8)
    ap.add_argument("--first", type=int, default=0)
    ap.add_argument("--size-m", type=float, default=120.0)
    ap.add_argument("--segmentation", default="learned")
    ap.add_argument("--gate", default="learned")
    ap.add_argument("--draw", type=Path, default=None, help="folder for trajectory figures")
    args = ap.parse_args()
    base_models = load_models()
    sites = [tuning_site(args.first + i, args.size_m) for i in range(args.worlds)]
    for text in args.variants:
        name, keys = parse_variant(text)
        models, setup_keys = apply(keys, base_models)
        shares, unrel, reached = [], [], 0
        for site in sites:
            out = {}
            for planner in ("dwa", "hierarchical"):
                setup = FlightSetup(
                    site.start_ne_m,
                    site.goal_ne_m,
                    planner=planner,
                    segmentation=args.segmentation,
                    gate=lockstep.GatePolicy(args.gate),
                    **setup_keys,
                )
                out[planner] = fly(site.world, setup, models)
            if args.draw is not None:
                args.draw.mkdir(parents=True, exist_ok=True)
                rows = [Row(name, site, r, None) for r in out.values()]
                for path in draw_trajectories(rows, args.draw):
                    path.rename(path.with_name(f"{name}-{path.name}"))
            h_r, d_r = out["hierarchical"], out["dwa"]
            d = out["dwa"].score.unreliable_m
            h = out["hierarchical"].score.unreliable_m
            b = site.bound.unreliable_m
            share = (d - h) / (d - b) if d - b > 1.0 else float("nan")
            if not math.isnan(share):
                shares.append(share)
            unrel.append(h)
            reached += out["hierarchical"].reached_true
            print(
                f"  {name} {site.name}: dwa {d:.1f} hier {h:.1f} bound {b:.1f} share {share:.2f}"
                f" flight {h_r.score.flight_m:.0f}/{d_r.score.flight_m:.0f}"
                f" goal_err {h_r.goal_error_m:.1f}/{d_r.goal_error_m:.1f}"
                f" rms {h_r.score.rms_error_m:.2f}/{d_r.score.rms_error_m:.2f}",
                flush=True,
            )
        mean = statistics.mean(shares) if shares else float("nan")
        print(f"{name}: mean share {mean:.3f} over {len(shares)} reached {reached}/{len(sites)}")


if __name__ == "__main__":
    main()
