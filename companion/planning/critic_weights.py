"""The critics' weights: one factor per critic, and the named objectives.

Apart from :mod:`companion.planning.critics` (the critic functions), so that the
DWA's configuration (:mod:`companion.planning.dwa_types`) can hold weights while
the critics read that configuration, with no import going both ways.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from types import MappingProxyType

from companion.planning.defaults import PLANNER_CRUISE_M_S, SEMANTIC_K

CRITIC_NAMES = ("progress", "exposure", "heading", "clearance", "speed", "paper_cost", "view")
"""Every critic's name, in the order the critics table runs them."""

REJECTING = frozenset({"clearance"})
"""Critics that can reject: they run even at weight 0."""


@dataclass(frozen=True)
class CriticWeights:
    """One weight per critic (a factor on its score; 0 switches it off).

    For the ``progress`` objective the scores are cost-metres (progress),
    cost-seconds (exposure; weight in cost-metres per cost-second) and 0..1
    (heading, clearance, speed; weights in cost-metres).
    """

    progress: float = 0.0
    exposure: float = 0.0
    heading: float = 0.0
    clearance: float = 0.0
    speed: float = 0.0
    paper_cost: float = 0.0
    view: float = 0.0

    def __post_init__(self) -> None:
        for name in CRITIC_NAMES:
            if getattr(self, name) < 0:
                raise ValueError(f"critic weight {name}: must be >= 0")

    def active(self) -> tuple[tuple[str, float], ...]:
        """(name, weight) of the critics that run, in a fixed order."""
        return tuple(
            (name, float(getattr(self, name)))
            for name in CRITIC_NAMES
            if getattr(self, name) != 0 or name in REJECTING
        )


def exposure_weight(k: float, max_speed_m_s: float) -> float:
    """The exposure critic's weight: a second over cost-1 ground priced as the global
    planner prices the metres flown over it at cruise, k * v_max (cost-metres per
    cost-second)."""
    return k * max_speed_m_s


VIEW_WEIGHT = 2.0
"""The view critic's weight, cost-metres for a rollout that shows none of the unseen
route ahead against one that shows all of it (the heading critic's size)."""

# k = SEMANTIC_K (20), v_max = PLANNER_CRUISE_M_S (4 m/s): 80. A DwaConfig without
# explicit weights derives it from its own max_speed_m_s, and PlannerConfig from its
# global planner's k (:func:`objective_weights`).
PROGRESS_WEIGHTS = CriticWeights(
    progress=1.0,
    exposure=exposure_weight(SEMANTIC_K, PLANNER_CRUISE_M_S),
    heading=2.0,
    clearance=2.0,
    speed=1.0,
    view=VIEW_WEIGHT,
)
# The paper's a, b, c (as the earlier planner had them) and e per step of the sum.
PAPER_WEIGHTS = CriticWeights(heading=1.0, clearance=0.2, speed=0.6, paper_cost=0.05)

OBJECTIVES: Mapping[str, CriticWeights] = MappingProxyType(
    {"progress": PROGRESS_WEIGHTS, "paper": PAPER_WEIGHTS}
)
"""The named objectives: ``progress`` (default) and the paper's literal ``paper``."""


def objective_weights(objective: str, max_speed_m_s: float, k: float = SEMANTIC_K) -> CriticWeights:
    """The objective's weights for a vehicle of this cruise speed (m/s) and a global
    planner of this k: ``progress`` prices exposure at k * v_max."""
    base = OBJECTIVES[objective]
    if objective != "progress":
        return base
    return replace(base, exposure=exposure_weight(k, max_speed_m_s))
