"""Camera-only flights (issue 21): with no prior, only what the camera has seen.

Each flight is the lockstep evaluation's (the app's per-cycle steps, the mock's
renderer and dynamics), the hierarchical planner, true labels for what the
camera looked at (oracle segmentation, every frame) and no drift, over a world
made here: grass with one band of water (cost 1.0) across the route.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import numpy.typing as npt
import pytest

from companion.core.sitemap import World
from companion.perception.gate import GateWeights
from companion.runtime.config import WEIGHTS_DIR, AppConfig
from simtools.evaluation.lockstep import FlightResult, FlightSetup, GatePolicy, Models, fly
from sitl_mock.estimation import ZeroError
from tests.worlds import flat_world

SIZE_M = 80.0
BAND_M = (40.0, 46.0)  # north
GAP_M = (50.0, 58.0)  # east, 10 to 18 m off the straight line
START, GOAL = (10.0, 40.0), (72.0, 40.0)


def band_world(gap: bool, mpp: float = 0.5) -> World:
    """Grass with the band of water across the route, a gap in it where ``gap``."""
    n0, n1 = BAND_M
    if gap:
        water = (("water", n0, n1, 0.0, GAP_M[0]), ("water", n0, n1, GAP_M[1], SIZE_M))
    else:
        water = (("water", n0, n1, 0.0, SIZE_M),)
    return flat_world(round(SIZE_M / mpp), mpp, patches=water)


def no_network(_: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
    raise AssertionError("the learned segmenter was called on an oracle flight")


@pytest.fixture(scope="module")
def models() -> Models:
    gate = GateWeights.load(WEIGHTS_DIR / "gate.json")
    return Models(no_network, gate, AppConfig().camera.model())


def camera_only(world: World, models: Models, **setup: object) -> FlightResult:
    flight = FlightSetup(
        START,
        GOAL,
        planner="hierarchical",
        segmentation="oracle",
        gate=GatePolicy("always"),
        prior="none",
        max_time_s=90.0,
        record_planner=True,
    )
    return fly(world, replace(flight, **setup), models, lambda *_: ZeroError())  # type: ignore[arg-type]


def over_band(r: FlightResult) -> npt.NDArray[np.bool_]:
    n = r.true_ne_m[:, 0]
    return (n >= BAND_M[0]) & (n < BAND_M[1])


@pytest.fixture(scope="module")
def gap_flight(models: Models) -> FlightResult:
    return camera_only(band_world(gap=True), models)


@pytest.fixture(scope="module")
def band_flight(models: Models) -> FlightResult:
    return camera_only(band_world(gap=False), models)


def test_a_gap_the_camera_sees_before_the_band_is_where_it_crosses(
    gap_flight: FlightResult,
) -> None:
    r = gap_flight
    assert r.reached and r.reached_true
    inside = over_band(r)
    assert inside.any()  # it did cross the band's rows
    east = r.true_ne_m[inside, 1]
    # Every point over the band's rows lies in the gap (half a metre for the scoring's
    # resolution): it flew through, not over the water.
    assert east.min() >= GAP_M[0] - 0.5 and east.max() <= GAP_M[1] + 0.5
    assert r.score.unreliable_m < 0.5


def test_a_band_without_a_gap_is_crossed_square_at_speed_never_hovering(
    band_flight: FlightResult,
) -> None:
    r = band_flight
    assert r.reached and r.reached_true
    width = BAND_M[1] - BAND_M[0]
    # Square: what it flew over water is the band's width (within a planner step at
    # each edge, 0.4 m), not the longer slant of an oblique crossing.
    assert width - 0.5 <= r.score.unreliable_m <= width + 1.0
    inside = np.flatnonzero(over_band(r))
    seg = r.true_ne_m[inside[0] : inside[-1] + 1]
    heading = np.degrees(np.arctan2(np.diff(seg[:, 1]), np.diff(seg[:, 0])))
    assert np.abs(heading).max() < 20.0
    speed = np.hypot(*np.diff(r.true_ne_m, axis=0).T) / np.diff(r.times_s)
    # At speed over the water: the mean there at least 80 % of the cruise speed.
    cruise = r.setup.cruise_m_s
    assert speed[inside[0] : inside[-1]].mean() >= 0.8 * cruise
    # Never hovering between the first second and the arrival's braking: 0.5 m/s or more.
    t = r.times_s[1:]
    flying = (t > 1.0) & (t < t[-1] - 3.0)
    assert speed[flying].min() >= 0.5


def stopping_speed(distance_m: float, delay_s: float, decel_m_s2: float) -> float:
    # v delay + v^2 / (2 decel) = d, solved for v by the quadratic formula.
    a = 1.0 / (2.0 * decel_m_s2)
    return (-delay_s + math.sqrt(delay_s**2 + 4.0 * a * distance_m)) / (2.0 * a)


def test_heading_into_unseen_ground_it_is_never_faster_than_the_seen_distance_allows(
    models: Models,
) -> None:
    # At 8 m/s cruise a nadir camera at 25 m sees about 13 m ahead: that allows
    # 2 (sqrt(1 + 13) - 1) = 5.5 m/s (1 s delay, 2 m/s^2), so the bound must bind.
    nadir = replace(models, camera=replace(models.camera, mount_pitch_rad=0.0))
    r = camera_only(band_world(gap=False), nadir, cruise_m_s=8.0)
    log = [rec for rec in r.planner_log if rec["admissible"]]
    assert len(log) > 0.9 * len(r.planner_log) > 100
    assert all(rec["seen_ahead_m"] is not None for rec in log)
    decel_per_cycle = 2.0 * 0.1  # max_accel_m_s2 x dt_s: the most it can slow in a cycle
    previous = 0.0
    for rec in log:
        allowed = stopping_speed(rec["seen_ahead_m"], 1.0, 2.0)
        # Within the bound (0.3 m/s for the one period's turn: the bound is taken along
        # the heading after it), or braking as hard as the vehicle can toward it.
        assert rec["forward_m_s"] <= max(allowed + 0.3, previous - decel_per_cycle + 1e-6), rec
        previous = rec["forward_m_s"]
    # The bound did bind: the cruise speed was never reached, and heading into the band
    # it flew at the speed the seen ground allowed (within 0.5 m/s), not slower.
    fastest = max(rec["forward_m_s"] for rec in log)
    assert 4.5 < fastest < 7.0
    assert min(stopping_speed(rec["seen_ahead_m"], 1.0, 2.0) for rec in log) < 6.0
