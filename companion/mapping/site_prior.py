"""A saved map put to use: as the evidence prior of a new flight, and merged into a site's map.

Placement: a saved map lies in the NED frame of the flight that wrote it. Each
cell of the new grid takes the saved cell under its centre (nearest cell, the
grid convention's lookup), the centre moved by the offset between the two
frames' origins (:func:`frame_offset_ne_m`); cells off the saved grid get none.

The prior (:func:`add_prior`) is evidence, not a second blend: the saved sums are
scaled per cell by ``min(1, W / weight)``, so that no cell's prior is worth more
than ``W`` observations (:data:`PRIOR_WEIGHT`, measured: README, "Maps that
last", by ``bench/sweep_site_prior.py``) and its mean cost, obstacle and shadow shares are the
saved ones. The new keyframes then add to it and, with the fusion's half-life,
outweigh it. It enters only the CostMap's evidence: unseen cells stay priced by
:func:`companion.mapping.inflation.to_planning_map`.

The site's map (:func:`merge`): the old map decayed by its age
(:data:`SITE_HALF_LIFE_DAYS`) plus the flight's, on a grid that covers both,
each cell's total weight capped at :data:`SITE_WEIGHT_CAP` observations. Pure
functions.
"""

from __future__ import annotations

import math
from dataclasses import replace
from datetime import datetime

import numpy as np
import numpy.typing as npt

from companion.core.geodesy import geodetic_to_ned
from companion.core.grid import GridSpec
from companion.mapping.fusion import CostMap, empty_costmap
from companion.mapping.site_map import EVIDENCE, MAX_CELLS, SiteMap, SiteMapHeader, utc_now

F32 = npt.NDArray[np.float32]

PRIOR_WEIGHT = 2.0
"""W: the most observations a saved map's prior is worth in any cell (measured by
``bench/sweep_site_prior.py`` on worlds and seeds not reported; README, "Maps that
last": 0.60 mean avoided share at 2, 0.58 at 1, 0.49 at 4)."""
SITE_HALF_LIFE_DAYS = 14.0
"""A site map's evidence halves every this many days when a new flight is merged in
(the ground changes: works, parked vehicles, seasons)."""
SITE_WEIGHT_CAP = 16.0
"""No cell of a site map holds more than this many observations after a merge, so that
years of flights never outweigh what the next few see."""


def with_evidence(cmap: CostMap, layers: dict[str, F32]) -> CostMap:
    """``cmap`` with its four evidence layers replaced by ``layers``'."""
    return replace(
        cmap,
        cost_sum=layers["cost_sum"],
        weight=layers["weight"],
        obstacle_sum=layers["obstacle_sum"],
        shadow_sum=layers["shadow_sum"],
    )


def frame_offset_ne_m(
    saved_origin: tuple[float, float] | None, origin: tuple[float, float] | None
) -> tuple[float, float]:
    """Where ``origin`` (lat, lon degrees: the new frame's NED origin) lies in the saved
    map's frame (metres north, east of ``saved_origin``); (0, 0) when either is unknown
    (the frames are then taken to be the same)."""
    if saved_origin is None or origin is None:
        return (0.0, 0.0)
    n, e, _ = geodetic_to_ned(origin[0], origin[1], 0.0, saved_origin[0], saved_origin[1], 0.0)
    return (float(n), float(e))


def resample(
    layer: npt.NDArray[np.generic],
    src: GridSpec,
    dst: GridSpec,
    offset_ne_m: tuple[float, float],
    fill: float | bool,
) -> npt.NDArray[np.generic]:
    """``layer`` (on ``src``) on ``dst``: each ``dst`` cell centre, moved by
    ``offset_ne_m`` into ``src``'s frame, takes the ``src`` cell it falls in; ``fill``
    where it falls off ``src``."""
    ii, jj = np.mgrid[0 : dst.rows, 0 : dst.cols]
    n, e = dst.centre(ii, jj)
    i, j, inside = src.cells(n + offset_ne_m[0], e + offset_ne_m[1])
    out = np.full((dst.rows, dst.cols), fill, layer.dtype)
    out[inside] = layer[i[inside], j[inside]]
    return out


