"""The local planner's critics (as Nav2's DWB has them): one function per concern.

Each critic is ``(rollouts, inputs, config) -> scores``: one score per rollout,
all rollouts at once (NumPy, no per-sample loop), *lower is better*, and
``+inf`` rejects the rollout. The objective is the weighted sum over the
critics of the configured objective (:data:`OBJECTIVES`); a rollout any
critic rejects is not admissible, and when none is admissible the decision
says which critics rejected what (:class:`companion.planning.dwa.DwaResult`).

The ``progress`` objective (the default) scores in cost-metres, the global
planner's unit (a metre over ground of cost c costs 1 + k c), so that the
terms are commensurable and the weights are plain factors:

* ``progress`` – change of cost-to-go from here to the rollout's end (negative
  is progress): along the global planner's field when there is one
  (:class:`companion.planning.global_planner.CostToGo`), else, with a lookahead
  (``DwaConfig.lookahead_m``, semantic-dwa alone), the change of a to-go measure
  priced along straight continuations past the rollout's end
  (:func:`companion.planning.dwa.lookahead_togo`, cost-metres), else the change of
  straight-line distance to the goal (metres);
* ``exposure`` – the discounted cost met per unit of *time* along the rollout,
  sum_k dt e^{-0.2 t_k} f(x_k, y_k) (cost-seconds), so that hovering over
  unreliable ground always costs; its weight (cost-metres per cost-second)
  prices a second over cost-1 ground, k * v_max with the global planner's k
  by default, so that at full speed the exposure the field already counts
  and the exposure met cancel, and slowing down over bad ground loses;
* ``heading`` – final heading error to the target (lookahead point or goal),
  0..1, a small preference that smooths the flight;
* ``clearance`` – rejects rollouts that enter the inflated zone around
  obstacles (the map's one inflation radius) or cannot brake before it;
  otherwise 1 - min(clearance, cap) / cap, 0..1;
* ``speed`` – 1 - v / v_max, 0..1, a tie-breaker toward flying;
* ``view`` – 1 - the share of the route's unseen ground ahead that the camera's
  footprint covers at the rollout's end, 0..1 (:mod:`companion.planning.view`):
  headings that show the ground before the vehicle gets there.

The ``paper`` objective is the paper's G = a H + b D + c Vel + e C, written as
a cost: a (1 - H) + b (1 - D) + c (1 - Vel) + e C with
C = sum_k e^{-0.2 t_k} f(x_k, y_k) literally (a sum over the steps). The paper
adds e C to an objective it maximises; C is a cost, so here it counts
*against* a trajectory (the sign documented in the paper notes).

Rule for a goal on unreliable ground: points within ``goal_exempt_m`` of the
goal add no exposure (the goal is where the operator sent the vehicle; the
ground around it cannot be avoided), so the vehicle still reaches it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np
import numpy.typing as npt

from companion.planning.critic_weights import CRITIC_NAMES
from companion.planning.dwa_types import DwaConfig, DwaState, Rollouts
from companion.planning.global_planner import CostToGo
from companion.planning.view import in_view

Array = npt.NDArray[np.float64]
F32 = npt.NDArray[np.float32]


@dataclass(frozen=True)
class CriticInputs:
    """What the critics read besides the rollouts, gathered once per cycle.

    Attributes:
        state: the vehicle now.
        target_ne_m: what the heading critic faces (lookahead point or goal), metres.
        goal_ne_m: the goal, metres.
        field: the global planner's cost-to-go, or None (then progress is distance).
        clearance_m: (N, T) distance to the nearest raw obstacle at each rollout point.
        cost: (N, T) map cost 0..1 at each rollout point (off the map: 1).
        clearance_here_m: clearance at the vehicle, metres.
        inflation_m: the map's inflation radius, metres.
        ahead: without a field and with a lookahead, the lookahead to-go measure
            (cost-metres) at each rollout's end and here
            (:func:`companion.planning.dwa.lookahead_togo`); None: plain distance.
        route_unseen_ne_m: (K, 2) points of the route ahead the map has not seen, metres
            (:mod:`companion.planning.view`); None or empty: nothing for the view critic.
    """

    state: DwaState
    target_ne_m: tuple[float, float]
    goal_ne_m: tuple[float, float]
    field: CostToGo | None
    clearance_m: F32
    cost: F32
    clearance_here_m: float
    inflation_m: float
    ahead: tuple[Array, float] | None = None
    route_unseen_ne_m: Array | None = None


Critic = Callable[["Rollouts", CriticInputs, "DwaConfig"], Array]


def progress(rolls: Rollouts, inp: CriticInputs, cfg: DwaConfig) -> Array:
    """Cost-to-go at the rollout's end minus cost-to-go here (cost-metres; < 0 is progress)."""
    end = rolls.positions_ne_m[:, -1, :]
    s = inp.state
    if inp.field is not None:
        here = float(inp.field.at(s.north_m, s.east_m))
        return inp.field.at(end[:, 0], end[:, 1]) - here
    if inp.ahead is not None:
        togo, togo_here = inp.ahead
        return togo - togo_here
    g = inp.goal_ne_m
    here = math.hypot(g[0] - s.north_m, g[1] - s.east_m)
    return np.asarray(np.hypot(g[0] - end[:, 0], g[1] - end[:, 1]) - here, dtype=np.float64)


