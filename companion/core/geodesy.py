"""Flat-earth conversion between local NED metres and latitude/longitude/altitude.

A sphere of the WGS-84 equatorial radius, linearised at the reference point:
a metre north is the same angle everywhere, a metre east is that angle over
cos(latitude of the reference). Good to centimetres over the few hundred
metres of a site or a mission; it is what the mock publishes and what the
site map's geodetic origin is turned into, so both sides must use this one.
"""

from __future__ import annotations

import math

EARTH_RADIUS_M = 6_378_137.0
"""WGS-84 equatorial radius, metres."""


def ned_to_geodetic(
    north_m: float,
    east_m: float,
    down_m: float,
    lat0_deg: float,
    lon0_deg: float,
    alt0_m: float,
) -> tuple[float, float, float]:
    """(latitude deg, longitude deg, altitude m AMSL) of a point ``north_m``/``east_m``/``down_m``
    metres from the reference (``lat0_deg``, ``lon0_deg``, ``alt0_m`` AMSL)."""
    lat_deg = lat0_deg + math.degrees(north_m / EARTH_RADIUS_M)
    lon_deg = lon0_deg + math.degrees(east_m / (EARTH_RADIUS_M * math.cos(math.radians(lat0_deg))))
    return lat_deg, lon_deg, alt0_m - down_m


def geodetic_to_ned(
    lat_deg: float,
    lon_deg: float,
    alt_m: float,
    lat0_deg: float,
    lon0_deg: float,
    alt0_m: float,
) -> tuple[float, float, float]:
    """(north m, east m, down m) of a point from the reference; the inverse of
    :func:`ned_to_geodetic`."""
    north_m = math.radians(lat_deg - lat0_deg) * EARTH_RADIUS_M
    east_m = math.radians(lon_deg - lon0_deg) * EARTH_RADIUS_M * math.cos(math.radians(lat0_deg))
    return north_m, east_m, alt0_m - alt_m