def capped(layers: dict[str, F32], cap: float) -> dict[str, F32]:
    """The evidence scaled per cell by ``min(1, cap / weight)``: no cell worth more than
    ``cap`` observations, every mean (cost, obstacle and shadow share) unchanged."""
    w = layers["weight"]
    scale = np.minimum(1.0, cap / np.maximum(w, 1e-12)).astype(np.float32)
    return {name: (layers[name] * scale).astype(np.float32) for name in EVIDENCE}


def placed_evidence(
    saved: SiteMap, grid: GridSpec, offset_ne_m: tuple[float, float]
) -> dict[str, F32]:
    """The saved evidence on ``grid`` (zero off the saved grid)."""
    src = saved.cmap
    return {
        name: np.asarray(resample(getattr(src, name), src.grid, grid, offset_ne_m, 0.0), np.float32)
        for name in EVIDENCE
    }


def placed_heights(saved: SiteMap, grid: GridSpec, offset_ne_m: tuple[float, float]) -> F32 | None:
    """The saved structure heights on ``grid`` (metres, NaN unknown); None without any."""
    if saved.heights_m is None:
        return None
    out = resample(saved.heights_m, saved.cmap.grid, grid, offset_ne_m, math.nan)
    return np.asarray(out, np.float32)


def add_prior(
    cmap: CostMap,
    saved: SiteMap,
    offset_ne_m: tuple[float, float],
    weight: float = PRIOR_WEIGHT,
) -> CostMap:
    """``cmap`` with the saved map's evidence added as a prior worth at most ``weight``
    observations per cell. ``cmap``'s time, frame count and static layer are kept (a
    new flight's map has no frames yet, so its first keyframe does not decay the prior)."""
    prior = capped(placed_evidence(saved, cmap.grid, offset_ne_m), weight)
    sums = {name: (getattr(cmap, name) + prior[name]).astype(np.float32) for name in EVIDENCE}
    return with_evidence(cmap, sums)


def own_evidence(
    final: CostMap, start: CostMap, first_keyframe_s: float | None, half_life_s: float | None
) -> CostMap:
    """What a flight's camera added: its ``final`` map less what the evidence it started
    with (``start``: a site prior, a saved map's prior) still contributes. The fusion
    decays all evidence alike, by ``0.5 ** ((final.time_s - first_keyframe_s) /
    half_life_s)`` from the first keyframe (``first_keyframe_s``, which does not decay
    it) on; None: no keyframe, nothing added."""
    if first_keyframe_s is None:
        return with_evidence(final, {k: np.zeros_like(getattr(final, k)) for k in EVIDENCE})
    keep = 1.0
    if half_life_s is not None:
        keep = 0.5 ** (max(0.0, final.time_s - first_keyframe_s) / half_life_s)
    own = {
        k: np.maximum(getattr(final, k) - getattr(start, k) * keep, 0.0).astype(np.float32)
        for k in EVIDENCE
    }
    w = own["weight"]
    for k in ("cost_sum", "obstacle_sum", "shadow_sum"):
        own[k] = np.minimum(own[k], w).astype(np.float32)  # float round-off only
    return with_evidence(final, own)


def _age_days(older_utc: str, newer_utc: str) -> float:
    try:
        a = datetime.fromisoformat(older_utc.replace("Z", "+00:00"))
        b = datetime.fromisoformat(newer_utc.replace("Z", "+00:00"))
    except ValueError:
        return 0.0
    return max(0.0, (b - a).total_seconds() / 86400.0)


