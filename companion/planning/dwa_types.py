"""The DWA's data: its configuration, the vehicle state it starts from, the window
of commands, the rollouts and their scores, and the decision (:mod:`companion.planning.dwa`
computes them; :mod:`companion.planning.critics` reads them)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

from companion.errors import ConfigError
from companion.planning.critic_weights import OBJECTIVES, CriticWeights, objective_weights
from companion.planning.defaults import PLANNER_CRUISE_M_S, SEMANTIC_K
from companion.planning.seen_ahead import SeenSpeedConfig
from companion.planning.view import ViewConfig

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class DwaConfig:
    """Planner limits and the objective. Angles in radians, times in seconds.

    Attributes:
        objective: ``progress`` (default) or ``paper`` (:data:`critic_weights.OBJECTIVES`).
        weights: per-critic weights; None takes the objective's, derived from
            ``max_speed_m_s`` (so ``replace(cfg, max_speed_m_s=...)`` re-prices exposure).
        discount_per_s: the 0.2 of e^{-0.2 t} in the semantic critics, 1/s.
        goal_exempt_m: ground within this of the goal adds no exposure, metres.
        clearance_cap_m: clearance beyond this scores as free, metres.
        clearance_slack_m: tolerance of the inflated-zone test, metres.
        top_k: candidates recorded in the decision.
        lookahead_m: without a field, the progress critic prices straight continuations
            this long past each rollout's end (toward the goal and along the end
            heading) over the known map at ``lookahead_k`` per cost-metre, metres; 0
            measures plain distance (:func:`lookahead_togo`).
        lookahead_step_m: the continuations' sample spacing, metres.
        lookahead_k: a continuation metre costs 1 + k cost (the global planner's price;
            :attr:`PlannerConfig.local` sets it to the global planner's k).
        lookahead_blocked_cost: the cost a continuation metre in the inflated zone or
            off the map counts as (above the costliest ground, 1).
        seen: the speed bound from the ground seen ahead
            (:mod:`companion.planning.seen_ahead`; braking at ``max_accel_m_s2``).
        view: the camera's footprint for the view critic (:mod:`companion.planning.view`).
    """

    max_speed_m_s: float = PLANNER_CRUISE_M_S
    min_speed_m_s: float = 0.0
    max_yawrate_rad_s: float = math.radians(60.0)
    max_accel_m_s2: float = 2.0
    max_yaw_accel_rad_s2: float = math.radians(120.0)
    dt_s: float = 0.1
    horizon_steps: int = 30
    samples: int = 1000
    objective: str = "progress"
    weights: CriticWeights | None = None
    discount_per_s: float = 0.2
    goal_exempt_m: float = 8.0
    clearance_cap_m: float = 10.0
    clearance_slack_m: float = 0.25
    top_k: int = 5
    lookahead_m: float = 60.0
    lookahead_step_m: float = 2.0
    lookahead_k: float = SEMANTIC_K
    lookahead_blocked_cost: float = 2.0
    seen: SeenSpeedConfig = field(default_factory=SeenSpeedConfig)
    view: ViewConfig = field(default_factory=ViewConfig)

    def __post_init__(self) -> None:
        positive = (
            "max_speed_m_s",
            "max_yawrate_rad_s",
            "max_accel_m_s2",
            "max_yaw_accel_rad_s2",
            "dt_s",
            "clearance_cap_m",
            "lookahead_step_m",
        )
        for name in positive:
            if not getattr(self, name) > 0:
                raise ConfigError(f"dwa.{name}", "must be > 0")
        if not 0 <= self.min_speed_m_s < self.max_speed_m_s:
            raise ConfigError("dwa.min_speed_m_s", "must be in [0, max_speed_m_s)")
        if self.horizon_steps < 2:
            raise ConfigError("dwa.horizon_steps", "must be >= 2")
        if self.samples < 9:
            raise ConfigError("dwa.samples", "must be >= 9")
        if self.objective not in OBJECTIVES:
            raise ConfigError("dwa.objective", f"must be one of {', '.join(OBJECTIVES)}")
        for name in (
            "discount_per_s",
            "goal_exempt_m",
            "clearance_slack_m",
            "lookahead_m",
            "lookahead_k",
            "lookahead_blocked_cost",
        ):
            if getattr(self, name) < 0:
                raise ConfigError(f"dwa.{name}", "must be >= 0")

    @property
    def critic_weights(self) -> CriticWeights:
        """The weights in force: ``weights``, or the objective's for this
        ``max_speed_m_s`` (:func:`critic_weights.objective_weights`: exposure at k * v_max)."""
        if self.weights is not None:
            return self.weights
        return objective_weights(self.objective, self.max_speed_m_s)

    @property
    def plain(self) -> DwaConfig:
        """The paper's baseline: the same planner without its semantic critic (nor the
        view critic and the bound from the ground seen ahead, which only the semantic
        planners have)."""
        return replace(
            self,
            weights=replace(self.critic_weights, exposure=0.0, paper_cost=0.0, view=0.0),
            lookahead_m=0.0,
            seen=replace(self.seen, enabled=False),
        )

    @property
    def without_exposure(self) -> DwaConfig:
        """The same critics with exposure off (a recovery that commits to a crossing);
        the view critic and the bound from the ground seen ahead stay."""
        plain = self.plain
        weights = replace(plain.critic_weights, view=self.critic_weights.view)
        return replace(plain, seen=self.seen, weights=weights)


@dataclass(frozen=True)
class DwaState:
    """Vehicle state in the map frame: metres, radians, m/s, rad/s."""

    north_m: float
    east_m: float
    yaw_rad: float
    speed_m_s: float = 0.0
    yawrate_rad_s: float = 0.0


@dataclass(frozen=True)
class Window:
    min_speed_m_s: float
    max_speed_m_s: float
    min_yawrate_rad_s: float
    max_yawrate_rad_s: float


@dataclass(frozen=True)
class Rollouts:
    """N trajectories of T steps: positions (N, T, 2 north/east), yaw (N, T), times (T,)."""

    speed_m_s: Array
    yawrate_rad_s: Array
    positions_ne_m: Array
    yaw_rad: Array
    times_s: Array


@dataclass(frozen=True)
class Scores:
    """Per-critic weighted scores (name -> (N,), inf = rejected), their sum and admissibility."""

    by_critic: dict[str, Array]
    objective: Array
    admissible: npt.NDArray[np.bool_]


@dataclass(frozen=True)
class Candidate:
    """One scored sample, for the flight log: its command, total and per-critic scores
    (weighted, lower is better)."""

    speed_m_s: float
    yawrate_rad_s: float
    objective: float
    scores: dict[str, float]


@dataclass(frozen=True)
class DwaResult:
    """The decision of one cycle.

    ``trajectory_ne_m`` is the chosen rollout (T, 2); ``best`` the top
    candidates by objective; ``reason`` is None when a sample was admissible,
    else why the vehicle is told to stop, and ``rejected_by`` counts, per
    critic, the samples it rejected (as Nav2's "no valid trajectories").
    ``exposure_cost_s`` is the chosen rollout's discounted cost-seconds.
    ``seen_ahead_m``: metres of seen ground along the vehicle's heading now, and
    ``speed_limit_m_s`` the bound it set on the chosen sample's speed
    (:mod:`companion.planning.seen_ahead`); None when the bound is off.
    """

    speed_m_s: float
    yawrate_rad_s: float
    chosen_index: int
    trajectory_ne_m: Array
    best: tuple[Candidate, ...]
    samples: int
    admissible: int
    reason: str | None = None
    exposure_cost_s: float = 0.0
    rejected_by: dict[str, int] = field(default_factory=dict)
    seen_ahead_m: float | None = None
    speed_limit_m_s: float | None = None
