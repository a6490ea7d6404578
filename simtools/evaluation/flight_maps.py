"""A lockstep flight's map before take-off and after landing, as the app makes them.

Before: the mission's static layer, then the prior the setup names (``site``: the
world's TRUE labels, :func:`~companion.runtime.mission_setup.seed_with_world`;
``saved``: a saved map's evidence, :func:`~companion.mapping.site_prior.add_prior`),
then, when the setup knows the site's building heights, the structures within the
margin of the altitude as static obstacles
(:func:`~companion.runtime.mission_setup.with_height_obstacles`). After: what the
camera added, as a :class:`~companion.mapping.site_map.SiteMap` in the flight's NED
frame, its origin the start's latitude and longitude on the world.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from companion.core.geodesy import ned_to_geodetic
from companion.core.sitemap import World
from companion.mapping.config import CostMapConfig
from companion.mapping.costs import CostProfile
from companion.mapping.fusion import CostMap
from companion.mapping.site_map import SiteMap, site_map_of
from companion.mapping.site_prior import PRIOR_WEIGHT, add_prior, frame_offset_ne_m, own_evidence
from companion.mapping.static import heights_at_cells
from companion.runtime.mission_setup import seed_with_world, with_height_obstacles
from simtools.evaluation.choices import PRIORS


@dataclass(frozen=True)
class StartMap:
    """The map a flight takes off with, its frame's origin (lat, lon degrees) and the
    heights it knows per cell (metres, NaN unknown; None: none)."""

    cmap: CostMap
    origin: tuple[float, float]
    heights_m: npt.NDArray[np.float32] | None


def origin_of(world: World, home_ne_m: tuple[float, float]) -> tuple[float, float]:
    """Latitude and longitude (degrees) of world metres ``home_ne_m``: the flight frame's
    origin (the world's own origin is its south-west corner)."""
    lat, lon, _ = ned_to_geodetic(
        home_ne_m[0], home_ne_m[1], 0.0, world.origin_lat_deg, world.origin_lon_deg, 0.0
    )
    return (lat, lon)


def start_map(
    cmap: CostMap,
    world: World,
    home_ne_m: tuple[float, float],
    profile: CostProfile,
    config: CostMapConfig,
    altitude_m: float,
    prior: str,
    prior_weight: float = 1.0,
    saved: SiteMap | None = None,
    saved_weight: float = PRIOR_WEIGHT,
    heights: bool = True,
) -> StartMap:
    """``cmap`` (the mission's static layer) with the prior and the height obstacles."""
    if prior not in PRIORS:
        raise ValueError(f"prior: {prior!r}, one of {', '.join(PRIORS)}")
    origin = origin_of(world, home_ne_m)
    if prior == "site":
        cmap = seed_with_world(cmap, world, home_ne_m, profile, prior_weight)
    elif prior == "saved":
        if saved is None:
            raise ValueError("prior: saved needs a saved map")
        offset = frame_offset_ne_m(saved.header.origin, origin)
        cmap = add_prior(cmap, saved, offset, saved_weight)
    tall = heights_at_cells(world, cmap.grid, home_ne_m) if heights else None
    return StartMap(with_height_obstacles(cmap, tall, altitude_m, config), origin, tall)


def final_map(
    final: CostMap,
    start: StartMap,
    first_keyframe_s: float | None,
    config: CostMapConfig,
    site: str,
) -> SiteMap:
    """What the flight's camera added (its prior taken out), with the heights it knew."""
    own = own_evidence(final, start.cmap, first_keyframe_s, config.half_life_s)
    return site_map_of(own, site, "eval lockstep", start.origin, start.heights_m)


__all__ = ["StartMap", "final_map", "origin_of", "start_map"]
