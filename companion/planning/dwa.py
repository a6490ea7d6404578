"""The semantic Dynamic Window Approach (Fox et al. 1997; Canh et al. 2024).

A multicopter flying forward at held altitude with a yaw rate is a unicycle:
state (north, east, yaw, speed, yaw rate), control (speed v, yaw rate w).
One planning cycle, every step its own function:

1. :func:`dynamic_window` – the (v, w) reachable within one control period;
2. :func:`sample_controls` – an even grid of (v, w) over that window;
3. :func:`rollout` – every sample's trajectory over the horizon, at once;
4. :func:`score` – the critics of the configured objective
   (:mod:`companion.planning.critics`), each over all rollouts at once, lower
   is better, ``inf`` rejects;
5. :func:`choose` – the admissible sample with the lowest weighted sum; the
   decision records every critic's weighted score for the top candidates and,
   when nothing is admissible, how many samples each critic rejected.

:func:`plan` runs the cycle. Pure functions, no state between calls. Plain
DWA (the paper's baseline) is the same planner with the semantic critic off
(:attr:`DwaConfig.plain`).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import numpy.typing as npt

from companion.mapping.planning_map import PlanningMap, sample_clearance_cost
from companion.planning import critics as critic_mod
from companion.planning.critics import CriticInputs
from companion.planning.dwa_types import (
    Candidate,
    DwaConfig,
    DwaResult,
    DwaState,
    Rollouts,
    Scores,
    Window,
)
from companion.planning.global_planner import CostToGo
from companion.planning.seen_ahead import bound_speeds, seen_ahead_m
from companion.planning.view import route_ahead, unseen_points

Array = npt.NDArray[np.float64]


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


def gather(
    state: DwaState,
    rolls: Rollouts,
    pmap: PlanningMap,
    target_ne_m: tuple[float, float],
    goal_ne_m: tuple[float, float],
    field: CostToGo | None,
    cfg: DwaConfig | None = None,
    route_ne_m: Array | None = None,
) -> CriticInputs:
    """The critics' inputs: clearance and cost at every rollout point in one gather,
    and (``cfg`` given, no field, a lookahead and a progress critic) the lookahead
    to-go measure (:func:`lookahead_togo`)."""
    pos = rolls.positions_ne_m
    clearance_m, cost = sample_clearance_cost(pmap, pos[..., 0], pos[..., 1])
    here_clear, _ = sample_clearance_cost(pmap, np.array([state.north_m]), np.array([state.east_m]))
    ahead = None
    if (
        cfg is not None
        and field is None
        and cfg.lookahead_m > 0
        and cfg.critic_weights.progress > 0
    ):
        ahead = lookahead_togo(state, rolls, pmap, goal_ne_m, cfg)
    unseen = None
    if cfg is not None and route_ne_m is not None and cfg.view.enabled and cfg.critic_weights.view:
        unseen = unseen_points(pmap, route_ahead(route_ne_m, cfg.view))
    return CriticInputs(
        state,
        target_ne_m,
        goal_ne_m,
        field,
        clearance_m,
        cost,
        float(here_clear[0]),
        pmap.inflation_m,
        ahead,
        unseen,
    )


def _floor(price: npt.NDArray[np.float32], cfg: DwaConfig) -> float:
    """The price of a metre beyond what was sampled: the cheapest ground sampled
    (1 + k min cost), so that on uniform ground every point ahead ties."""
    return 1.0 + cfg.lookahead_k * float(price.min()) if price.size else 1.0


def lookahead_togo(
    state: DwaState,
    rolls: Rollouts,
    pmap: PlanningMap,
    goal_ne_m: tuple[float, float],
    cfg: DwaConfig,
) -> tuple[Array, float]:
    """A to-go measure past each rollout's end over the known map, no search.

    From each rollout's end, straight continuations of up to ``lookahead_m``
    (stopping at the goal): toward the goal and along the rollout's final heading.
    A continuation costs 1 + k cost per metre flown (cost 0 within ``goal_exempt_m``
    of the goal; ``lookahead_blocked_cost`` in the inflated zone and off the map)
    plus the straight-line distance from its end to the goal, priced at the cheapest
    ground sampled; the measure is the cheaper continuation, in cost-metres. On
    uniform ground it is proportional to the distance to the goal. It reads only the
    map along those rays (no search, no path): what it adds to the rollouts is a
    view past their 3 s, so that the heading continuation of a rollout that turns
    toward a gap in a band, or across the band where it is narrow, is priced
    cheaper than the straight line through it. Vectorised: (N + 1) x 2 x
    ``lookahead_m / lookahead_step_m`` samples in one gather. Returns (per rollout,
    here), the latter the same measure at the vehicle.
    """
    g = np.array(goal_ne_m)
    here = np.array([[state.north_m, state.east_m]])
    ends = np.concatenate([rolls.positions_ne_m[:, -1, :], here])
    to_goal = g - ends
    dist = np.hypot(to_goal[:, 0], to_goal[:, 1])
    yaw = np.concatenate([rolls.yaw_rad[:, -1], [state.yaw_rad]])
    toward = to_goal / np.maximum(dist, 1e-9)[:, None]
    # (N + 1, 2 continuations): toward the goal, along the final heading.
    un = np.column_stack([toward[:, 0], np.cos(yaw)])
    ue = np.column_stack([toward[:, 1], np.sin(yaw)])
    step = cfg.lookahead_step_m
    m = max(1, math.ceil(cfg.lookahead_m / step))
    s = step * (np.arange(m) + 0.5)
    length = np.minimum(dist, cfg.lookahead_m)[:, None] * np.ones(2)  # (N + 1, C)
    # North and east apart, each contiguous: this runs every cycle on 60 000 points.
    pn = ends[:, 0, None, None] + un[:, :, None] * s
    pe = ends[:, 1, None, None] + ue[:, :, None] * s
    clear, cost = sample_clearance_cost(pmap, pn, pe)
    price = np.where(clear < pmap.inflation_m, np.float32(cfg.lookahead_blocked_cost), cost)
    # The goal's exemption and the continuation's length only mask anything near
    # the goal: each is skipped when no ray can reach into it (every end farther
    # from the goal than the last sample, plus the exemption radius for the first).
    if float(dist.min()) - s[-1] < cfg.goal_exempt_m:
        near = np.hypot(pn - g[0], pe - g[1]) < cfg.goal_exempt_m
        price = np.where(near, np.float32(0.0), price)
    if float(length.min()) > s[-1]:
        counted = np.full(length.shape, step * m)
        metres = counted + (step * cfg.lookahead_k) * price.sum(axis=2)
    else:
        inside = s < length[:, :, None]
        priced = np.where(inside, price, np.float32(0.0)).sum(axis=2)
        counted = step * np.count_nonzero(inside, axis=2)
        metres = counted + (step * cfg.lookahead_k) * priced
    # Scaled to the continuation's exact length: on free ground the measure is the
    # distance to the goal, whatever the sample spacing.
    metres *= length / np.maximum(counted, 1e-9)
    stop_n = ends[:, 0, None] + length * un
    stop_e = ends[:, 1, None] + length * ue
    rest = _floor(price, cfg) * np.hypot(g[0] - stop_n, g[1] - stop_e)
    togo = (metres + rest).min(axis=1)
    return np.asarray(togo[:-1], dtype=np.float64), float(togo[-1])


def score(rolls: Rollouts, inputs: CriticInputs, cfg: DwaConfig) -> Scores:
    """Every active critic over all rollouts, weighted; their sum (see the module docstring)."""
    by_critic: dict[str, Array] = {}
    total = np.zeros(len(rolls.speed_m_s))
    for name, weight in cfg.critic_weights.active():
        raw = critic_mod.CRITICS[name](rolls, inputs, cfg)
        # inf * 0 would be nan: a rejecting critic at weight 0 still rejects.
        weighted = np.where(np.isinf(raw), np.inf, 0.0) if weight == 0 else raw * weight
        by_critic[name] = weighted
        total += weighted
    return Scores(by_critic, total, np.isfinite(total))


def choose(rolls: Rollouts, scores: Scores, cfg: DwaConfig) -> DwaResult:
    """The admissible sample with the lowest objective; a stop if there is none."""
    n = len(scores.objective)
    n_ok = int(scores.admissible.sum())
    order = np.argsort(scores.objective, kind="stable")[: cfg.top_k]
    best = tuple(
        Candidate(
            float(rolls.speed_m_s[k]),
            float(rolls.yawrate_rad_s[k]),
            float(scores.objective[k]),
            {name: float(v[k]) for name, v in scores.by_critic.items()},
        )
        for k in order
        if scores.admissible[k]
    )
    exposure = scores.by_critic.get("exposure")
    if n_ok == 0:
        rejected = {
            name: int(np.isinf(v).sum())
            for name, v in scores.by_critic.items()
            if np.isinf(v).any()
        }
        what = ", ".join(f"{name} rejected {count}" for name, count in rejected.items())
        reason = f"no admissible trajectory out of {n}: {what}"
        return DwaResult(
            0.0, 0.0, -1, rolls.positions_ne_m[0, :1].copy(), best, n, 0, reason, 0.0, rejected
        )
    k = int(order[0])
    weight = cfg.critic_weights.exposure
    return DwaResult(
        float(rolls.speed_m_s[k]),
        float(rolls.yawrate_rad_s[k]),
        k,
        rolls.positions_ne_m[k],
        best,
        n,
        n_ok,
        None,
        float(exposure[k]) / weight if exposure is not None and weight > 0 else 0.0,
    )


def plan(
    state: DwaState,
    pmap: PlanningMap,
    target_ne_m: tuple[float, float],
    cfg: DwaConfig,
    samples: int | None = None,
    arrive: bool = False,
    goal_ne_m: tuple[float, float] | None = None,
    field: CostToGo | None = None,
    route_ne_m: Array | None = None,
) -> DwaResult:
    """One DWA cycle toward ``target_ne_m`` (metres).

    ``goal_ne_m`` is the mission's goal (default: the target), which the
    progress critic measures against when there is no ``field`` (the global
    planner's cost-to-go); ``samples`` overrides the configured count (the
    budget controller uses it); ``arrive`` caps speed so that the vehicle can
    stop at the target; ``route_ne_m`` (M, 2 metres: the global path ahead, or the
    line to the goal) is what the view critic looks for unseen ground on (None: none).
    """
    goal = target_ne_m if goal_ne_m is None else goal_ne_m
    cap = None
    if arrive:
        dist = math.hypot(target_ne_m[0] - state.north_m, target_ne_m[1] - state.east_m)
        cap = max(0.3, math.sqrt(2.0 * cfg.max_accel_m_s2 * 0.5 * dist))
    window = dynamic_window(state, cfg, cap)
    v, w = sample_controls(window, samples or cfg.samples)
    limit = None
    if cfg.seen.enabled:
        v, limit = bound_speeds(
            v,
            w,
            window.min_speed_m_s,
            pmap,
            state.north_m,
            state.east_m,
            state.yaw_rad,
            cfg.dt_s,
            cfg.max_accel_m_s2,
            cfg.seen,
        )
    rolls = rollout(state, v, w, cfg)
    inputs = gather(state, rolls, pmap, target_ne_m, goal, field, cfg, route_ne_m)
    decision = choose(rolls, score(rolls, inputs, cfg), cfg)
    if limit is None:
        return decision
    ahead = seen_ahead_m(pmap, state.north_m, state.east_m, np.array([state.yaw_rad]), cfg.seen)
    k = decision.chosen_index
    return replace(
        decision,
        seen_ahead_m=float(ahead[0]),
        speed_limit_m_s=float(limit[k]) if k >= 0 else None,
    )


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
