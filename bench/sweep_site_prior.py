"""The saved-map prior's weight W, measured: second flights from a first flight's map.

For each world and seed: a dwa flight and a hierarchical flight with prior none (the
first flight; learned segmentation and gate, the app's defaults), the latter's final
map saved and loaded as ``companion run --site-map`` does, then the hierarchical flight
again from it with the prior capped at W observations per cell, for each W. Prints
each second flight's avoided share ((dwa - flight) / (dwa - bound)) and the mean per W.
On worlds and seeds the results do not report (Baxall seed 3; random worlds of seeds
2000..2002, the reported ones being 1000..1029), so that W is not tuned on them.

    .venv/bin/python bench/sweep_site_prior.py baxall:3 random-2000:0 random-2001:0 random-2002:0
"""

from __future__ import annotations

import argparse
import math
import statistics
import tempfile
from dataclasses import replace
from pathlib import Path

from companion.mapping.site_map import load_site_map, save_site_map
from companion.planning.bound import avoided_share
from simtools.evaluation.lockstep import FlightSetup, flight_bound, fly
from simtools.evaluation.suite import Site, load_models, named_site
from sitl_mock.worldgen import generate

WEIGHTS = (0.5, 1.0, 2.0, 4.0, 8.0)
RANDOM_SIZE_M = 80.0


def site_of(name: str) -> Site:
    """``baxall``/``singapore``/a folder, or ``random-SEED`` (80 m, corner to corner)."""
    if not name.startswith("random-"):
        return named_site(name)
    world = generate("random", int(name.split("-", 1)[1]), RANDOM_SIZE_M)
    start, goal = (10.0, 10.0), (RANDOM_SIZE_M - 10.0, RANDOM_SIZE_M - 10.0)
    return Site(name, world, start, goal, flight_bound(world, start, goal), True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("flights", nargs="+", help="WORLD:SEED, e.g. baxall:3 random-2000:0")
    args = parser.parse_args()
    models = load_models()
    shares: dict[float, list[float]] = {w: [] for w in WEIGHTS}
    with tempfile.TemporaryDirectory() as tmp:
        for spec in args.flights:
            name, seed = spec.rsplit(":", 1)
            site = site_of(name)
            base = FlightSetup(site.start_ne_m, site.goal_ne_m, seed=int(seed), prior="none")
            dwa = fly(site.world, replace(base, planner="dwa"), models)
            first = fly(site.world, base, models)
            assert first.final_map is not None
            path = Path(tmp) / f"{name}-{seed}.npz"
            save_site_map(path, first.final_map)
            saved = load_site_map(path)
            bound = site.bound.unreliable_m
            d = dwa.score.unreliable_m
            print(
                f"{spec}: bound {bound:.1f} m, dwa {d:.1f} m, first flight "
                f"{first.score.unreliable_m:.1f} m "
                f"(avoided {avoided_share(d, first.score.unreliable_m, bound):.2f})",
                flush=True,
            )
            for w in WEIGHTS:
                setup = replace(base, prior="saved", saved_weight=w)
                y = fly(site.world, setup, models, prior_map=saved)
                a = avoided_share(d, y.score.unreliable_m, bound)
                shares[w].append(a)
                print(
                    f"  W={w:g}: unreliable {y.score.unreliable_m:.1f} m, flight "
                    f"{y.score.flight_m:.1f} m, avoided {a:.2f}, reached (true) "
                    f"{str(y.reached_true).lower()}",
                    flush=True,
                )
    for w in WEIGHTS:
        xs = [x for x in shares[w] if not math.isnan(x)]
        mean = statistics.fmean(xs) if xs else math.nan
        print(f"W={w:g}: mean avoided {mean:.2f} ({', '.join(f'{x:.2f}' for x in shares[w])})")


if __name__ == "__main__":
    main()
