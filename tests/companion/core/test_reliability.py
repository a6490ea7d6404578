"""One definition of unreliable ground, read by the cost profiles.

Expected values are literals from the paper and the issue, not read back from
the code: SDD class indices are rows of the dataset's class_dict.csv
(1 paved-area, 5 water, 7 pool, 9 roof, 17 car).
"""

from __future__ import annotations

import pytest

from companion.core.reliability import (
    DEFAULT_SITE,
    DEFAULT_UNRELIABLE,
    SITES,
    SiteReliability,
    site,
)
from companion.mapping.costs import PROFILES

PAVED, WATER, POOL, ROOF, CAR = 1, 5, 7, 9, 17


def test_the_default_is_the_papers() -> None:
    # Canh et al.: water and pools, paved/asphalt area and cars; no GPS shadow by default.
    assert frozenset({WATER, POOL, PAVED, CAR}) == DEFAULT_UNRELIABLE
    assert site("a-surveyed-field") is DEFAULT_SITE
    assert (DEFAULT_SITE.gps_shadow_min_height_m, DEFAULT_SITE.gps_shadow_radius_m) == (40.0, 0.0)


def test_each_site_says_what_the_issue_says_it_is() -> None:
    # Baxall, a village: roads and parked cars (its pond left out), houses too low to
    # shadow the GPS. Singapore, a bay with high-rises: paved quays, water and pools,
    # and 20 m of GPS shadow around buildings of 40 m and more.
    assert set(SITES) == {"baxall", "singapore"}
    assert SITES["baxall"] == SiteReliability(frozenset({1, 17}), 40.0, 0.0)
    assert SITES["singapore"] == SiteReliability(frozenset({1, 5, 7}), 40.0, 20.0)


# (profile, unreliable classes, shadow classes, shadow reach in metres), written out.
EXPECTED_PROFILES = [
    ("default", {PAVED, WATER, POOL, CAR}, set(), 0.0),
    ("paper-literal", {PAVED, WATER, POOL, CAR}, set(), 0.0),
    ("baxall", {PAVED, CAR}, set(), 0.0),
    ("singapore", {PAVED, WATER, POOL}, {ROOF}, 20.0),
]


def test_the_profiles_are_exactly_the_four_expected() -> None:
    assert sorted(PROFILES) == sorted(name for name, *_ in EXPECTED_PROFILES)


@pytest.mark.parametrize(("name", "unreliable", "shadow", "reach_m"), EXPECTED_PROFILES)
def test_every_profile_carries_its_sites_definition(
    name: str, unreliable: set[int], shadow: set[int], reach_m: float
) -> None:
    profile = PROFILES[name]
    assert profile.unreliable_classes == frozenset(unreliable)
    assert profile.shadow_classes == frozenset(shadow)
    assert profile.shadow_radius_m == reach_m


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"unreliable_classes": frozenset({23})}, "unreliable_classes"),
        ({"gps_shadow_min_height_m": 0.0}, "gps_shadow_min_height_m"),
        ({"gps_shadow_radius_m": -1.0}, "gps_shadow_radius_m"),
    ],
)
def test_a_bad_site_definition_is_refused(kwargs: dict[str, object], field: str) -> None:
    with pytest.raises(ValueError, match=field):
        SiteReliability(**kwargs)
