"""How the map is made: fusion, the prior, inflation, GPS shadow and height obstacles.

One :class:`CostMapConfig` serves every builder of the map
(:mod:`companion.mapping.fusion`, :mod:`companion.mapping.inflation`,
:mod:`companion.mapping.static`); the planners never see it, only the
inflation radius it leaves on the :class:`~companion.mapping.planning_map.PlanningMap`.
"""

from __future__ import annotations

from dataclasses import dataclass

from companion.core.choices import UNSEEN_COSTS, UnseenCost
from companion.errors import ConfigError


@dataclass(frozen=True)
class CostMapConfig:
    """How observations are fused and the planning map is made from them.

    Attributes:
        prior_cost: the base rate: the cost expected of ground on a site of which
            nothing has been seen yet, 0..1.
        prior_weight: how many observations the expected cost is worth in a cell that
            has been seen (it pulls a cell seen once toward the expectation).
        unseen_cost: how never-seen cells are priced
            (:func:`companion.mapping.inflation.unseen_price`):
            ``seen-mean`` the running mean cost of the cells seen so far, pulled toward
            ``prior_cost`` by ``seen_mean_cells`` pseudo-cells; ``prior`` the flat
            ``prior_cost``.
        seen_mean_cells: how many cells' worth of evidence the base rate is in the
            running mean (cells; 0 trusts the first cell seen).
        half_life_s: evidence half-life; None keeps evidence for ever.
        pixel_stride: project every n-th pixel in each direction.
        max_range_m: ignore ground farther than this from the camera.
        inflation_m: the one inflation radius, metres: the vehicle's radius plus a
            safety margin. Cells nearer an obstacle than this are blocked for the
            global planner, and the local planner rejects rollouts that enter them
            (the same number for both, carried by :class:`PlanningMap`).
        shadow_cost: cost given to ground in the GPS shadow of shadow classes.
        obstacle_height_margin_m: structures taller than the flight altitude minus
            this margin, metres, are obstacles (:func:`companion.mapping.static.height_obstacles`).
    """

    prior_cost: float = 0.5
    prior_weight: float = 1.0
    unseen_cost: UnseenCost = "seen-mean"
    seen_mean_cells: float = 400.0
    half_life_s: float | None = 120.0
    pixel_stride: int = 4
    max_range_m: float = 150.0
    inflation_m: float = 2.0
    shadow_cost: float = 0.9
    obstacle_height_margin_m: float = 5.0

    def __post_init__(self) -> None:
        if not 0 <= self.prior_cost <= 1:
            raise ConfigError("costmap.prior_cost", "must be in [0, 1]")
        if not self.prior_weight > 0:
            raise ConfigError("costmap.prior_weight", "must be > 0")
        if self.unseen_cost not in UNSEEN_COSTS:
            raise ConfigError("costmap.unseen_cost", f"must be one of {', '.join(UNSEEN_COSTS)}")
        if not self.seen_mean_cells >= 0:
            raise ConfigError("costmap.seen_mean_cells", "must be >= 0")
        if self.half_life_s is not None and not self.half_life_s > 0:
            raise ConfigError("costmap.half_life_s", "must be > 0 or None")
        if self.pixel_stride < 1:
            raise ConfigError("costmap.pixel_stride", "must be >= 1")
        if self.inflation_m < 0:
            raise ConfigError("costmap.inflation_m", "must be >= 0")
        if self.obstacle_height_margin_m < 0:
            raise ConfigError("costmap.obstacle_height_margin_m", "must be >= 0")
