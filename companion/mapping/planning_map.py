"""The map the planners read, and the only ways they read it.

A :class:`PlanningMap` is immutable: cost, inflated obstacles and clearance
per cell. It is built in :mod:`companion.mapping.inflation`; the planners
import this module alone (an import-linter contract keeps them from the
builders).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from companion.core.grid import GridSpec, cell_index

F32 = npt.NDArray[np.float32]
BoolGrid = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class PlanningMap:
    """What the planners read: cost (0..1), obstacles and clearance (metres), per cell.

    ``obstacles`` is already inflated by ``inflation_m`` (metres); ``clearance_m``
    is the distance to the nearest raw obstacle, so a point is inside the
    inflated zone exactly when its clearance is below ``inflation_m``. ``seen``
    marks the cells the camera (or a site map) has given evidence of; None: every
    cell is known (a map made from labels). Unseen cells hold ``unseen_cost``.
    """

    grid: GridSpec
    cost: F32
    obstacles: BoolGrid
    clearance_m: F32
    inflation_m: float = 0.0
    seen: BoolGrid | None = None
    unseen_cost: float = 0.5

    def __post_init__(self) -> None:
        for arr in (self.cost, self.obstacles, self.clearance_m):
            arr.setflags(write=False)
        if self.seen is not None:
            if self.seen.shape != self.cost.shape:
                raise ValueError(f"PlanningMap.seen: shape {self.seen.shape} != grid")
            self.seen.setflags(write=False)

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
