"""The one grid convention, and every lookup that uses it agreeing on the edges."""

from __future__ import annotations

import numpy as np
import pytest

from companion.core.grid import GridSpec, cell_index, cell_index_scalar, from_north_up
from companion.mapping.planning_map import PlanningMap, sample, sample_clearance_cost
from companion.planning.dwa_reference import _lookup
from tests.worlds import flat_world


def test_a_point_on_an_edge_belongs_to_the_cell_north_or_east_of_it() -> None:
    coords = [9.99, 10.0, 10.49, 10.5, 11.0, 11.49]
    assert cell_index(coords, 10.0, 0.5).tolist() == [-1, 0, 0, 1, 2, 2]
    assert [cell_index_scalar(x, 10.0, 0.5) for x in coords] == [-1, 0, 0, 1, 2, 2]


def test_float32_and_float64_positions_land_in_the_same_cell() -> None:
    x32 = np.array([0.3, 2.9999999, 7.1], np.float32)
    assert np.array_equal(cell_index(x32, 0.1, 0.1), cell_index(x32.astype(np.float64), 0.1, 0.1))


def test_the_south_and_west_edges_are_inside_the_north_and_east_outside() -> None:
    grid = GridSpec(-5.0, 20.0, 0.5, 4, 6)  # 2 m north, 3 m east
    i, j, inside = grid.cells([-5.0, -3.0, -5.0, -3.0001], [20.0, 20.0, 23.0, 22.9999])
    assert i.tolist() == [0, 4, 0, 3] and j.tolist() == [0, 0, 6, 5]
    assert inside.tolist() == [True, False, False, True]


def test_cell_centres_map_back_to_their_cells() -> None:
    grid = GridSpec(3.0, -2.0, 0.25, 5, 7)
    ii, jj = np.indices((grid.rows, grid.cols))
    i, j, inside = grid.cells(*grid.centre(ii, jj))
    assert inside.all() and np.array_equal(i, ii) and np.array_equal(j, jj)


def test_north_up_images_hold_cell_row_i_in_row_rows_minus_1_minus_i() -> None:
    grid = GridSpec(0.0, 0.0, 1.0, 3, 2)
    assert grid.north_up_row(np.array([0, 1, 2])).tolist() == [2, 1, 0]
    image = np.array([[1, 2], [3, 4], [5, 6]])  # row 0 is the north edge
    assert from_north_up(image).tolist() == [[5, 6], [3, 4], [1, 2]]
    # The warp's affine sends each pixel centre to the centre of its cell.
    a = grid.north_up_pixel_to_ground()
    rows, cols = np.indices((3, 2))
    ne = np.stack([cols.ravel(), rows.ravel(), np.ones(6)]).T @ a.T
    i, j, inside = grid.cells(ne[:, 0], ne[:, 1])
    assert inside.all()
    assert np.array_equal(grid.north_up_row(i), rows.ravel()) and np.array_equal(j, cols.ravel())


def test_the_world_pixel_of_a_point_on_the_south_edge_is_inside() -> None:
    world = flat_world(size_px=40, mpp=0.25)  # 10 m square
    r, c, inside = world.pixel_of([0.0, 0.1, 9.9, 10.0, 2.5], [0.0, 0.1, 9.9, 0.0, 2.5])
    assert r.tolist()[:3] == [39, 39, 0] and c.tolist()[:3] == [0, 0, 39]
    assert inside.tolist() == [True, True, True, False, True]
    # On the edge between pixel rows 29 (north 2.5..2.75) and 30: the northern one.
    assert (int(r[4]), int(c[4])) == (29, 10)


def test_every_lookup_reads_the_same_cell() -> None:
    # A map whose cells hold distinct values, read at random points and at points on
    # cell edges by each user of the convention: they must all return layer[cell].
    grid = GridSpec(1.0, -3.0, 0.3, 20, 30)
    layer = np.arange(grid.rows * grid.cols, dtype=np.float32).reshape(grid.rows, grid.cols)
    pmap = PlanningMap(grid, layer / layer.max(), np.zeros(layer.shape, bool), layer.copy())
    rng = np.random.default_rng(1)
    n = np.concatenate([rng.uniform(0.5, 7.5, 200), 1.0 + 0.3 * rng.integers(0, 20, 50)])
    e = np.concatenate([rng.uniform(-3.5, 6.5, 200), -3.0 + 0.3 * rng.integers(0, 30, 50)])
    i, j, inside = grid.cells(n, e)
    expected = np.where(inside, layer[np.clip(i, 0, 19), np.clip(j, 0, 29)], -1.0)
    assert np.array_equal(sample(grid, layer, n, e, -1.0), expected)
    clearance, _ = sample_clearance_cost(pmap, n, e)
    assert np.array_equal(np.where(inside, clearance, -1.0), expected)
    assert np.all(clearance[~inside] == 0.0)  # off the map: no clearance
    looked_up = [
        _lookup(pmap, pmap.clearance_m, float(a), float(b), -1.0) for a, b in zip(n, e, strict=True)
    ]
    assert np.array_equal(np.array(looked_up), expected)
    assert (~inside).sum() > 10 and inside.sum() > 100


@pytest.mark.parametrize("size", [(1, 5), (5, 1)])
def test_a_grid_needs_two_cells_each_way(size: tuple[int, int]) -> None:
    with pytest.raises(ValueError, match="rows/cols"):
        GridSpec(0.0, 0.0, 1.0, *size)
