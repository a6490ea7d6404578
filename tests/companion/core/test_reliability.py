"""One definition of unreliable ground, read by the cost profiles."""

from __future__ import annotations

import pytest

from companion.core.reliability import DEFAULT_SITE, DEFAULT_UNRELIABLE, SiteReliability, site
from companion.core.taxonomy import INDEX
from companion.mapping.costs import PROFILES


def test_the_default_is_the_papers() -> None:
    assert {INDEX[n] for n in ("water", "pool", "paved-area", "car")} == DEFAULT_UNRELIABLE
    assert site("a-surveyed-field") is DEFAULT_SITE
    assert DEFAULT_SITE.gps_shadow_radius_m == 0.0


@pytest.mark.parametrize("name", sorted(PROFILES))
def test_every_profile_takes_its_classes_and_shadow_reach_from_its_site(name: str) -> None:
    profile, defined = PROFILES[name], site(name)
    assert profile.unreliable_classes == defined.unreliable_classes
    if profile.shadow_classes:
        assert profile.shadow_radius_m == defined.gps_shadow_radius_m > 0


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
