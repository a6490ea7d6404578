"""Obstacles known before flight: the geofence, no-fly polygons and tall structures
(a site map's heights, sampled onto the flight's grid by :func:`heights_at_cells`).

The obstacle layers are (rows, cols) boolean grids, True an obstacle. Pure functions.
"""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt

from companion.core.grid import GridSpec
from companion.core.sitemap import World
from companion.mapping.config import CostMapConfig

BoolGrid = npt.NDArray[np.bool_]
F32 = npt.NDArray[np.float32]


def polygon_mask(grid: GridSpec, polygon_ne_m: npt.ArrayLike) -> BoolGrid:
    """Cells whose centre lies inside a (north, east) polygon."""
    pts = np.asarray(polygon_ne_m, dtype=np.float64)
    rows, cols = grid.continuous(pts[:, 0], pts[:, 1])
    canvas = np.zeros((grid.rows, grid.cols), np.uint8)
    poly = np.round(np.column_stack([cols, rows]) * 16).astype(np.int32)
    cv2.fillPoly(canvas, [poly], 1, lineType=cv2.LINE_8, shift=4)
    return canvas.astype(bool)


def static_layer(
    grid: GridSpec,
    geofence_ne_m: npt.ArrayLike | None = None,
    no_fly_ne_m: tuple[npt.ArrayLike, ...] = (),
) -> BoolGrid:
    """Obstacles known before flight: outside the geofence, inside no-fly polygons."""
    blocked = np.zeros((grid.rows, grid.cols), bool)
    if geofence_ne_m is not None:
        blocked |= ~polygon_mask(grid, geofence_ne_m)
    for zone in no_fly_ne_m:
        blocked |= polygon_mask(grid, zone)
    return blocked


def height_obstacles(
    heights_m: npt.NDArray[np.floating], altitude_m: float, config: CostMapConfig
) -> BoolGrid:
    """Cells whose structure reaches within ``obstacle_height_margin_m`` of the flight
    altitude (heights and altitude in metres above ground): the vehicle cannot fly
    over them, whatever their class or cost."""
    # NaN (unknown height) compares False: no obstacle where nothing is known.
    return np.asarray(heights_m > altitude_m - config.obstacle_height_margin_m, dtype=bool)


def heights_at_cells(world: World, grid: GridSpec, home_ne_m: tuple[float, float]) -> F32:
    """The site map's structure height (metres above ground) under each cell centre of
    ``grid`` (a map whose NED origin, home, lies at world metres ``home_ne_m``); NaN
    where the centre falls off the world (unknown)."""
    ii, jj = np.mgrid[0 : grid.rows, 0 : grid.cols]
    north, east = grid.centre(ii, jj)
    row, col, inside = world.pixel_of(north + home_ne_m[0], east + home_ne_m[1])
    out = np.full((grid.rows, grid.cols), np.nan, np.float32)
    out[inside] = world.heights_m[row[inside], col[inside]]
    return out
