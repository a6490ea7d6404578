"""A world-frame grid of localisation cost, fused from segmented keyframes.

Each keyframe's class mask is projected to the ground with the camera model
and the estimated pose (all sampled pixels at once), reduced to one mean cost
per cell, and fused into the map as one observation of each cell it covers:
a per-cell weighted mean whose weights decay with time, so that old evidence
gives way to new. Unseen cells hold a prior (applied when the evidence becomes
a planning map: :func:`companion.mapping.inflation.to_planning_map`). The grid
rolls with the vehicle (:func:`recentre`).

Every function here is pure: inputs are never modified, a new map is returned.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from companion.core.camera_model import CameraModel, Pose, ground_intersections
from companion.core.grid import GridSpec
from companion.errors import ConfigError
from companion.mapping.config import CostMapConfig
from companion.mapping.costs import CostProfile

F32 = npt.NDArray[np.float32]
BoolGrid = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class CostMap:
    """Fused evidence. Arrays are (rows, cols) float32 and read-only.

    ``cost_sum``/``weight`` is the weighted mean observed cost; ``obstacle_sum``
    and ``shadow_sum`` are weighted counts of frames that saw an obstacle or
    shadow class in the cell. ``static_obstacles`` holds no-fly areas and
    everything outside the geofence. ``time_s`` is the newest observation's time.
    """

    grid: GridSpec
    cost_sum: F32
    weight: F32
    obstacle_sum: F32
    shadow_sum: F32
    static_obstacles: BoolGrid
    time_s: float = 0.0
    frames: int = 0

    def __post_init__(self) -> None:
        for name in ("cost_sum", "weight", "obstacle_sum", "shadow_sum", "static_obstacles"):
            arr = getattr(self, name)
            if arr.shape != (self.grid.rows, self.grid.cols):
                raise ConfigError(f"costmap.{name}", f"shape {arr.shape} != grid")
            arr.setflags(write=False)


def empty_costmap(grid: GridSpec, static_obstacles: BoolGrid | None = None) -> CostMap:
    shape = (grid.rows, grid.cols)
    static = np.zeros(shape, bool) if static_obstacles is None else static_obstacles.copy()
    return CostMap(
        grid,
        np.zeros(shape, np.float32),
        np.zeros(shape, np.float32),
        np.zeros(shape, np.float32),
        np.zeros(shape, np.float32),
        static,
    )


def project_mask(
    labels: npt.NDArray[np.integer],
    pose: Pose,
    camera: CameraModel,
    grid: GridSpec,
    config: CostMapConfig,
) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.intp], npt.NDArray[np.intp]]:
    """Ground cells (i, j) seen by sampled pixels of a class mask, and those pixels' classes."""
    h, w = labels.shape
    cam = camera.scaled(w, h) if (w, h) != (camera.width_px, camera.height_px) else camera
    s = config.pixel_stride
    vv, uu = np.mgrid[s // 2 : h : s, s // 2 : w : s]
    u, v = uu.ravel().astype(np.float64), vv.ravel().astype(np.float64)
    ne, valid = ground_intersections(u, v, pose, cam, config.max_range_m)
    i, j, inside = grid.cells(ne[:, 0], ne[:, 1])
    keep = valid & inside
    return i[keep], j[keep], labels[vv.ravel()[keep], uu.ravel()[keep]].astype(np.intp)


def integrate(
    cmap: CostMap,
    labels: npt.NDArray[np.integer],
    pose: Pose,
    camera: CameraModel,
    profile: CostProfile,
    config: CostMapConfig,
    time_s: float,
) -> CostMap:
    """Fuse one segmented keyframe (class indices, any size) taken at ``pose``."""
    grid = cmap.grid
    i, j, classes = project_mask(labels, pose, camera, grid, config)
    n_cells = grid.rows * grid.cols
    flat = i * grid.cols + j
    count = np.bincount(flat, minlength=n_cells).astype(np.float32)
    cost = np.bincount(flat, weights=profile.costs[classes], minlength=n_cells)
    obstacle_ids = np.array(sorted(profile.obstacle_classes), dtype=np.intp)
    shadow_ids = np.array(sorted(profile.shadow_classes), dtype=np.intp)
    obstacle = np.bincount(flat, weights=np.isin(classes, obstacle_ids), minlength=n_cells)
    shadow = np.bincount(flat, weights=np.isin(classes, shadow_ids), minlength=n_cells)
    seen = count > 0
    safe = np.maximum(count, 1.0)
    shape = (grid.rows, grid.cols)

    keep = 1.0
    if config.half_life_s is not None and cmap.frames > 0:
        keep = 0.5 ** (max(0.0, time_s - cmap.time_s) / config.half_life_s)

    def fused(old: F32, observed: npt.NDArray[Any]) -> F32:
        # One observation per cell per frame: the frame's mean for that cell.
        out: F32 = (old * keep + np.where(seen, observed / safe, 0.0).reshape(shape)).astype(
            np.float32
        )
        return out

    return replace(
        cmap,
        cost_sum=fused(cmap.cost_sum, cost),
        weight=(cmap.weight * keep + seen.reshape(shape)).astype(np.float32),
        obstacle_sum=fused(cmap.obstacle_sum, obstacle),
        shadow_sum=fused(cmap.shadow_sum, shadow),
        time_s=max(time_s, cmap.time_s),
        frames=cmap.frames + 1,
    )


def _shifted(layer: npt.NDArray[Any], di: int, dj: int, fill: Any) -> npt.NDArray[Any]:
    """``layer`` moved by (-di, -dj) cells: out[i, j] = layer[i + di, j + dj], else ``fill``."""
    rows, cols = layer.shape
    out = np.full_like(layer, fill)
    src_i = slice(max(di, 0), min(rows, rows + di))
    src_j = slice(max(dj, 0), min(cols, cols + dj))
    dst_i = slice(max(-di, 0), min(rows, rows - di))
    dst_j = slice(max(-dj, 0), min(cols, cols - dj))
    out[dst_i, dst_j] = layer[src_i, src_j]
    return out


def recentre(
    cmap: CostMap,
    centre_ne_m: tuple[float, float],
    margin_m: float,
    static: Callable[[GridSpec], BoolGrid] | None = None,
) -> CostMap:
    """The rolling window: move the grid so ``centre_ne_m`` is near its middle, once it
    comes within ``margin_m`` of an edge; otherwise return ``cmap`` itself.

    The grid moves by whole cells, so surviving evidence keeps its exact cells;
    cells entering the window hold no evidence. ``static`` rebuilds the static
    layer for the new grid (e.g. ``functools.partial(static_layer, geofence_ne_m=...)``);
    None shifts the old one and leaves entering cells free.
    """
    g = cmap.grid
    n_lo, e_lo = g.origin_north_m, g.origin_east_m
    n_hi, e_hi = n_lo + g.rows * g.resolution_m, e_lo + g.cols * g.resolution_m
    n, e = centre_ne_m
    if min(n - n_lo, n_hi - n, e - e_lo, e_hi - e) >= margin_m:
        return cmap
    di = round((n - (n_lo + n_hi) / 2) / g.resolution_m)
    dj = round((e - (e_lo + e_hi) / 2) / g.resolution_m)
    grid = replace(
        g, origin_north_m=n_lo + di * g.resolution_m, origin_east_m=e_lo + dj * g.resolution_m
    )
    statics = static(grid) if static is not None else _shifted(cmap.static_obstacles, di, dj, False)
    return replace(
        cmap,
        grid=grid,
        cost_sum=_shifted(cmap.cost_sum, di, dj, 0.0),
        weight=_shifted(cmap.weight, di, dj, 0.0),
        obstacle_sum=_shifted(cmap.obstacle_sum, di, dj, 0.0),
        shadow_sum=_shifted(cmap.shadow_sum, di, dj, 0.0),
        static_obstacles=statics,
    )
