"""Where localisation fails: the one definition of unreliable ground.

After Canh et al. (ICCAS 2024): visual odometry finds no stable texture over
water and pools (no texture, reflections, moving glints) or uniform
paved/asphalt areas, cars break its static-scene assumption, and GPS is
shadowed (multipath, blocked satellites) near high-rise buildings. The first
three are classes of the taxonomy (:data:`DEFAULT_UNRELIABLE`); the last is a
property of the site: ground within ``gps_shadow_radius_m`` of buildings at
least ``gps_shadow_min_height_m`` tall.

A site may narrow or widen the class set (:data:`SITES`). The world presets
write these into ``world.yaml``, :func:`companion.core.sitemap.load_world`
falls back to :data:`DEFAULT_SITE` for what a world file leaves out, and the
planner's cost profiles take their sets and shadow reach from here, so that
the site map, the mock's drift and the planner cannot disagree.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

from companion.core.taxonomy import INDEX, NUM_CLASSES


def classes(*names: str) -> frozenset[int]:
    """Class indices of taxonomy names; KeyError names an unknown one."""
    unknown = [n for n in names if n not in INDEX]
    if unknown:
        raise KeyError(f"unknown classes {unknown}")
    return frozenset(INDEX[n] for n in names)


DEFAULT_UNRELIABLE: frozenset[int] = classes("water", "pool", "paved-area", "car")
"""The paper's unreliable classes: water and pools, paved/asphalt area, cars."""


@dataclass(frozen=True)
class SiteReliability:
    """What one site calls unreliable.

    Attributes:
        unreliable_classes: class indices visual odometry cannot be trusted over.
        gps_shadow_min_height_m: buildings at least this tall, metres, shadow the GPS.
        gps_shadow_radius_m: reach of that shadow from the buildings, metres
            (0: the site has no GPS shadow).
    """

    unreliable_classes: frozenset[int] = DEFAULT_UNRELIABLE
    gps_shadow_min_height_m: float = 40.0
    gps_shadow_radius_m: float = 0.0

    def __post_init__(self) -> None:
        if any(not 0 <= c < NUM_CLASSES for c in self.unreliable_classes):
            raise ValueError("SiteReliability.unreliable_classes: class index out of range")
        if not self.gps_shadow_min_height_m > 0:
            raise ValueError("SiteReliability.gps_shadow_min_height_m: must be > 0")
        if self.gps_shadow_radius_m < 0:
            raise ValueError("SiteReliability.gps_shadow_radius_m: must be >= 0")


DEFAULT_SITE = SiteReliability()
"""A site that says nothing else: the paper's classes, no GPS shadow."""

SITES: Mapping[str, SiteReliability] = MappingProxyType(
    {
        # A village: roads and parked cars; houses too low to shadow the GPS. The preset
        # has always left its pond out; adding water would change the checked-in world.
        "baxall": SiteReliability(classes("paved-area", "car")),
        # A bay with high-rises: water, pools and paved quays, and the towers' GPS shadow.
        "singapore": SiteReliability(
            classes("paved-area", "water", "pool"), gps_shadow_radius_m=20.0
        ),
    }
)
"""Per-site definitions, by the world preset's name."""


def site(name: str) -> SiteReliability:
    """The named site's definition; :data:`DEFAULT_SITE` for any other name."""
    return SITES.get(name, DEFAULT_SITE)
