"""The one grid convention: which cell a point falls in, and where a cell is.

Every north-east raster in the project follows it: the planner's cost map,
the site map's images (``labels.png`` and friends), the scoring of flights
and the mock's drift lookups.

A grid's origin is its south-west corner, metres (north, east). Cell (i, j)
counts i north and j east from that corner and holds the half-open square

    [origin_north_m + i * res, origin_north_m + (i + 1) * res)
  x [origin_east_m + j * res, origin_east_m + (j + 1) * res)

so a point on an edge shared by two cells belongs to the cell north (east)
of it, and the south and west edges of the grid are inside it, the north
and east edges outside. The lookup is the floor of the offset over the
resolution; nearest-cell sampling is that lookup, never rounding.

Images stored north up (the site map's PNGs) hold cell i in image row
``rows - 1 - i``: :meth:`GridSpec.north_up_row` and :func:`from_north_up`
convert, :meth:`GridSpec.north_up_pixel_to_ground` maps image pixels
(column, row) to ground metres for warping.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
import numpy.typing as npt

from companion.errors import ConfigError

IntArray = npt.NDArray[np.intp]
BoolArray = npt.NDArray[np.bool_]
FloatArray = npt.NDArray[np.float64]
ScalarT = TypeVar("ScalarT", bound=np.generic)


def cell_index(coord_m: npt.ArrayLike, origin_m: float, resolution_m: float) -> IntArray:
    """Cell index along one axis of points at ``coord_m`` (metres): floor((x - origin) / res).

    Computed in float64 whatever the input's dtype, so that float32 and float64
    positions of the same point land in the same cell.
    """
    # In place on one float64 buffer: this runs on every DWA rollout point.
    offset = np.asarray(np.subtract(coord_m, origin_m, dtype=np.float64))
    np.divide(offset, resolution_m, out=offset)
    np.floor(offset, out=offset)
    return offset.astype(np.intp)


def cell_index_scalar(coord_m: float, origin_m: float, resolution_m: float) -> int:
    """:func:`cell_index` of one point, for per-point Python loops (the same float64 arithmetic)."""
    return math.floor((coord_m - origin_m) / resolution_m)


def from_north_up(image: npt.NDArray[ScalarT]) -> npt.NDArray[ScalarT]:
    """A north-up image (row 0 = north edge) in grid order (row i = cell row i, south first)."""
    return np.ascontiguousarray(np.flipud(image))


@dataclass(frozen=True)
class GridSpec:
    """A north-east grid. Cell (i, j): i counts north, j east, from the south-west corner.

    Attributes:
        origin_north_m, origin_east_m: the south-west corner, metres.
        resolution_m: cell side, metres.
        rows, cols: cells north and east.
    """

    origin_north_m: float
    origin_east_m: float
    resolution_m: float
    rows: int
    cols: int

    def __post_init__(self) -> None:
        if not self.resolution_m > 0:
            raise ConfigError("grid.resolution_m", "must be > 0")
        if self.rows < 2 or self.cols < 2:
            raise ConfigError("grid.rows/cols", "must be >= 2")

    @classmethod
    def covering(
        cls,
        north_m: float,
        east_m: float,
        size_north_m: float,
        size_east_m: float,
        resolution_m: float,
    ) -> GridSpec:
        """The grid from (north_m, east_m) that covers at least the given size, metres."""
        return cls(
            north_m,
            east_m,
            resolution_m,
            max(2, math.ceil(size_north_m / resolution_m)),
            max(2, math.ceil(size_east_m / resolution_m)),
        )

    def cells(
        self, north_m: npt.ArrayLike, east_m: npt.ArrayLike
    ) -> tuple[IntArray, IntArray, BoolArray]:
        """Cell indices (i, j) of points (metres) and whether they fall inside the grid."""
        i = cell_index(north_m, self.origin_north_m, self.resolution_m)
        j = cell_index(east_m, self.origin_east_m, self.resolution_m)
        inside = (i >= 0) & (i < self.rows) & (j >= 0) & (j < self.cols)
        return i, j, inside

    def centre(self, i: npt.ArrayLike, j: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Map coordinates (north, east), metres, of cell centres."""
        n = self.origin_north_m + (np.asarray(i, dtype=np.float64) + 0.5) * self.resolution_m
        e = self.origin_east_m + (np.asarray(j, dtype=np.float64) + 0.5) * self.resolution_m
        return n, e

    def continuous(
        self, north_m: npt.ArrayLike, east_m: npt.ArrayLike
    ) -> tuple[FloatArray, FloatArray]:
        """Fractional (i, j) of points with cell centres at whole numbers (for rasterisers
        such as ``cv2.fillPoly``, which treat a pixel as its centre)."""
        i = (np.asarray(north_m, dtype=np.float64) - self.origin_north_m) / self.resolution_m
        j = (np.asarray(east_m, dtype=np.float64) - self.origin_east_m) / self.resolution_m
        return i - 0.5, j - 0.5

    def north_up_row(self, i: npt.ArrayLike) -> IntArray:
        """Image row, in a north-up image of this grid, of cell row ``i``."""
        row: IntArray = (self.rows - 1 - np.asarray(i)).astype(np.intp)
        return row

    def north_up_pixel_to_ground(self) -> FloatArray:
        """A (3x3): ground (north, east, 1), metres, = A @ (column, row, 1) of a north-up image,
        with whole pixel coordinates at pixel centres (OpenCV's warp convention)."""
        res = self.resolution_m
        return np.array(
            [
                [0.0, -res, self.origin_north_m + (self.rows - 0.5) * res],
                [res, 0.0, self.origin_east_m + 0.5 * res],
                [0.0, 0.0, 1.0],
            ]
        )
