"""The semantic Dynamic Window Approach (Fox et al. 1997; Canh et al. 2024).

A multicopter flying forward at held altitude with a yaw rate is a unicycle:
state (north, east, yaw, speed, yaw rate), control (speed v, yaw rate w).
One planning cycle, every step its own function:

1. :func:`dynamic_window` – the (v, w) reachable within one control period;
2. :func:`sample_controls` – an even grid of (v, w) over that window;
3. :func:`rollout` – every sample's trajectory over the horizon, at once;
4. :func:`score` – the terms, each normalised to [0, 1]:
   heading H (facing the target at the end), clearance D (distance to the
   nearest obstacle), velocity V (v / v_max), and the paper's semantic term
   C = (v / v_max) sum_k exp(-0.2 t_k) f(x_k, y_k) / sum_k exp(-0.2 t_k), the
   discounted cost met along the trajectory, in proportion to the ground it covers
   (an average alone would make hovering the cheapest way to avoid cost);
5. :func:`choose` – G = a H + b D + c V - e C over the admissible samples
   (no collision, able to brake before an obstacle). The paper writes + e C;
   C is a cost, so it counts against a trajectory. e = 0 is plain DWA.

:func:`plan` runs the cycle. Pure functions, no state between calls.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

from companion.errors import ConfigError
from companion.planning.costmap import PlanningMap, sample_clearance_cost

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class DwaConfig:
    """Planner limits and weights. Angles in radians; times in seconds."""

    max_speed_m_s: float = 4.0
    min_speed_m_s: float = 0.0
    max_yawrate_rad_s: float = math.radians(60.0)
    max_accel_m_s2: float = 2.0
    max_yaw_accel_rad_s2: float = math.radians(120.0)
    dt_s: float = 0.1
    horizon_steps: int = 30
    samples: int = 1000
    heading_weight: float = 1.0
    clearance_weight: float = 0.2
    velocity_weight: float = 0.6
    semantic_weight: float = 0.6
    discount_per_s: float = 0.2
    robot_radius_m: float = 1.0
    clearance_cap_m: float = 10.0
    top_k: int = 5

    def __post_init__(self) -> None:
        positive = (
            "max_speed_m_s",
            "max_yawrate_rad_s",
            "max_accel_m_s2",
            "max_yaw_accel_rad_s2",
            "dt_s",
            "clearance_cap_m",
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
        for name in (
            "heading_weight",
            "clearance_weight",
            "velocity_weight",
            "semantic_weight",
            "discount_per_s",
            "robot_radius_m",
        ):
            if getattr(self, name) < 0:
                raise ConfigError(f"dwa.{name}", "must be >= 0")

    @property
    def plain(self) -> DwaConfig:
        """The paper's baseline: the same planner without the semantic term."""
        return replace(self, semantic_weight=0.0)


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
    """Per-sample terms, each in [0, 1], the objective and admissibility (N,)."""

    heading: Array
    clearance: Array
    velocity: Array
    semantic: Array
    objective: Array
    admissible: npt.NDArray[np.bool_]
    collides: npt.NDArray[np.bool_]


@dataclass(frozen=True)
class Candidate:
    """One scored sample, for the flight log."""

    speed_m_s: float
    yawrate_rad_s: float
    objective: float
    heading: float
    clearance: float
    velocity: float
    semantic: float


@dataclass(frozen=True)
class DwaResult:
    """The decision of one cycle.

    ``trajectory_ne_m`` is the chosen rollout (T, 2); ``best`` the top
    candidates by objective; ``reason`` is None when a sample was admissible,
    else why the vehicle is told to stop.
    """

    speed_m_s: float
    yawrate_rad_s: float
    chosen_index: int
    trajectory_ne_m: Array
    best: tuple[Candidate, ...]
    samples: int
    admissible: int
    reason: str | None = None
    semantic_cost: float = 0.0
    extras: dict[str, float] = field(default_factory=dict)