def union_grid(site: GridSpec, flight: GridSpec, offset_ne_m: tuple[float, float]) -> GridSpec:
    """The smallest grid of ``site``'s cells (its resolution, its cell edges) that covers
    ``site`` and ``flight`` (whose frame's origin lies at ``offset_ne_m`` in ``site``'s)."""
    res = site.resolution_m
    n_lo = min(site.origin_north_m, flight.origin_north_m + offset_ne_m[0])
    e_lo = min(site.origin_east_m, flight.origin_east_m + offset_ne_m[1])
    n_hi = max(
        site.origin_north_m + site.rows * res,
        flight.origin_north_m + offset_ne_m[0] + flight.rows * flight.resolution_m,
    )
    e_hi = max(
        site.origin_east_m + site.cols * res,
        flight.origin_east_m + offset_ne_m[1] + flight.cols * flight.resolution_m,
    )
    di = math.floor((n_lo - site.origin_north_m) / res + 1e-9)
    dj = math.floor((e_lo - site.origin_east_m) / res + 1e-9)
    n0, e0 = site.origin_north_m + di * res, site.origin_east_m + dj * res
    rows = math.ceil((n_hi - n0) / res - 1e-9)
    cols = math.ceil((e_hi - e0) / res - 1e-9)
    return GridSpec(n0, e0, res, rows, cols)


def merge(
    site: SiteMap | None,
    flight: SiteMap,
    half_life_days: float = SITE_HALF_LIFE_DAYS,
    cap: float = SITE_WEIGHT_CAP,
) -> SiteMap:
    """The site's map after ``flight``: the old one decayed by its age (its
    ``written_utc`` to the flight's) plus the flight's evidence, on a grid that covers
    both (the site map's frame and resolution), capped at ``cap`` observations per cell.
    Heights: the flight's where it knows them, else the site's. No static layer (each
    flight builds its own from its mission). A site map that cannot hold both (their
    union over :data:`~companion.mapping.site_map.MAX_CELLS`: another place under the
    same name) is replaced by the flight's; so is a missing one."""
    if site is None:
        return _as_site(flight)
    offset = frame_offset_ne_m(site.header.origin, flight.header.origin)
    grid = union_grid(site.cmap.grid, flight.cmap.grid, offset)
    if grid.rows * grid.cols > MAX_CELLS:
        return _as_site(flight)
    # The site map's own cells move by whole cells onto the union grid (no offset).
    old = placed_evidence(site, grid, (0.0, 0.0))
    new = placed_evidence(flight, grid, (-offset[0], -offset[1]))
    keep = 0.5 ** (_age_days(site.header.written_utc, flight.header.written_utc) / half_life_days)
    summed = capped({k: (old[k] * keep + new[k]).astype(np.float32) for k in EVIDENCE}, cap)
    heights = _merged_heights(site, flight, grid, offset)
    header = replace(
        site.header,
        site=flight.header.site or site.header.site,
        written_by="site merge",
        written_utc=utc_now(),
        time_s=0.0,
        frames=site.header.frames + flight.header.frames,
        flights=site.header.flights + flight.header.flights,
    )
    cmap = with_evidence(empty_costmap(grid), summed)
    return SiteMap(header, cmap, heights)


def _merged_heights(
    site: SiteMap, flight: SiteMap, grid: GridSpec, offset: tuple[float, float]
) -> F32 | None:
    old = placed_heights(site, grid, (0.0, 0.0))
    new = placed_heights(flight, grid, (-offset[0], -offset[1]))
    if new is None:
        return old
    if old is None:
        return new
    return np.where(np.isnan(new), old, new).astype(np.float32)


def _as_site(flight: SiteMap) -> SiteMap:
    """A site map that starts with ``flight``: its evidence capped, no static layer."""
    c = flight.cmap
    evidence = capped({k: getattr(c, k) for k in EVIDENCE}, SITE_WEIGHT_CAP)
    header: SiteMapHeader = replace(
        flight.header, written_by="site merge", written_utc=utc_now(), time_s=0.0
    )
    return SiteMap(header, with_evidence(empty_costmap(c.grid), evidence), flight.heights_m)


__all__ = [
    "PRIOR_WEIGHT",
    "SITE_HALF_LIFE_DAYS",
    "SITE_WEIGHT_CAP",
    "add_prior",
    "capped",
    "frame_offset_ne_m",
    "merge",
    "own_evidence",
    "placed_evidence",
    "placed_heights",
    "resample",
    "union_grid",
    "with_evidence",
]
