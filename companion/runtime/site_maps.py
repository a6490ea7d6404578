"""What a flight knows of its site before take-off, and what it leaves for the next one.

Before take-off (:func:`site_prior`): the site map (``--world``: its true
labels and heights) and the saved map (``--site-map``, else the site's under
``--maps-dir``; :func:`companion.runtime.map_store.prior_path`) enter the cost
map as evidence placed by home, and the structures within the margin of the
altitude become obstacles. After the mission (:func:`keep_flight_map`): what the
camera added goes next to the flight log and into the site's map. Async only
where a file is read or written (in a thread); the placing and merging are the
pure functions of :mod:`companion.mapping.site_prior`.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

from companion.core.geodesy import geodetic_to_ned
from companion.core.sitemap import load_world
from companion.errors import ConfigError
from companion.mapping.fusion import CostMap
from companion.mapping.site_map import load_site_map, site_map_of
from companion.mapping.site_prior import add_prior, frame_offset_ne_m, own_evidence, placed_heights
from companion.mapping.static import heights_at_cells
from companion.runtime.flight import Flight
from companion.runtime.map_store import keep_maps, prior_path
from companion.runtime.mission_setup import seed_with_world, with_height_obstacles


def saved_prior_path(flight: Flight) -> Path | None:
    """The saved map this flight starts from (None: none)."""
    return prior_path(flight.mission, flight.options.site_map, flight.options.maps_dir)


async def site_prior(flight: Flight, cmap: CostMap, home: tuple[float, float] | None) -> CostMap:
    """``cmap`` with what is known before take-off, placed by ``home`` (latitude and
    longitude, degrees; None only when there is neither a site map nor a saved map).
    Sets ``flight.heights`` from the site map, else from the saved map."""
    world_dir = flight.options.world
    saved_path = saved_prior_path(flight)
    if home is None or (world_dir is None and saved_path is None):
        return cmap
    lat, lon = home
    if world_dir is not None:
        world = await asyncio.to_thread(load_world, world_dir)
        north, east, _ = geodetic_to_ned(
            lat, lon, 0.0, world.origin_lat_deg, world.origin_lon_deg, 0.0
        )
        flight.event(
            "map", "info", f"site map {world.name}: home at world ({north:.1f}, {east:.1f}) m"
        )
        cmap = seed_with_world(cmap, world, (north, east), flight.profile)
        flight.heights = heights_at_cells(world, cmap.grid, (north, east))
    if saved_path is not None:
        cmap = await _with_saved(flight, cmap, saved_path, (lat, lon))
    return with_height_obstacles(cmap, flight.heights, flight.mission.altitude_m, flight.cm_config)


async def _with_saved(
    flight: Flight, cmap: CostMap, saved_path: Path, home: tuple[float, float]
) -> CostMap:
    """``cmap`` with the saved map as its prior; a site's own map that cannot be read is
    an event (the flight starts without it), the operator's ``--site-map`` an error."""
    try:
        saved = await asyncio.to_thread(load_site_map, saved_path)
    except ConfigError as exc:
        if flight.options.site_map is not None:
            raise  # the operator's own file (checked before connecting, too)
        flight.event("map", "warning", f"site map {saved_path} not used: {exc}")
        return cmap
    offset = frame_offset_ne_m(saved.header.origin, home)
    cmap = add_prior(cmap, saved, offset)
    if flight.heights is None:
        flight.heights = placed_heights(saved, cmap.grid, offset)
    flight.event(
        "map",
        "info",
        f"saved map {saved_path.name} ({saved.header.flights} flight(s)) as the prior, "
        f"home at ({offset[0]:.1f}, {offset[1]:.1f}) m in its frame",
    )
    return cmap


def has_map_to_keep(flight: Flight) -> bool:
    """Whether the camera added anything and there is somewhere to keep it."""
    o = flight.options
    seen = flight.first_keyframe_s is not None and flight.cmap is not None
    return (
        seen and flight.start_cmap is not None and not (o.log_path is None and o.maps_dir is None)
    )


async def keep_flight_map(flight: Flight, origin: tuple[float, float] | None) -> None:
    """What the camera added (the priors taken out), next to the log and into the site's
    map (:func:`companion.runtime.map_store.keep_maps`), placed by ``origin`` (home's
    latitude and longitude; None: as if in the next flight's frame). A failure is an
    event, never the flight's."""
    if not has_map_to_keep(flight):
        return
    assert flight.cmap is not None and flight.start_cmap is not None
    assert flight.first_keyframe_s is not None
    own = own_evidence(
        flight.cmap, flight.start_cmap, flight.first_keyframe_s, flight.cm_config.half_life_s
    )
    saved = site_map_of(own, flight.mission.site, "companion run", origin, flight.heights)
    o = flight.options
    try:
        kept = await asyncio.to_thread(keep_maps, saved, flight.mission, o.log_path, o.maps_dir)
    except (OSError, ConfigError) as exc:
        flight.event("map", "warning", f"the flight's map was not kept: {exc}")
        return
    if kept.unreadable_site is not None:
        flight.event("map", "warning", f"site map replaced, unreadable: {kept.unreadable_site}")
    where = [str(p) for p in (kept.final, kept.site) if p is not None]
    flight.event("map", "info", f"flight map kept: {', '.join(where)}")