def dynamic_window(state: DwaState, cfg: DwaConfig, speed_cap_m_s: float | None = None) -> Window:
    """Velocities reachable within one period under the acceleration limits.

    ``speed_cap_m_s`` lowers the top speed (to arrive at a goal slowly).
    """
    top = cfg.max_speed_m_s if speed_cap_m_s is None else min(cfg.max_speed_m_s, speed_cap_m_s)
    dv, dw = cfg.max_accel_m_s2 * cfg.dt_s, cfg.max_yaw_accel_rad_s2 * cfg.dt_s
    v_lo = max(cfg.min_speed_m_s, state.speed_m_s - dv)
    v_hi = max(v_lo, min(top, state.speed_m_s + dv))
    w_lo = max(-cfg.max_yawrate_rad_s, state.yawrate_rad_s - dw)
    w_hi = min(cfg.max_yawrate_rad_s, state.yawrate_rad_s + dw)
    return Window(v_lo, v_hi, w_lo, w_hi)


def sample_controls(window: Window, samples: int) -> tuple[Array, Array]:
    """An even (v, w) grid of about ``samples`` points over the window."""
    n_v = max(3, round(math.sqrt(samples / 2.5)))
    n_w = max(3, samples // n_v)
    v = np.linspace(window.min_speed_m_s, window.max_speed_m_s, n_v)
    w = np.linspace(window.min_yawrate_rad_s, window.max_yawrate_rad_s, n_w)
    vv, ww = np.meshgrid(v, w, indexing="ij")
    return vv.ravel(), ww.ravel()


def rollout(state: DwaState, speed_m_s: Array, yawrate_rad_s: Array, cfg: DwaConfig) -> Rollouts:
    """Constant-(v, w) trajectories for all samples, integrated as PythonRobotics does
    (yaw first, then x += v cos(yaw) dt).

    With constant v, x_k = x_0 + v dt sum_{m<=k} cos(yaw_m): the sums depend on w
    alone, so they are computed once per distinct yaw rate and scaled by v.
    """
    t = np.asarray(cfg.dt_s * np.arange(1, cfg.horizon_steps + 1), dtype=np.float64)
    rates, which = np.unique(yawrate_rad_s, return_inverse=True)
    yaw_w = state.yaw_rad + rates[:, None] * t[None, :]
    cos_sum, sin_sum = np.cumsum(np.cos(yaw_w), axis=1), np.cumsum(np.sin(yaw_w), axis=1)
    step = (speed_m_s * cfg.dt_s)[:, None]
    positions = np.empty((len(speed_m_s), cfg.horizon_steps, 2))
    np.multiply(step, cos_sum[which], out=positions[..., 0])
    np.multiply(step, sin_sum[which], out=positions[..., 1])
    positions[..., 0] += state.north_m
    positions[..., 1] += state.east_m
    return Rollouts(speed_m_s, yawrate_rad_s, positions, yaw_w[which], t)


def score(
    rolls: Rollouts, pmap: PlanningMap, target_ne_m: tuple[float, float], cfg: DwaConfig
) -> Scores:
    """All terms for all samples (see the module docstring)."""
    pos = rolls.positions_ne_m
    final = pos[:, -1, :]
    clearance_all, cost = sample_clearance_cost(pmap, pos[..., 0], pos[..., 1])
    bearing = np.arctan2(target_ne_m[1] - final[:, 1], target_ne_m[0] - final[:, 0])
    err = np.abs(
        np.arctan2(np.sin(bearing - rolls.yaw_rad[:, -1]), np.cos(bearing - rolls.yaw_rad[:, -1]))
    )
    heading = 1.0 - err / math.pi

    clearance_m = clearance_all.min(axis=1).astype(np.float64)
    collides = clearance_m < cfg.robot_radius_m
    # Admissible (Fox et al.): the vehicle can still brake before the obstacle.
    room_m = np.maximum(clearance_m - cfg.robot_radius_m, 0.0)
    can_brake = rolls.speed_m_s <= np.sqrt(2.0 * cfg.max_accel_m_s2 * room_m) + 1e-9
    admissible = ~collides & can_brake
    clearance = np.minimum(clearance_m, cfg.clearance_cap_m) / cfg.clearance_cap_m

    velocity = rolls.speed_m_s / cfg.max_speed_m_s
    discount = np.exp(-cfg.discount_per_s * rolls.times_s)
    # Cost met along the trajectory: discounted mean cost times the ground covered
    # (v / v_max), so that hovering in place is not the cheapest way to avoid cost.
    mean_cost = (cost @ (discount / discount.sum()).astype(np.float32)).astype(np.float64)
    semantic = mean_cost * velocity

    objective = (
        cfg.heading_weight * heading
        + cfg.clearance_weight * clearance
        + cfg.velocity_weight * velocity
        - cfg.semantic_weight * semantic
    )
    return Scores(heading, clearance, velocity, semantic, objective, admissible, collides)


def choose(rolls: Rollouts, scores: Scores, cfg: DwaConfig) -> DwaResult:
    """The admissible sample with the highest objective; a stop if there is none."""
    n = len(scores.objective)
    n_ok = int(scores.admissible.sum())
    masked = np.where(scores.admissible, scores.objective, -np.inf)
    order = np.argsort(-masked, kind="stable")[: cfg.top_k]
    best = tuple(
        Candidate(
            float(rolls.speed_m_s[k]),
            float(rolls.yawrate_rad_s[k]),
            float(scores.objective[k]),
            float(scores.heading[k]),
            float(scores.clearance[k]),
            float(scores.velocity[k]),
            float(scores.semantic[k]),
        )
        for k in order
        if scores.admissible[k]
    )
    if n_ok == 0:
        collide = int(scores.collides.sum())
        reason = (
            f"no admissible trajectory out of {n}: {collide} collide, "
            f"{n - collide} cannot brake in time"
        )
        return DwaResult(0.0, 0.0, -1, rolls.positions_ne_m[0, :1].copy(), best, n, 0, reason)
    k = int(order[0])
    return DwaResult(
        float(rolls.speed_m_s[k]),
        float(rolls.yawrate_rad_s[k]),
        k,
        rolls.positions_ne_m[k],
        best,
        n,
        n_ok,
        None,
        float(scores.semantic[k]),
    )


def plan(
    state: DwaState,
    pmap: PlanningMap,
    target_ne_m: tuple[float, float],
    cfg: DwaConfig,
    samples: int | None = None,
    arrive: bool = False,
) -> DwaResult:
    """One DWA cycle toward ``target_ne_m``.

    ``samples`` overrides the configured count (the budget controller uses it);
    ``arrive`` caps speed so that the vehicle can stop at the target.
    """
    cap = None
    if arrive:
        dist = math.hypot(target_ne_m[0] - state.north_m, target_ne_m[1] - state.east_m)
        cap = max(0.3, math.sqrt(2.0 * cfg.max_accel_m_s2 * 0.5 * dist))
    window = dynamic_window(state, cfg, cap)
    v, w = sample_controls(window, samples or cfg.samples)
    rolls = rollout(state, v, w, cfg)
    return choose(rolls, score(rolls, pmap, target_ne_m, cfg), cfg)


def adapt_samples(
    samples: int,
    elapsed_s: float,
    deadline_s: float,
    min_samples: int = 50,
    max_samples: int = 4000,
) -> tuple[int, bool]:
    """Next cycle's sample count so that a cycle fits ``deadline_s``.

    Returns the count and whether it changed. Shrinks in proportion when a
    cycle overran (with 20% margin); grows by a quarter when under half the
    deadline.
    """
    if elapsed_s > deadline_s:
        new = max(min_samples, int(samples * 0.8 * deadline_s / elapsed_s))
    elif elapsed_s < 0.5 * deadline_s:
        new = min(max_samples, int(samples * 1.25) + 1)
    else:
        new = samples
    return new, new != samples
