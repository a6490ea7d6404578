"""A world-frame grid of localisation cost, fused from segmented keyframes.

Each keyframe's class mask is projected to the ground with the camera model
and the estimated pose (all sampled pixels at once), reduced to one mean cost
per cell, and fused into the map as one observation of each cell it covers:
a per-cell weighted mean whose weights decay with time, so that old evidence
gives way to new. Unseen cells hold a prior. Obstacles come from the static
layer (no-fly polygons, geofence) and from cells whose evidence says
obstacle class; both are inflated by the vehicle's safety radius.

Every function here is pure: inputs are never modified, a new map is returned.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from companion.core.camera_model import CameraModel, Pose, ground_intersections
from companion.core.grid import GridSpec as GridSpec  # re-exported: the planner's grid type
from companion.core.grid import cell_index
from companion.errors import ConfigError
from companion.planning.costs import CostProfile

F32 = npt.NDArray[np.float32]
BoolGrid = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class CostMapConfig:
    """How observations are fused.

    Attributes:
        prior_cost: cost assumed for unseen ground, 0..1.
        prior_weight: how many observations the prior is worth.
        half_life_s: evidence half-life; None keeps evidence for ever.
        pixel_stride: project every n-th pixel in each direction.
        max_range_m: ignore ground farther than this from the camera.
        inflation_m: the one inflation radius, metres: the vehicle's radius plus a
            safety margin. Cells nearer an obstacle than this are blocked for the
            global planner, and the local planner rejects rollouts that enter them
            (the same number for both, carried by :class:`PlanningMap`).
        shadow_cost: cost given to ground in the GPS shadow of shadow classes.
        obstacle_height_margin_m: structures taller than the flight altitude minus
            this margin, metres, are obstacles (see :func:`height_obstacles`).
    """

    prior_cost: float = 0.5
    prior_weight: float = 1.0
    half_life_s: float | None = 120.0
    pixel_stride: int = 4
    max_range_m: float = 150.0
    inflation_m: float = 2.0
    shadow_cost: float = 0.9
    obstacle_height_margin_m: float = 5.0

    def __post_init__(self) -> None:
        if not 0 <= self.prior_cost <= 1:
            raise ConfigError("costmap.prior_cost", "must be in [0, 1]")
        if not self.prior_weight > 0:
            raise ConfigError("costmap.prior_weight", "must be > 0")
        if self.half_life_s is not None and not self.half_life_s > 0:
            raise ConfigError("costmap.half_life_s", "must be > 0 or None")
        if self.pixel_stride < 1:
            raise ConfigError("costmap.pixel_stride", "must be >= 1")
        if self.inflation_m < 0:
            raise ConfigError("costmap.inflation_m", "must be >= 0")
        if self.obstacle_height_margin_m < 0:
            raise ConfigError("costmap.obstacle_height_margin_m", "must be >= 0")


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


@dataclass(frozen=True)
class PlanningMap:
    """What the planners read: cost (0..1), obstacles and clearance (metres), per cell.

    ``obstacles`` is already inflated by ``inflation_m`` (metres); ``clearance_m``
    is the distance to the nearest raw obstacle, so a point is inside the
    inflated zone exactly when its clearance is below ``inflation_m``.
    """

    grid: GridSpec
    cost: F32
    obstacles: BoolGrid
    clearance_m: F32
    inflation_m: float = 0.0

    def __post_init__(self) -> None:
        for arr in (self.cost, self.obstacles, self.clearance_m):
            arr.setflags(write=False)

    @functools.cached_property
    def derived(self) -> dict[Any, Any]:
        """Products computed from this (immutable) map once, keyed by their parameters."""
        return {}

    @functools.cached_property
    def padded_layers(self) -> F32:
        """(2, rows + 2, cols + 2): clearance and cost with a one-cell border holding the
        off-map values (clearance 0, cost 1), for lookups without bounds checks."""
        out = np.empty((2, self.grid.rows + 2, self.grid.cols + 2), np.float32)
        out[0], out[1] = 0.0, 1.0
        out[0, 1:-1, 1:-1] = self.clearance_m
        out[1, 1:-1, 1:-1] = self.cost
        out.setflags(write=False)
        return out


def sample_clearance_cost(
    pmap: PlanningMap, north_m: npt.NDArray[np.float64], east_m: npt.NDArray[np.float64]
) -> tuple[F32, F32]:
    """Clearance (m) and cost at points of any shape, off-map = (0, 1), in one gather."""
    g = pmap.grid
    # The grid's own cell lookup, +1 into the padded frame; clip sends everything
    # off the map to the border, which holds the off-map values.
    i = np.clip(cell_index(north_m, g.origin_north_m, g.resolution_m) + 1, 0, g.rows + 1)
    j = np.clip(cell_index(east_m, g.origin_east_m, g.resolution_m) + 1, 0, g.cols + 1)
    flat = i * (g.cols + 2) + j
    layers = pmap.padded_layers.reshape(2, -1)
    return layers[0].take(flat), layers[1].take(flat)


def _distance_to(mask: BoolGrid, resolution_m: float) -> F32:
    """Metres from each cell to the nearest True cell (inf if none)."""
    if not mask.any():
        return np.full(mask.shape, np.inf, np.float32)
    free = (~mask).astype(np.uint8)
    dist = cv2.distanceTransform(free, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return (dist * resolution_m).astype(np.float32)


def planning_map_from_cost(
    grid: GridSpec,
    cost: npt.ArrayLike,
    obstacles: BoolGrid,
    shadow_sources: BoolGrid | None,
    profile: CostProfile,
    config: CostMapConfig,
) -> PlanningMap:
    """Inflate obstacles and GPS shadows into a :class:`PlanningMap`."""
    out = np.asarray(cost, dtype=np.float32).copy()
    if shadow_sources is not None and shadow_sources.any() and profile.shadow_radius_m > 0:
        near = _distance_to(shadow_sources, grid.resolution_m) <= profile.shadow_radius_m
        out = np.where(near, np.maximum(out, config.shadow_cost), out).astype(np.float32)
    clearance = _distance_to(obstacles, grid.resolution_m)
    blocked = obstacles | (clearance < config.inflation_m)
    return PlanningMap(grid, out, blocked, clearance, config.inflation_m)


def height_obstacles(
    heights_m: npt.NDArray[np.floating], altitude_m: float, config: CostMapConfig
) -> BoolGrid:
    """Cells whose structure reaches within ``obstacle_height_margin_m`` of the flight
    altitude (heights and altitude in metres above ground): the vehicle cannot fly
    over them, whatever their class or cost."""
    return np.asarray(heights_m > altitude_m - config.obstacle_height_margin_m, dtype=bool)


def map_changed_fraction(old: PlanningMap, new: PlanningMap, cost_tolerance: float = 0.05) -> float:
    """Share of cells (0..1) whose cost moved by more than ``cost_tolerance`` or whose
    obstacle flag flipped between two maps; 1.0 when the grids differ (a rolling
    window moved: everything the global planner knew is stale)."""
    if old is new:
        return 0.0
    if old.grid != new.grid:
        return 1.0
    changed = (np.abs(old.cost - new.cost) > cost_tolerance) | (old.obstacles != new.obstacles)
    return float(changed.mean())


def to_planning_map(cmap: CostMap, profile: CostProfile, config: CostMapConfig) -> PlanningMap:
    """The fused map as cost with prior, obstacles and clearance."""
    w = cmap.weight
    cost = (cmap.cost_sum + config.prior_cost * config.prior_weight) / (w + config.prior_weight)
    seen = w > 1e-3
    obstacle = seen & (cmap.obstacle_sum > 0.5 * w)
    shadow = seen & (cmap.shadow_sum > 0.5 * w)
    return planning_map_from_cost(
        cmap.grid, cost, cmap.static_obstacles | obstacle, shadow, profile, config
    )


def planning_map_from_labels(
    labels: npt.NDArray[np.integer],
    grid: GridSpec,
    profile: CostProfile,
    config: CostMapConfig,
    static_obstacles: BoolGrid | None = None,
) -> PlanningMap:
    """A fully known site map: one class per cell (rows north, cols east)."""
    if labels.shape != (grid.rows, grid.cols):
        raise ConfigError("labels", f"shape {labels.shape} != grid ({grid.rows}, {grid.cols})")
    cost = profile.cost_of(labels)
    obstacles = np.isin(labels, sorted(profile.obstacle_classes))
    if static_obstacles is not None:
        obstacles = obstacles | static_obstacles
    shadow = np.isin(labels, sorted(profile.shadow_classes))
    return planning_map_from_cost(grid, cost, obstacles, shadow, profile, config)


def sample(
    grid: GridSpec,
    layer: npt.NDArray[np.generic],
    north_m: npt.ArrayLike,
    east_m: npt.ArrayLike,
    outside: float,
) -> npt.NDArray[np.float64]:
    """Nearest-cell lookup of ``layer`` at points of any shape; ``outside`` off the grid."""
    i, j, inside = grid.cells(north_m, east_m)
    values = layer[np.clip(i, 0, grid.rows - 1), np.clip(j, 0, grid.cols - 1)]
    return np.where(inside, values, outside).astype(np.float64)


def to_png(pmap: PlanningMap, path: str) -> None:
    """Cost as a colour map (north up), obstacles black."""
    img = cv2.applyColorMap((np.clip(pmap.cost, 0, 1) * 255).astype(np.uint8), cv2.COLORMAP_JET)
    img[pmap.obstacles] = 0
    cv2.imwrite(path, np.flipud(img))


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
