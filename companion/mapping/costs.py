"""How much each class is to be avoided: localisation unreliability, 0 (good) to 1 (bad).

The default table scores what a downward camera and a GPS receiver make of
each surface at 20-40 m:

* visual odometry needs stable texture: water and pools (no texture,
  reflections, moving glints), windows (specular), and uniform asphalt are
  bad; grass, dirt, gravel and vegetation are good; AR markers are the best
  thing a camera can see;
* moving things (cars, people, dogs, bicycles) break the static-scene
  assumption;
* high-rise roofs stand for GPS multipath and shadow, inflated around them
  when a profile flags them.

``paper-literal`` keeps the paper's placeholder (label index / 22) for
comparison: label order says nothing about localisation quality.

What counts as unreliable ground, and how far a GPS shadow reaches, is not
restated here: the profiles take both from :mod:`companion.core.reliability`,
the same definition the site maps are written from. Where the planner is
given a site map, the map's own ``gps_shadow`` settings replace a profile's
reach (the site map describes the site; a profile only stands in for it).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import assert_never

import numpy as np
import numpy.typing as npt

from companion.core.choices import COST_PROFILES, CostProfileName
from companion.core.reliability import DEFAULT_UNRELIABLE, SITES
from companion.core.taxonomy import INDEX, NAMES, NUM_CLASSES
from companion.errors import ConfigError

DEFAULT_COSTS: Mapping[str, float] = {
    "unlabeled": 0.5,
    "paved-area": 0.8,
    "dirt": 0.15,
    "grass": 0.1,
    "gravel": 0.15,
    "water": 1.0,
    "rocks": 0.15,
    "pool": 1.0,
    "vegetation": 0.2,
    "roof": 0.4,
    "wall": 0.5,
    "window": 0.9,
    "door": 0.5,
    "fence": 0.3,
    "fence-pole": 0.3,
    "person": 0.7,
    "dog": 0.7,
    "car": 0.9,
    "bicycle": 0.7,
    "tree": 0.25,
    "bald-tree": 0.25,
    "ar-marker": 0.0,
    "obstacle": 0.6,
}


@dataclass(frozen=True)
class CostProfile:
    """A class -> cost table with class flags.

    Attributes:
        name: profile name.
        costs: (23,) float array in [0, 1], read-only.
        obstacle_classes: class indices the vehicle must not fly over
            (at flight altitude: e.g. tall structures).
        shadow_classes: class indices whose cost is spread around them by
            ``shadow_radius_m`` (GPS shadow of high-rise buildings).
        shadow_radius_m: reach of that spread, metres, where no site map gives one.
        unreliable_classes: what counts as unreliable ground (the cost groups
            segmentation is scored on), independent of the costs; from
            :mod:`companion.core.reliability`.
    """

    name: str
    costs: npt.NDArray[np.float64]
    obstacle_classes: frozenset[int] = frozenset()
    shadow_classes: frozenset[int] = frozenset()
    shadow_radius_m: float = 0.0
    unreliable_classes: frozenset[int] = DEFAULT_UNRELIABLE

    def __post_init__(self) -> None:
        costs = np.array(self.costs, dtype=np.float64).reshape(-1)
        if costs.shape != (NUM_CLASSES,):
            raise ConfigError(f"cost_profile.{self.name}.costs", f"needs {NUM_CLASSES} values")
        if not np.all((costs >= 0.0) & (costs <= 1.0)):
            bad = NAMES[int(np.argmax((costs < 0) | (costs > 1)))]
            raise ConfigError(f"cost_profile.{self.name}.costs.{bad}", "must be in [0, 1]")
        costs.setflags(write=False)
        object.__setattr__(self, "costs", costs)
        for attr in ("obstacle_classes", "shadow_classes", "unreliable_classes"):
            if any(not 0 <= c < NUM_CLASSES for c in getattr(self, attr)):
                raise ConfigError(f"cost_profile.{self.name}.{attr}", "class index out of range")
        if self.shadow_radius_m < 0:
            raise ConfigError(f"cost_profile.{self.name}.shadow_radius_m", "must be >= 0")

    @classmethod
    def from_names(
        cls,
        name: str,
        costs: Mapping[str, float],
        obstacle: tuple[str, ...] = (),
        shadow: tuple[str, ...] = (),
        shadow_radius_m: float = 0.0,
        unreliable_classes: frozenset[int] = DEFAULT_UNRELIABLE,
    ) -> CostProfile:
        """A profile from class names; classes not in ``costs`` keep their default cost."""
        unknown = (set(costs) | set(obstacle) | set(shadow)) - set(INDEX)
        if unknown:
            raise ConfigError(f"cost_profile.{name}", f"unknown classes {sorted(unknown)}")
        table = np.array([costs.get(n, DEFAULT_COSTS[n]) for n in NAMES])
        return cls(
            name,
            table,
            frozenset(INDEX[n] for n in obstacle),
            frozenset(INDEX[n] for n in shadow),
            shadow_radius_m,
            unreliable_classes,
        )

    def cost_of(self, labels: npt.NDArray[np.integer]) -> npt.NDArray[np.float64]:
        """Per-pixel cost of a class-index image."""
        return np.asarray(self.costs[np.clip(labels, 0, NUM_CLASSES - 1)], dtype=np.float64)


def _profile(name: CostProfileName) -> CostProfile:
    """The table of one named profile (every name of :data:`COST_PROFILES` has one:
    mypy checks the match is exhaustive)."""
    match name:
        case "default":
            return CostProfile.from_names(name, DEFAULT_COSTS)
        case "baxall":
            return CostProfile.from_names(
                name,
                {**DEFAULT_COSTS, "paved-area": 0.9, "car": 1.0},
                unreliable_classes=SITES["baxall"].unreliable_classes,
            )
        case "singapore":
            return CostProfile.from_names(
                name,
                {**DEFAULT_COSTS, "roof": 0.9},
                shadow=("roof",),
                shadow_radius_m=SITES["singapore"].gps_shadow_radius_m,
                unreliable_classes=SITES["singapore"].unreliable_classes,
            )
        case "paper-literal":
            return CostProfile(
                name,
                np.arange(NUM_CLASSES) / (NUM_CLASSES - 1),
                unreliable_classes=DEFAULT_UNRELIABLE,
            )
        case _:
            assert_never(name)


PROFILES: Mapping[str, CostProfile] = {name: _profile(name) for name in COST_PROFILES}
"""Every named profile, in the order of :data:`companion.core.choices.COST_PROFILES`."""


def get_profile(name: str) -> CostProfile:
    """A named profile; ConfigError lists the names."""
    try:
        return PROFILES[name]
    except KeyError:
        raise ConfigError(
            "cost_profile", f"unknown {name!r}; known: {', '.join(PROFILES)}"
        ) from None
