"""Where a flight's maps come from and go (companion/runtime/map_store.py)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from companion.core.grid import GridSpec
from companion.errors import ConfigError
from companion.mapping.fusion import empty_costmap
from companion.mapping.site_map import load_site_map, save_site_map, site_map_of
from companion.runtime.map_store import (
    check_site,
    final_map_path,
    keep_maps,
    prior_path,
    site_map_path,
)
from mission.model import parse_mission

GRID = GridSpec(0.0, 0.0, 1.0, 5, 5)


def flight_map(cell: tuple[int, int], weight: float = 1.0, cost: float = 1.0):  # type: ignore[no-untyped-def]
    c = empty_costmap(GRID)
    w = np.zeros((5, 5), np.float32)
    w[cell] = weight
    cmap = replace(c, weight=w, cost_sum=w * cost, time_s=30.0, frames=3)
    return site_map_of(cmap, "north-field", "test")


def test_the_prior_is_the_given_file_else_the_sites_map_when_there_is_one(tmp_path: Path) -> None:
    named = parse_mission("name: m\ngoal: [1, 2]\nsite_map: north-field\n")
    plain = parse_mission("name: 'My Mission'\ngoal: [1, 2]\n")
    given = tmp_path / "given.npz"
    assert prior_path(named, given, tmp_path) == given
    assert prior_path(named, None, tmp_path) is None  # no site map yet
    assert prior_path(named, None, None) is None
    save_site_map(tmp_path / "north-field.npz", flight_map((1, 1)))
    save_site_map(tmp_path / "my-mission.npz", flight_map((1, 1)))
    assert prior_path(named, None, tmp_path) == tmp_path / "north-field.npz"
    assert prior_path(plain, None, tmp_path) == tmp_path / "my-mission.npz"


def test_a_site_is_never_a_path_and_needs_a_maps_directory(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as info:
        site_map_path(tmp_path, "../x")
    assert info.value.field == "mission.site_map"
    named = parse_mission("name: m\ngoal: [1, 2]\nsite_map: north-field\n")
    with pytest.raises(ConfigError) as none:
        check_site(named, None)
    assert none.value.field == "mission.site_map"
    check_site(named, tmp_path)
    check_site(parse_mission("name: m\ngoal: [1, 2]\n"), None)  # no site named: fine


def test_each_flight_gets_its_own_file_next_to_the_log(tmp_path: Path) -> None:
    log = tmp_path / "flight.mcap"
    first = final_map_path(log, "North 1")
    assert first == tmp_path / "flight.north-1.map.npz"
    first.write_bytes(b"x")
    assert final_map_path(log, "North 1") == tmp_path / "flight.north-1.2.map.npz"


def test_the_sites_map_is_merged_after_each_mission(tmp_path: Path) -> None:
    mission = parse_mission("name: m\ngoal: [1, 2]\nsite_map: north-field\n")
    maps, log = tmp_path / "maps", tmp_path / "flight.mcap"
    one = keep_maps(flight_map((1, 1)), mission, log, maps)
    assert one.final == tmp_path / "flight.m.map.npz" and one.site == maps / "north-field.npz"
    assert one.unreadable_site is None
    two = keep_maps(flight_map((1, 1), 2.0, 0.0), mission, log, maps)
    assert two.final == tmp_path / "flight.m.2.map.npz"
    site = load_site_map(maps / "north-field.npz")
    # Both flights' evidence in the one cell (same frame, written seconds apart: no decay
    # worth the name): 1 + 2 observations, cost 1 + 0.
    assert site.header.flights == 2
    assert site.cmap.weight[1, 1] == pytest.approx(3.0, rel=1e-4)
    assert site.cmap.cost_sum[1, 1] == pytest.approx(1.0, rel=1e-4)
    assert load_site_map(two.final).cmap.weight[1, 1] == pytest.approx(2.0)
    # An unreadable site map is replaced by the flight's, and said so.
    (maps / "north-field.npz").write_bytes(b"broken")
    three = keep_maps(flight_map((2, 2)), mission, None, maps)
    assert three.final is None and three.unreadable_site is not None
    assert load_site_map(maps / "north-field.npz").header.flights == 1
