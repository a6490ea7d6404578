"""Lockstep flights and the site's maps: a second flight from the first one's saved map,
and building heights as obstacles (issue 21, points 6 and 7)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from companion.core.sitemap import DriftParams, World
from companion.core.taxonomy import CLASSES, class_index
from companion.mapping.site_map import load_site_map, save_site_map
from companion.perception.gate import GateWeights
from companion.runtime.config import WEIGHTS_DIR, AppConfig
from simtools.evaluation.lockstep import FlightResult, FlightSetup, GatePolicy, Models, fly
from sitl_mock.estimation import ZeroError
from tests.simtools.test_eval_flights import no_network

START, GOAL = (10.0, 30.0), (50.0, 30.0)


@pytest.fixture(scope="module")
def oracle_models() -> Models:
    # No network: an oracle flight must never call it.
    gate = GateWeights.load(WEIGHTS_DIR / "gate.json")
    return Models(no_network, gate, AppConfig().camera.model())


def world_with(
    water_ne_m: tuple[float, float, float, float] | None = None,
    tower_ne_m: tuple[float, float, float, float] | None = None,
    tower_m: float = 0.0,
    size_m: float = 60.0,
    mpp: float = 0.5,
) -> World:
    """Grass, with a water rectangle (unreliable) and a tower (heights only: its label
    stays grass) given as (north0, north1, east0, east1) metres."""
    n = round(size_m / mpp)
    north = size_m - (np.arange(n) + 0.5) * mpp  # row 0 is the north edge
    east = (np.arange(n) + 0.5) * mpp
    nn, ee = np.meshgrid(north, east, indexing="ij")
    water, grass = class_index("water"), class_index("grass")
    labels = np.full((n, n), grass, np.uint8)
    heights = np.zeros((n, n), np.float32)

    def inside(box: tuple[float, float, float, float]) -> np.ndarray:
        return (nn >= box[0]) & (nn < box[1]) & (ee >= box[2]) & (ee < box[3])

    if water_ne_m is not None:
        labels[inside(water_ne_m)] = water
    if tower_ne_m is not None:
        heights[inside(tower_ne_m)] = tower_m
    palette = np.array([c.rgb for c in CLASSES], np.uint8)
    rng = np.random.default_rng(0)
    ortho = np.clip(palette[labels] + rng.integers(-20, 20, (n, n, 3)), 0, 255).astype(np.uint8)
    return World(
        "site",
        mpp,
        51.0,
        0.0,
        0.0,
        frozenset({water}),
        1000.0,
        0.0,
        DriftParams(),
        labels,
        ortho,
        heights,
    )


def flight(world: World, models: Models, **kw: object) -> FlightResult:
    setup = FlightSetup(
        START,
        GOAL,
        planner="hierarchical",
        segmentation="oracle",
        gate=GatePolicy("always"),
        max_time_s=60.0,
    )
    prior_map = kw.pop("prior_map", None)
    return fly(world, replace(setup, **kw), models, lambda *_: ZeroError(), prior_map)  # type: ignore[arg-type]


# ------------------------------------------------------------------ point 6


def test_a_saved_site_map_loaded_into_a_second_flight_changes_its_path(
    oracle_models: Models,
    tmp_path: Path,
) -> None:
    """Water 24 m wide across the line, flown at 20 m with a camera looking straight down
    (28 m wide there): it sees the water and the grass beside it, but only 10 m ahead,
    and the first flight crosses it on its line; the second, from the first one's saved
    map, knows before take-off that the grass beside the water is good ground and flies
    round. (The app's forward-tilted camera sees the water 49 m ahead and flies round it
    the first time: the premise needs a camera that cannot.)"""
    nadir = replace(oracle_models, camera=replace(oracle_models.camera, mount_pitch_rad=0.0))
    oracle_models = nadir
    world = world_with(water_ne_m=(26.0, 34.0, 18.0, 42.0))
    first = flight(world, oracle_models, altitude_m=20.0)
    assert first.reached_true
    assert first.score.unreliable_m > 6.0  # it crossed the water (8 m deep on the line)
    assert np.abs(first.true_ne_m[:, 1] - START[1]).max() < 1.5  # on its line
    assert first.final_map is not None
    path = tmp_path / "first.npz"
    save_site_map(path, first.final_map)
    saved = load_site_map(path)
    # What the first flight saw: the water on its line and the grass beside it.
    g = saved.cmap.grid
    for east, water in ((0.0, True), (-14.0, False)):
        i, j, _ = g.cells(np.array([30.0 - START[0]]), np.array([east]))
        w = saved.cmap.weight[i[0], j[0]]
        assert w > 0 and bool(saved.cmap.cost_sum[i[0], j[0]] / w > 0.9) == water
    second = flight(world, oracle_models, altitude_m=20.0, prior="saved", prior_map=saved)
    assert second.reached_true
    # Another path: metres off the first one's line, and over less of the water.
    assert np.abs(second.true_ne_m[:, 1] - START[1]).max() > 5.0
    assert second.score.unreliable_m < first.score.unreliable_m - 4.0
    # Without the saved map the same setup flies the first flight again (repeatable).
    again = flight(world, oracle_models, altitude_m=20.0)
    assert np.array_equal(again.true_ne_m, first.true_ne_m)


def test_a_second_flight_without_a_saved_map_is_refused(oracle_models: Models) -> None:
    with pytest.raises(ValueError, match="saved"):
        flight(world_with(), oracle_models, prior="saved")


# ------------------------------------------------------------------ point 7


def test_no_building_taller_than_the_altitude_is_ever_entered(oracle_models: Models) -> None:
    """A 40 m tower on the straight line, flown at 25 m: its label is grass, no prior, so
    only the site map's heights make it an obstacle. Without them the flight goes
    straight through it (the check below can fail)."""
    tower = (22.0, 34.0, 24.0, 36.0)
    world = world_with(tower_ne_m=tower, tower_m=40.0)

    def heights_under(r: FlightResult) -> np.ndarray:
        row, col, inside = world.pixel_of(r.true_ne_m[:, 0], r.true_ne_m[:, 1])
        assert inside.all()
        return world.heights_m[row, col]

    known = flight(world, oracle_models, prior="none")
    assert known.reached_true
    assert heights_under(known).max() <= 25.0  # never inside the tower
    # Nor within the inflation radius (2 m) of it, with a cell of slack.
    n, e = known.true_ne_m[:, 0], known.true_ne_m[:, 1]
    dn = np.maximum(np.maximum(tower[0] - n, n - tower[1]), 0.0)
    de = np.maximum(np.maximum(tower[2] - e, e - tower[3]), 0.0)
    assert np.hypot(dn, de).min() > 2.0 - 1.0
    blind = flight(world, oracle_models, prior="none", heights=False)
    assert heights_under(blind).max() == 40.0  # straight through: nothing else knew it


# ------------------------------------------------------------------ the command


def test_eval_flights_prior_saved_flies_each_setup_twice(tmp_path: Path) -> None:
    import csv

    from companion.cli import main

    out = tmp_path / "saved"
    args = ["eval", "flights", "--worlds", "--random", "1", "--random-size-m", "40"]
    args += ["--planners", "dwa", "hierarchical", "--max-time-s", "40", "--prior", "saved"]
    assert main([*args, "--out", str(out)]) == 0
    rows = list(csv.DictReader((out / "flights.csv").read_text().splitlines()))
    got = [(r["group"], r["planner"], r["prior"]) for r in rows]
    assert got == [
        ("first-flight", "dwa", "none"),
        ("first-flight", "hierarchical", "none"),
        ("second-flight", "dwa", "saved"),
        ("second-flight", "hierarchical", "saved"),
    ]
    # The second flights' avoided share is against the second dwa flight.
    assert rows[3]["dwa_unreliable_m"] == rows[2]["unreliable_m"]
    maps = sorted(p.name for p in (out / "maps").iterdir())
    assert maps == [
        f"{g}-random-1000-{p}-seed0.npz"
        for g in ("first-flight", "second-flight")
        for p in ("dwa", "hierarchical")
    ]
    first = load_site_map(out / "maps" / "first-flight-random-1000-hierarchical-seed0.npz")
    assert first.header.written_by == "eval lockstep" and first.cmap.frames > 0
    assert "Prior saved:" in (out / "flights.md").read_text()
    assert "| hierarchical | 1 |" in (out / "flights.md").read_text()


def test_the_second_flight_section_states_the_target(oracle_models: Models) -> None:
    from simtools.evaluation.second_flight import second_flight_section, second_flights
    from simtools.evaluation.suite import Row, random_site

    site = random_site(3, 40.0)
    rows = []
    for planner in ("dwa", "hierarchical"):
        setup = FlightSetup(
            site.start_ne_m,
            site.goal_ne_m,
            planner=planner,
            segmentation="oracle",
            gate=GatePolicy("always"),
            max_time_s=40.0,
        )
        rows.append(Row("no-prior", site, fly(site.world, setup, oracle_models), None))
    second = second_flights(rows, oracle_models, log=lambda _: None)
    assert [r.result.setup.prior for r in second] == ["saved", "saved"]
    assert second[1].dwa is second[0].result
    text = "\n".join(second_flight_section(second, "*provenance*"))
    assert "## Second flight (from the first flight's saved map)" in text
    assert "### random-1003" in text and "*provenance*" in text
    share = second[1].avoided
    verdict = "met" if share >= 0.8 else "NOT met"
    assert f"target >= 0.8: random-1003 {share:.2f} ({verdict})" in text
