"""``companion eval flights``: a tiny lockstep evaluation, run twice (issue 13)."""

from __future__ import annotations

import csv
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest

from companion.cli import main
from companion.core.sitemap import DriftParams, World
from companion.core.taxonomy import CLASSES, class_index
from companion.perception.gate import GateWeights
from companion.runtime.config import WEIGHTS_DIR, AppConfig
from simtools.evaluation.lockstep import (
    DriftFactory,
    FlightResult,
    FlightSetup,
    GatePolicy,
    Models,
    flight_bound,
    fly,
    on_unreliable,
)
from simtools.evaluation.metrics import score_track
from simtools.evaluation.run import (
    AllFlights,
    AllOptions,
    Provenance,
    machine,
    seeded_markdown,
    wall_clock_markdown,
)
from simtools.evaluation.suite import Row, Site, load_models, random_site
from sitl_mock.dynamics import VehicleState
from sitl_mock.estimation import EstimateError, ZeroError

TINY = ["eval", "flights", "--worlds", "--random", "1", "--random-size-m", "40"]
TINY += ["--planners", "dwa", "hierarchical", "--seeds", "1", "--max-time-s", "40"]


def test_a_tiny_evaluation_repeats_byte_for_byte(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    for run in ("a", "b"):
        assert main([*TINY, "--out", str(tmp_path / run)]) == 0
    first = (tmp_path / "a" / "flights.csv").read_bytes()
    assert first == (tmp_path / "b" / "flights.csv").read_bytes()
    # The tables (seed-determined only) repeat too.
    table = (tmp_path / "a" / "flights.md").read_bytes()
    assert table == (tmp_path / "b" / "flights.md").read_bytes()
    rows = list(csv.DictReader(first.decode().splitlines()))
    assert [r["planner"] for r in rows] == ["dwa", "hierarchical"]
    for r in rows:
        # 20 m to 40 m - 10 m on both axes: 28.3 m in a straight line.
        assert float(r["flight_m"]) >= 28.3 - 3.0 - 0.5  # the goal tolerance is 3 m
        assert 0 <= float(r["unreliable_m"]) <= float(r["flight_m"])
        assert 0 < int(r["keyframes"]) <= int(r["frames"])
        assert float(r["bound_unreliable_m"]) <= float(r["dwa_unreliable_m"]) + 1e-6
        assert r["reached_true"] == str(float(r["goal_error_m"]) <= 3.0).lower()
    assert rows[0]["avoided"] in ("0.000", "nan")  # dwa against itself (nan: none avoidable)
    assert (tmp_path / "a" / "timings.csv").exists()
    assert "| dwa | 1 |" in (tmp_path / "a" / "flights.md").read_text()
    assert "flights=2 reached=2/2" in capsys.readouterr().out


@pytest.fixture(scope="module")
def flight():  # type: ignore[no-untyped-def]
    # Random world 3: this flight crosses unreliable ground (about 7 m of 25; world 0's
    # crosses none, which no unreliable-length check can tell from a broken lookup).
    site = random_site(3, 40.0)
    setup = FlightSetup(site.start_ne_m, site.goal_ne_m, planner="dwa", seed=3, max_time_s=40.0)
    return site, fly(site.world, setup, load_models())


def test_the_flight_is_scored_from_its_own_true_track(flight) -> None:  # type: ignore[no-untyped-def]
    site, r = flight
    world = site.world
    # An oracle written out here, not the scoring's lookup: the point's cell counted
    # from the south-west corner (floor: a point on an edge is in the cell north or
    # east of it), the label image's row 0 at the north edge, and the world's classes.
    # Random worlds have no GPS shadow, so the classes alone decide.
    assert world.shadow_radius_m == 0.0
    rows, cols = world.labels.shape

    def unreliable_at(north_m: float, east_m: float) -> bool:
        i = math.floor(north_m / world.metres_per_pixel)
        j = math.floor(east_m / world.metres_per_pixel)
        inside = 0 <= i < rows and 0 <= j < cols
        return inside and int(world.labels[rows - 1 - i, j]) in world.unreliable_classes

    length = bad_length = 0.0
    for k in range(1, len(r.true_ne_m)):
        d = math.dist(r.true_ne_m[k - 1], r.true_ne_m[k])
        length += d
        bad_length += d if unreliable_at(*r.true_ne_m[k]) else 0.0
    assert 0.0 < bad_length < length  # the flight crossed some unreliable ground
    assert r.score.flight_m == pytest.approx(length)
    assert r.score.unreliable_m == pytest.approx(bad_length)
    errors = [math.dist(a, b) for a, b in zip(r.true_ne_m, r.est_ne_m, strict=True)]
    assert r.score.rms_error_m == pytest.approx(math.sqrt(sum(e * e for e in errors) / len(errors)))
    assert r.reached
    assert r.goal_error_m <= 3.0 + max(errors) + 0.5


# A hand-made 6 m x 4 m world, 1 m a pixel, north up (G grass, W water, C car, T a 50 m
# tower on grass); unreliable: water and cars, and the GPS shadow within 1.2 m of
# buildings of 40 m or more (the tower's own pixel and the two pixels 1 m beside it; the
# diagonal ones are 1.4 m away):
#
#   north 3-4 m   G G G G G G
#   north 2-3 m   G W W G G G
#   north 1-2 m   G G G G C G      <- east 5-6 m: 1 m north of the tower, in its shadow
#   north 0-1 m   G G G G G T
#                 east 0 ... 6 m
#
# The track below, its segments, and whether each END point is unreliable (a segment
# counts when its end point lies on unreliable ground):
#   (0.5, 0.5) start                              grass
#   (2.5, 0.5)   2                                grass       -
#   (2.5, 2.5)   2                                water       2
#   (1.5, 4.5)   sqrt(1 + 4) = sqrt 5             car         sqrt 5
#   (1.5, 5.5)   1                                shadow      1
#   (0.5, 3.5)   sqrt 5                           grass, 2 m from the tower   -
#   (7.0, 3.5)   6.5                              off the world: reliable (unknown)   -
# flown: 2 + 2 + sqrt 5 + 1 + sqrt 5 + 6.5 = 11.5 + 2 sqrt 5; unreliable: 3 + sqrt 5.
HAND_TRACK = [(0.5, 0.5), (2.5, 0.5), (2.5, 2.5), (1.5, 4.5), (1.5, 5.5), (0.5, 3.5), (7.0, 3.5)]
HAND_UNRELIABLE = [False, False, True, True, True, False, False]


def hand_world() -> World:
    g, w, c = class_index("grass"), class_index("water"), class_index("car")
    labels = np.array(
        [
            [g, g, g, g, g, g],
            [g, w, w, g, g, g],
            [g, g, g, g, c, g],
            [g, g, g, g, g, g],
        ],
        np.uint8,
    )
    heights = np.zeros((4, 6), np.float32)
    heights[3, 5] = 50.0
    return World(
        "hand",
        1.0,
        51.0,
        0.0,
        0.0,
        frozenset({w, c}),
        40.0,
        1.2,
        DriftParams(),
        labels,
        np.zeros((4, 6, 3), np.uint8),
        heights,
    )


def test_a_hand_made_track_scores_the_unreliable_length_worked_out_by_hand() -> None:
    world = hand_world()
    track = np.array(HAND_TRACK, np.float64)
    bad = on_unreliable(world, track)
    assert bad.tolist() == HAND_UNRELIABLE
    score = score_track(np.arange(len(track), dtype=np.float64), track, track, bad)
    assert score.flight_m == pytest.approx(11.5 + 2 * math.sqrt(5))
    assert score.unreliable_m == pytest.approx(3 + math.sqrt(5))
    assert (score.rms_error_m, score.duration_s) == (0.0, 6.0)
    # On the water's south edge (north 2 m) the point is in the cell north of it.
    assert on_unreliable(world, np.array([[2.0, 1.5], [1.999, 1.5]])).tolist() == [True, False]


def test_the_estimate_drifts_away_from_the_truth(flight) -> None:  # type: ignore[no-untyped-def]
    _, r = flight
    # The planner flew on the estimate (the mock's drift model), not on the truth.
    assert r.score.rms_error_m > 0.01
    assert not np.allclose(r.true_ne_m[1:], r.est_ne_m[1:])
    assert r.score.duration_s == pytest.approx(r.times_s[-1])


def test_every_k_segments_exactly_every_kth_frame() -> None:
    site = random_site(0, 40.0)
    setup = FlightSetup(
        site.start_ne_m,
        site.goal_ne_m,
        planner="dwa",
        gate=GatePolicy("every-k", every_k=4),
        segmentation="oracle",
        max_time_s=10.0,
    )
    r = fly(site.world, setup, load_models())
    assert r.keyframes == math.ceil(r.frames / 4)


def test_an_altitude_error_is_corrected_by_the_apps_hold() -> None:
    """Started 0.5 m below its 25 m: the lockstep flies the app's own step, whose hold is
    0.8 /s per metre of error; with the mock's 0.15 s velocity lag the loop's roots are
    real (-0.93 and -5.74 /s: no overshoot), about 0.006 m of error is left after 5 s in
    theory, and 0.05 m allows for the 10 Hz hold and the jerk limit. An inverted sign
    would end metres low."""
    site = random_site(0, 40.0)
    setup = FlightSetup(
        site.start_ne_m,
        site.goal_ne_m,
        planner="dwa",
        segmentation="oracle",
        max_time_s=5.0,
        start_altitude_m=24.5,
    )
    r = fly(site.world, setup, load_models())
    assert r.true_altitude_m[0] == pytest.approx(24.5)
    assert r.times_s[-1] == pytest.approx(5.0)  # flown the whole 5 s
    assert abs(r.true_altitude_m[-1] - 25.0) < 0.05
    assert max(r.true_altitude_m) < 25.0 + 1e-3  # no overshoot
    assert all(np.diff(r.true_altitude_m) >= -1e-9)  # climbing only


# ------------------------------------------------------------------ crafted flights
#
# A 60 m x 60 m world of grass with one band of water (unreliable) from 28 m to 34 m
# north, across the whole width; flown straight north from (10, 30) to (50, 30), so
# that the band is crossed perpendicularly: 6 m of unreliable ground, by hand.

BAND_M = (28.0, 34.0)
START, GOAL = (10.0, 30.0), (50.0, 30.0)


def band_world(size_m: float = 60.0, mpp: float = 0.5) -> World:
    n = round(size_m / mpp)
    north = size_m - (np.arange(n) + 0.5) * mpp  # row 0 is the north edge
    water, grass = class_index("water"), class_index("grass")
    labels = np.full((n, n), grass, np.uint8)
    labels[(north >= BAND_M[0]) & (north < BAND_M[1])] = water
    palette = np.array([c.rgb for c in CLASSES], np.uint8)
    rng = np.random.default_rng(0)
    ortho = np.clip(palette[labels] + rng.integers(-20, 20, (n, n, 3)), 0, 255).astype(np.uint8)
    return World(
        "band",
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
        np.zeros((n, n), np.float32),
    )


class ConstantOffset:
    """The estimate is the truth plus a fixed horizontal offset (metres, north/east)."""

    def __init__(self, north_m: float, east_m: float) -> None:
        self.offset = np.array([north_m, east_m, 0.0])

    def step(self, truth: VehicleState, dt_s: float) -> EstimateError:
        return EstimateError(position_offset_ned_m=self.offset.copy())


def no_network(_: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
    raise AssertionError("the learned segmenter was called on an oracle flight")


@pytest.fixture(scope="module")
def oracle_models() -> Models:
    # No network: an oracle flight must never call it. The camera looks straight down
    # (the app's, untilted): the band flights' hand-worked figures (a 26 m footprint
    # centred under the vehicle, every cell within the map-error radius of the track
    # seen) assume it; the default tilt never sees the ground behind the start.
    gate = GateWeights.load(WEIGHTS_DIR / "gate.json")
    return Models(no_network, gate, replace(AppConfig().camera.model(), mount_pitch_rad=0.0))


def band_flight(
    models: Models, drift: DriftFactory, prior: str = "none"
) -> tuple[World, FlightResult]:
    world = band_world()
    setup = FlightSetup(
        START,
        GOAL,
        planner="dwa",
        segmentation="oracle",
        gate=GatePolicy("always"),
        prior=prior,
        max_time_s=30.0,
    )
    return world, fly(world, setup, models, drift)


def test_the_planner_flies_on_the_estimate_not_on_the_truth(oracle_models: Models) -> None:
    offset = np.array([6.0, 5.0])
    _, r = band_flight(oracle_models, lambda *_: ConstantOffset(*offset))
    # The estimate is the truth plus the offset (from the first physics step on).
    assert np.allclose(r.est_ne_m[1:] - r.true_ne_m[1:], offset)
    assert r.reached
    # The planner stopped where its ESTIMATE is within the 3 m tolerance of the goal, so
    # the TRUE end point is off by the offset: 7.8 m away, beyond the tolerance. Fed the
    # truth, it would end within 3 m of the goal and fail both checks.
    assert math.dist(r.true_ne_m[-1] + offset, GOAL) <= 3.0 + 1e-6
    assert r.goal_error_m >= float(np.hypot(*offset)) - 3.0 - 1e-6
    assert not r.reached_true
    # The frames were placed with the (offset) estimate: the map is off by 7.8 m.
    assert r.map_error > 0.1


@pytest.fixture(scope="module")
def dense(oracle_models: Models) -> tuple[World, FlightResult]:
    """The band flight with no drift, the `always` gate and oracle segmentation."""
    return band_flight(oracle_models, lambda *_: ZeroError())


def test_a_crafted_flight_crosses_the_unreliable_distance_computed_by_hand(
    dense: tuple[World, FlightResult],
) -> None:
    _, r = dense
    # Straight north from 10 m to 1.5 m short of 50 m (half the 3 m tolerance, where the
    # goal counts as reached): 38.5 m flown, 6 m of it over the band; a planner period
    # moves 0.4 m (4 m/s at 10 Hz), the scoring's resolution.
    assert r.score.flight_m == pytest.approx(38.5, abs=0.6)
    assert r.score.unreliable_m == pytest.approx(BAND_M[1] - BAND_M[0], abs=0.6)
    assert np.abs(r.true_ne_m[:, 1] - START[1]).max() < 0.5  # it did fly straight
    assert r.reached and r.reached_true
    assert r.score.rms_error_m == 0.0
    # The `always` gate segments every frame (the oracle's labels: the network never ran).
    assert r.keyframes == r.frames > 0
    assert len(r.segment_ms) == r.keyframes
    # With no drift and true labels seen from every frame, the map the planner ends with
    # is close to the true cost map (unseen ground holds the prior, 0.5 off or more);
    # placing the frames anywhere else, or labelling them wrongly, takes this up.
    assert r.map_error < 0.03


def test_the_map_error_sees_a_map_that_misses_what_the_camera_saw(
    oracle_models: Models, dense: tuple[World, FlightResult]
) -> None:
    # The same flight with every-50 (a keyframe each 5 s, 20 m of flight, against a
    # footprint 26 m long): the map error must not be smaller than with every frame.
    world = band_world()
    setup = FlightSetup(
        START,
        GOAL,
        planner="dwa",
        segmentation="oracle",
        gate=GatePolicy("every-k", every_k=50),
        max_time_s=30.0,
    )
    sparse = fly(world, setup, oracle_models, lambda *_: ZeroError())
    _, every = dense
    assert sparse.keyframes < every.keyframes
    assert sparse.map_error > every.map_error


def test_the_seeded_tables_do_not_depend_on_the_wall_clock(
    dense: tuple[World, FlightResult], tmp_path: Path
) -> None:
    # The same flights with other wall-clock figures (as another run on a busy machine
    # would time them): every table above the wall-clock section is the same bytes; the
    # wall-clock section itself is not.
    world, r = dense
    site = Site("band", world, START, GOAL, flight_bound(world, START, GOAL))
    slow = replace(r, wall_s=r.wall_s * 7.0, segment_ms=(55.0,), cycle_ms=(9.0, 11.0))
    prov = Provenance("companion eval all", machine())
    texts = []
    for x in (r, slow):
        rows = [Row("main", site, x, x)]
        f = AllFlights(rows, rows, rows, rows, rows)
        seeded = seeded_markdown(
            f,
            AllOptions(seeds=1, random=1),
            prov,
            tmp_path / "r.md",
            tmp_path,
            [],
            ["## Keyframe gate", ""],
        )
        wall = wall_clock_markdown(f, x.wall_s, prov, "0")
        texts.append(("\n".join(seeded), "\n".join(wall)))
    assert texts[0][0] == texts[1][0]
    assert texts[0][1] != texts[1][1]
    assert "Wall clock (not reproducible)" in texts[0][1]
    assert "## Wall clock" not in texts[0][0]
