"""Saved maps: the file's round trip and its checks, the prior, the site's merge."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from companion.core.geodesy import ned_to_geodetic
from companion.core.grid import GridSpec
from companion.errors import ConfigError
from companion.mapping import site_map as site_map_module
from companion.mapping.fusion import CostMap, empty_costmap
from companion.mapping.site_map import (
    SiteMap,
    SiteMapHeader,
    load_site_map,
    save_site_map,
    site_map_of,
)
from companion.mapping.site_prior import (
    add_prior,
    frame_offset_ne_m,
    merge,
    own_evidence,
    union_grid,
)

GRID = GridSpec(-5.0, -3.0, 1.0, 6, 4)


def evidence_map(grid: GridSpec = GRID, seed: int = 0) -> CostMap:
    rng = np.random.default_rng(seed)
    shape = (grid.rows, grid.cols)
    w = rng.uniform(0.0, 6.0, shape).astype(np.float32)
    share = rng.uniform(0.0, 1.0, (3, *shape)).astype(np.float32)
    static = rng.uniform(size=shape) < 0.3
    return CostMap(grid, share[0] * w, w, share[1] * w, share[2] * w, static, 41.5, 17)


def test_a_saved_map_loads_back_exactly(tmp_path: Path) -> None:
    heights = np.full((GRID.rows, GRID.cols), np.nan, np.float32)
    heights[2, 1] = 31.5
    saved = site_map_of(evidence_map(), "north-field", "test", (51.25, -1.5), heights)
    path = tmp_path / "m.npz"
    save_site_map(path, saved)
    back = load_site_map(path)
    assert back.header == saved.header
    assert back.cmap.grid == GRID
    for name in ("cost_sum", "weight", "obstacle_sum", "shadow_sum", "static_obstacles"):
        assert np.array_equal(getattr(back.cmap, name), getattr(saved.cmap, name)), name
    assert (back.cmap.time_s, back.cmap.frames) == (41.5, 17)
    assert back.heights_m is not None
    assert np.array_equal(back.heights_m, heights, equal_nan=True)
    assert [p.name for p in tmp_path.iterdir()] == ["m.npz"]  # no temporary left


def test_a_failed_write_leaves_the_old_file_whole(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "m.npz"
    save_site_map(path, site_map_of(evidence_map(), "a", "test"))
    before = path.read_bytes()

    def broken(*_: object, **__: object) -> None:
        raise OSError("disk full")

    monkeypatch.setattr(site_map_module.np, "savez_compressed", broken)
    with pytest.raises(OSError, match="disk full"):
        save_site_map(path, site_map_of(evidence_map(seed=1), "b", "test"))
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["m.npz"]


def _write(path: Path, header: dict[str, object], **arrays: np.ndarray) -> None:
    np.savez(path, header=np.array(json.dumps(header)), **arrays)  # type: ignore[arg-type]


def _valid(tmp_path: Path) -> tuple[dict[str, object], dict[str, np.ndarray]]:
    path = tmp_path / "ok.npz"
    save_site_map(path, site_map_of(evidence_map(), "s", "test"))
    with np.load(path) as f:
        header = json.loads(str(f["header"][()]))
        arrays = {k: f[k] for k in f.files if k != "header"}
    return header, arrays


@pytest.mark.parametrize(
    ("change", "field"),
    [
        (lambda h, a: h.update(version=2), "site_map.version"),
        (lambda h, a: h.update(format="other"), "site_map.format"),
        (lambda h, a: h["grid"].update(rows=7), "site_map.cost_sum"),
        (lambda h, a: h["grid"].update(resolution_m=-1.0), "site_map.grid.resolution_m"),
        (lambda h, a: h["grid"].update(rows=10_000, cols=10_000), "site_map.grid"),
        (lambda h, a: h.update(frames="many"), "site_map.frames"),
        (lambda h, a: h.update(origin_lat_deg=1.0), "site_map.origin_lat_deg"),
        (lambda h, a: a.pop("shadow_sum"), "site_map.shadow_sum"),
        (lambda h, a: a.update(weight=a["weight"][:, :3]), "site_map.weight"),
        (lambda h, a: a.update(weight=-a["weight"]), "site_map.weight"),
        (lambda h, a: a.update(cost_sum=a["weight"] + 1.0), "site_map.cost_sum"),
        (lambda h, a: a.update(static_obstacles=a["weight"]), "site_map.static_obstacles"),
        (lambda h, a: a.update(heights_m=-np.ones_like(a["weight"])), "site_map.heights_m"),
    ],
)
def test_a_bad_file_is_refused_naming_the_field(tmp_path: Path, change, field: str) -> None:  # type: ignore[no-untyped-def]
    header, arrays = _valid(tmp_path)
    change(header, arrays)
    path = tmp_path / "bad.npz"
    _write(path, header, **arrays)
    with pytest.raises(ConfigError) as info:
        load_site_map(path)
    assert info.value.field == field, info.value


def test_a_file_that_is_no_npz_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "x.npz"
    path.write_bytes(b"not a zip")
    with pytest.raises(ConfigError) as info:
        load_site_map(path)
    assert info.value.field == "site_map"
    with pytest.raises(ConfigError) as missing:
        load_site_map(tmp_path / "none.npz")
    assert missing.value.field == "site_map"


# ------------------------------------------------------------------ the prior


def one_cell_map(grid: GridSpec, cells: dict[tuple[int, int], tuple[float, float]]) -> CostMap:
    """Evidence in the given cells: (i, j) -> (weight, mean cost); obstacle share 0.25,
    shadow share 0.5."""
    c = empty_costmap(grid)
    w, cost = np.zeros((grid.rows, grid.cols), np.float32), np.zeros_like(c.weight)
    for (i, j), (weight, mean) in cells.items():
        w[i, j], cost[i, j] = weight, weight * mean
    return replace(c, weight=w, cost_sum=cost, obstacle_sum=0.25 * w, shadow_sum=0.5 * w)


def test_the_prior_is_capped_at_w_observations_and_keeps_the_means() -> None:
    saved = SiteMap(
        SiteMapHeader("s", "test", "2026-01-01T00:00:00Z"),
        one_cell_map(GRID, {(1, 1): (8.0, 0.75), (2, 2): (1.0, 0.25)}),
    )
    out = add_prior(empty_costmap(GRID), saved, (0.0, 0.0), weight=2.0)
    # By hand: 8 observations capped to 2 (scale 1/4): cost 2 x 0.75; 1 stays 1.
    assert out.weight[1, 1] == pytest.approx(2.0)
    assert out.cost_sum[1, 1] == pytest.approx(1.5)
    assert out.obstacle_sum[1, 1] == pytest.approx(0.5)
    assert out.shadow_sum[1, 1] == pytest.approx(1.0)
    assert out.weight[2, 2] == pytest.approx(1.0) and out.cost_sum[2, 2] == pytest.approx(0.25)
    assert out.weight.sum() == pytest.approx(3.0)  # nothing anywhere else
    assert out.frames == 0 and out.time_s == 0.0


def test_the_prior_is_placed_by_the_frames_origins() -> None:
    # The new flight's home lies 3 m north and 2 m east of the saved map's home: the saved
    # cell (i, j) is the new cell (i - 3, j - 2) (1 m cells).
    saved_origin = (51.0, 0.5)
    lat, lon, _ = ned_to_geodetic(3.0, 2.0, 0.0, *saved_origin, 0.0)
    offset = frame_offset_ne_m(saved_origin, (lat, lon))
    assert offset == pytest.approx((3.0, 2.0), abs=1e-6)
    grid = GridSpec(-10.0, -10.0, 1.0, 20, 20)
    saved = SiteMap(
        SiteMapHeader("s", "test", "2026-01-01T00:00:00Z", origin_lat_deg=51.0, origin_lon_deg=0.5),
        one_cell_map(grid, {(12, 15): (1.0, 0.5)}),
    )
    out = add_prior(empty_costmap(grid), saved, offset, weight=2.0)
    assert np.argwhere(out.weight > 0).tolist() == [[9, 13]]
    assert frame_offset_ne_m(None, (lat, lon)) == (0.0, 0.0)


def test_own_evidence_takes_out_the_decayed_prior() -> None:
    start = one_cell_map(GRID, {(0, 0): (2.0, 1.0)})
    # Half-life 10 s, first keyframe at 5 s, the last at 15 s: the prior is worth 2 x 0.5;
    # the camera added 3 observations of cost 0 there.
    final = replace(one_cell_map(GRID, {(0, 0): (4.0, 0.25)}), time_s=15.0, frames=3)
    own = own_evidence(final, start, 5.0, 10.0)
    assert own.weight[0, 0] == pytest.approx(3.0)
    assert own.cost_sum[0, 0] == pytest.approx(0.0, abs=1e-6)
    nothing = own_evidence(final, start, None, 10.0)
    assert not nothing.weight.any()


# ------------------------------------------------------------------ the site's map


def test_a_merge_sums_the_evidence_on_a_grid_covering_both() -> None:
    origin = (10.0, 20.0)
    header = SiteMapHeader("s", "test", "2026-01-01T00:00:00Z", 0.0, 5, 1, *origin)
    site = SiteMap(header, one_cell_map(GRID, {(0, 0): (3.0, 1.0)}))
    # The second flight's home lies 10 m north of the first's.
    lat, lon, _ = ned_to_geodetic(10.0, 0.0, 0.0, *origin, 0.0)
    fheader = replace(header, origin_lat_deg=lat, origin_lon_deg=lon, frames=4)
    # Its cell (0, 0) (north -5..-4 in its frame) is north 5..6 in the site's: site row 10;
    # its cell (5, 0) (north 0..1 in its frame) is north 10..11: row 15.
    flight = SiteMap(fheader, one_cell_map(GRID, {(0, 0): (1.0, 0.0), (5, 0): (2.0, 0.5)}))
    merged = merge(site, flight)
    g = merged.cmap.grid
    assert (g.origin_north_m, g.origin_east_m, g.rows, g.cols) == (-5.0, -3.0, 16, 4)
    assert union_grid(GRID, GRID, (10.0, 0.0)) == g
    w = merged.cmap.weight
    assert np.argwhere(w > 0).tolist() == [[0, 0], [10, 0], [15, 0]]
    assert w[0, 0] == pytest.approx(3.0) and merged.cmap.cost_sum[0, 0] == pytest.approx(3.0)
    assert w[10, 0] == pytest.approx(1.0) and merged.cmap.cost_sum[10, 0] == pytest.approx(0.0)
    assert w[15, 0] == pytest.approx(2.0) and merged.cmap.cost_sum[15, 0] == pytest.approx(1.0)
    assert (merged.header.flights, merged.header.frames) == (2, 9)
    assert merged.header.origin == origin  # the site map's frame stays
    assert not merged.cmap.static_obstacles.any()


def test_a_merge_decays_the_old_map_by_its_age_and_caps_the_sum() -> None:
    header = SiteMapHeader("s", "test", "2026-01-01T00:00:00Z")
    site = SiteMap(header, one_cell_map(GRID, {(1, 1): (4.0, 1.0), (2, 2): (20.0, 1.0)}))
    two_weeks = replace(header, written_utc="2026-01-15T00:00:00Z")
    flight = SiteMap(two_weeks, one_cell_map(GRID, {(1, 1): (2.0, 0.0)}))
    merged = merge(site, flight, half_life_days=14.0, cap=8.0)
    # By hand: 4 x 0.5 + 2 = 4 observations, cost 2 x 1 + 0 = 2; 20 x 0.5 = 10 -> capped 8.
    assert merged.cmap.weight[1, 1] == pytest.approx(4.0)
    assert merged.cmap.cost_sum[1, 1] == pytest.approx(2.0)
    assert merged.cmap.weight[2, 2] == pytest.approx(8.0)
    assert merged.cmap.cost_sum[2, 2] == pytest.approx(8.0)
    first = merge(None, flight)
    assert np.array_equal(first.cmap.weight, flight.cmap.weight)
