"""Flat-earth conversion against values worked out by hand."""

from __future__ import annotations

import math

import pytest

from companion.core.geodesy import EARTH_RADIUS_M, geodetic_to_ned, ned_to_geodetic

# One degree of arc on the 6 378 137 m sphere: 2 * pi * 6 378 137 / 360 m.
DEGREE_M = 111_319.490_793_273_57


def test_the_radius_is_wgs84_equatorial() -> None:
    assert EARTH_RADIUS_M == 6_378_137.0
    assert 2 * math.pi * EARTH_RADIUS_M / 360 == pytest.approx(DEGREE_M, rel=1e-15)


@pytest.mark.parametrize(
    ("ned_m", "ref", "expected"),
    [
        # A degree north is DEGREE_M at any latitude.
        ((DEGREE_M, 0.0, 0.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0)),
        ((DEGREE_M, 0.0, 0.0), (51.5, -0.14, 60.0), (52.5, -0.14, 60.0)),
        # A degree east shrinks with cos(latitude): half of DEGREE_M at 60 deg.
        ((0.0, DEGREE_M / 2, 0.0), (60.0, 10.0, 0.0), (60.0, 11.0, 0.0)),
        ((0.0, -DEGREE_M, 0.0), (0.0, 103.0, 0.0), (0.0, 102.0, 0.0)),
        # Down is minus altitude: 20 m up from a 5 m AMSL home is 25 m AMSL.
        ((0.0, 0.0, -20.0), (1.283, 103.859, 5.0), (1.283, 103.859, 25.0)),
        # 30.922 m north is one arc-second (DEGREE_M / 3600).
        ((DEGREE_M / 3600, 0.0, 0.0), (10.0, 0.0, 0.0), (10.0 + 1 / 3600, 0.0, 0.0)),
    ],
)
def test_ned_to_geodetic_by_hand(
    ned_m: tuple[float, float, float],
    ref: tuple[float, float, float],
    expected: tuple[float, float, float],
) -> None:
    lat, lon, alt = ned_to_geodetic(*ned_m, *ref)
    assert lat == pytest.approx(expected[0], abs=1e-12)
    assert lon == pytest.approx(expected[1], abs=1e-12)
    assert alt == pytest.approx(expected[2], abs=1e-9)
    north, east, down = geodetic_to_ned(lat, lon, alt, *ref)
    assert (north, east, down) == pytest.approx(ned_m, abs=1e-6)