def _goal_exempt(cost: F32, rolls: Rollouts, inp: CriticInputs, cfg: DwaConfig) -> F32:
    """``cost`` with the points within ``goal_exempt_m`` of the goal set to 0."""
    s, g = inp.state, inp.goal_ne_m
    reach = cfg.max_speed_m_s * float(rolls.times_s[-1])
    if math.hypot(g[0] - s.north_m, g[1] - s.east_m) > cfg.goal_exempt_m + reach:
        return cost  # no rollout can come near the goal: skip the distance computation
    pos = rolls.positions_ne_m
    near = np.hypot(pos[..., 0] - g[0], pos[..., 1] - g[1]) < cfg.goal_exempt_m
    return np.where(near, np.float32(0.0), cost)


def exposure(rolls: Rollouts, inp: CriticInputs, cfg: DwaConfig) -> Array:
    """sum_k dt e^{-discount t_k} f(x_k, y_k): discounted cost-seconds met along the rollout."""
    weights = (cfg.dt_s * np.exp(-cfg.discount_per_s * rolls.times_s)).astype(np.float32)
    cost = _goal_exempt(inp.cost, rolls, inp, cfg)
    return np.asarray(cost @ weights, dtype=np.float64)


def paper_cost(rolls: Rollouts, inp: CriticInputs, cfg: DwaConfig) -> Array:
    """The paper's C = sum_k e^{-0.2 t_k} f(x_k, y_k), a plain sum over the steps."""
    weights = np.exp(-cfg.discount_per_s * rolls.times_s).astype(np.float32)
    cost = _goal_exempt(inp.cost, rolls, inp, cfg)
    return np.asarray(cost @ weights, dtype=np.float64)


def heading(rolls: Rollouts, inp: CriticInputs, cfg: DwaConfig) -> Array:
    """|final heading - bearing from the final point to the target| / pi, 0..1."""
    final = rolls.positions_ne_m[:, -1, :]
    t = inp.target_ne_m
    bearing = np.arctan2(t[1] - final[:, 1], t[0] - final[:, 0])
    diff = bearing - rolls.yaw_rad[:, -1]
    return np.asarray(np.abs(np.arctan2(np.sin(diff), np.cos(diff))) / math.pi, dtype=np.float64)


def clearance(rolls: Rollouts, inp: CriticInputs, cfg: DwaConfig) -> Array:
    """Rejects (inf) a rollout that enters the inflated zone or cannot brake before it;
    else 1 - min(clearance, cap) / cap.

    A vehicle already inside the zone (drift, a moving obstacle) may leave it:
    only rollouts that come closer than it is now are rejected there.
    """
    min_clear = inp.clearance_m.min(axis=1).astype(np.float64)
    limit = min(inp.inflation_m, inp.clearance_here_m)
    # Half a cell of slack: a rollout parallel to an edge samples it at other cells.
    inside = (min_clear <= 0.0) | (min_clear < limit - cfg.clearance_slack_m)
    room = np.maximum(min_clear - limit, 0.0)
    # Fox et al.: admissible only if the vehicle can still brake before the zone; a
    # rollout that never comes closer than the vehicle is now needs no braking.
    approaching = min_clear < inp.clearance_here_m - cfg.clearance_slack_m
    late = approaching & (rolls.speed_m_s > np.sqrt(2.0 * cfg.max_accel_m_s2 * room) + 1e-9)
    free = np.minimum(min_clear, cfg.clearance_cap_m) / cfg.clearance_cap_m
    return np.where(inside | late, np.inf, 1.0 - free)


def speed(rolls: Rollouts, inp: CriticInputs, cfg: DwaConfig) -> Array:
    """1 - v / v_max, 0..1."""
    return np.asarray(1.0 - rolls.speed_m_s / cfg.max_speed_m_s, dtype=np.float64)


def view(rolls: Rollouts, inp: CriticInputs, cfg: DwaConfig) -> Array:
    """1 - the share of the unseen route ahead inside the camera's footprint at the
    rollout's end, 0..1; 0 for every rollout when nothing on the route is unseen."""
    pts = inp.route_unseen_ne_m
    n = len(rolls.speed_m_s)
    if pts is None or len(pts) == 0 or not cfg.view.enabled:
        return np.zeros(n)
    share = in_view(rolls.positions_ne_m[:, -1, :], rolls.yaw_rad[:, -1], pts, cfg.view)
    return np.asarray(1.0 - share, dtype=np.float64)


CRITICS: Mapping[str, Critic] = MappingProxyType(
    {
        "progress": progress,
        "exposure": exposure,
        "heading": heading,
        "clearance": clearance,
        "speed": speed,
        "paper_cost": paper_cost,
        "view": view,
    }
)
"""Every critic by name; an objective is a weight per name."""

if tuple(CRITICS) != CRITIC_NAMES:  # the weights' fields are named after the critics
    raise RuntimeError(f"critics {tuple(CRITICS)} differ from CRITIC_NAMES {CRITIC_NAMES}")
