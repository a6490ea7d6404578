"""The planner cycle: global cost-to-go field, semantic DWA, and the recovery from stalls.

``kind`` selects what is flown:
  * ``dwa`` – plain DWA toward the goal (the paper's baseline: no semantic critic);
  * ``semantic-dwa`` – the paper's setting: semantic DWA toward the goal, its
    progress measured as straight-line distance (no global path);
  * ``hierarchical`` – semantic DWA whose progress critic descends the global
    planner's cost-to-go field, heading toward a lookahead point of its path.

With ``RecoveryConfig.global_path`` False ("semantic-dwa alone": no global
search at any point) semantic-dwa measures progress at level 0 with the
lookahead (``DwaConfig.lookahead_m``, :func:`companion.planning.dwa.lookahead_togo`:
straight rays over the known map past each rollout's end, no search); the
variant that recovers along a global path keeps plain distance.

:func:`step` is one cycle, ``(state, inputs, config) -> output`` (the output
carries the next state), in six steps, each its own function:

0. :func:`_retarget` – a goal that moved is a new target: the field made for the
   old one is dropped and the recovery starts afresh
   (:func:`companion.planning.recovery.retarget`), so that nothing steers to the
   old target;
1. :func:`_global_plan` – the global field and path: a search when there is no
   field, on a new target, when the map changed in the corridor ahead, or
   periodically (:mod:`companion.planning.replan`), else a traceback from here
   off the kept field (no search);
2. :func:`_target` – where the local planner heads: the goal, the path's lookahead
   point, or a back-off point;
3. :func:`_decide` – the local planner (:func:`companion.planning.dwa.plan`) with
   the level's critics, then a turn in place where the recovery wants one;
4. the compute budget (:func:`companion.planning.dwa.adapt_samples`);
5. the recovery's bookkeeping and level transition
   (:func:`companion.planning.recovery.advance`: stuck detection, levels,
   back-offs, detours, spins; its state is one :class:`RecoveryState`).

A goal on unreliable ground is still reached: the exposure critics do not
count ground within ``goal_exempt_m`` of the goal (:mod:`critics`), and the
field counts it like any other ground on the way.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from companion.core.choices import PLANNER_KINDS as KINDS
from companion.errors import ConfigError
from companion.mapping.planning_map import PlanningMap, map_changed_fraction
from companion.planning.critic_weights import objective_weights
from companion.planning.dwa import adapt_samples, plan
from companion.planning.dwa_types import DwaConfig, DwaResult, DwaState
from companion.planning.global_planner import (
    CostToGo,
    GlobalConfig,
    GlobalPath,
    lookahead_point,
    path_ahead,
    path_from,
    plan_path,
)
from companion.planning.recovery import (
    LEVELS,
    Cycle,
    RecoveryState,
    advance,
    back_off_target,
    commit_level,
    local_config,
    retarget,
)
from companion.planning.recovery_config import RecoveryConfig as RecoveryConfig  # re-exported
from companion.planning.replan import replan_reason
from companion.planning.spin import turn_in_place

ARRIVAL_SHARE = 0.5
"""The goal is reached within this share of its tolerance, on the estimate: the rest of
the tolerance is the estimate's error budget, so that the true end point lies within
the tolerance while the estimate is off by less than the other half (waypoints, which
only hand over to the next target, count the whole tolerance)."""

SETTLED_M_S = 0.3
"""Slower than this (m/s, horizontal) the vehicle has come to rest: within the whole
tolerance it then counts as arrived (it can get no closer: the goal by an obstacle)."""


def goal_reached(distance_m: float, tolerance_m: float, speed_m_s: float) -> bool:
    """The one arrival rule at the goal, the planner's and the mission runner's: within
    ``ARRIVAL_SHARE`` of the tolerance, or within all of it at rest (metres, m/s)."""
    if distance_m < tolerance_m * ARRIVAL_SHARE:
        return True
    return distance_m < tolerance_m and speed_m_s < SETTLED_M_S


@dataclass(frozen=True)
class PlannerConfig:
    kind: str = "hierarchical"
    dwa: DwaConfig = field(default_factory=DwaConfig)
    global_planner: GlobalConfig = field(default_factory=GlobalConfig)
    recovery: RecoveryConfig = field(default_factory=RecoveryConfig)
    deadline_s: float = 0.05
    adapt_budget: bool = True
    goal_tolerance_m: float = 2.0
    # A goal farther than this (metres) from the one aimed at is a new target (_retarget).
    retarget_m: float = 0.5
    # The exposure discount (1/s) of the hierarchical planner, which follows the global
    # field: the field prices the ground past a rollout's end undiscounted, so the
    # exposure met along the rollout is priced the same way, or a rollout that ends deep
    # inside costly ground gains the field's drop for less than it pays (tuning worlds
    # 2000-2007: avoided 0.68 against 0.63 at the paper's 0.2).
    field_discount_per_s: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ConfigError("planner.kind", f"must be one of {', '.join(KINDS)}")
        if not self.deadline_s > 0:
            raise ConfigError("planner.deadline_s", "must be > 0")
        if not self.retarget_m > 0:
            raise ConfigError("planner.retarget_m", "must be > 0")
        if not self.field_discount_per_s >= 0:
            raise ConfigError("planner.field_discount_per_s", "must be >= 0")

    @property
    def local(self) -> DwaConfig:
        """The local planner's configuration for this kind. Default weights price
        exposure with this configuration's global k (``critic_weights.objective_weights``)."""
        dwa = self.dwa
        if dwa.weights is None:
            k = self.global_planner.cost_weight
            dwa = replace(dwa, weights=objective_weights(dwa.objective, dwa.max_speed_m_s, k))
        dwa = replace(dwa, lookahead_k=self.global_planner.cost_weight)
        if self.kind == "hierarchical":
            dwa = replace(dwa, discount_per_s=self.field_discount_per_s)
        if self.kind == "semantic-dwa" and self.recovery.global_path:
            # The lookahead is the purely local variant's view past its rollouts; the
            # variant that recovers along a global path keeps plain distance (its
            # figures and tests were made so; with the lookahead it hovered longer).
            dwa = replace(dwa, lookahead_m=0.0)
        return dwa.plain if self.kind == "dwa" else dwa

    @property
    def global_search(self) -> GlobalConfig:
        """The global search for this kind: plain DWA's recovery path ignores cost;
        semantic-dwa's recovery path keeps ``recovery.path_margin_m`` off costly ground
        (it joins the path with its own momentum, off the path); the hierarchical
        planner's keeps ``global_planner.cost_margin_m``."""
        if self.kind == "dwa":
            return replace(self.global_planner, cost_weight=0.0, cost_margin_m=0.0)
        if self.kind == "semantic-dwa":
            return replace(self.global_planner, cost_margin_m=self.recovery.path_margin_m)
        return self.global_planner


@dataclass(frozen=True)
class PlannerState:
    """What carries over between cycles.

    ``goal_ne_m``: the target the field and the recovery aim at (metres; None
    before the first cycle). ``path``/``field``/``planned_on``/``last_plan_s``: the
    last global path and search, the map it was made on and when (s; None:
    never). ``samples``: the
    local planner's sample count (None: the configured one). ``recovery``: the
    recovery's state (:class:`companion.planning.recovery.RecoveryState`).
    """

    goal_ne_m: tuple[float, float] | None = None
    path: GlobalPath | None = None
    field: CostToGo | None = None
    planned_on: PlanningMap | None = None
    last_plan_s: float | None = None
    samples: int | None = None
    # dataclasses.field: the name ``field`` is this class's own attribute above.
    recovery: RecoveryState = dataclasses.field(default_factory=RecoveryState)

    @property
    def recoveries(self) -> int:
        """How many recoveries have started (``recovery.recoveries``)."""
        return self.recovery.recoveries


@dataclass(frozen=True)
class PlannerInputs:
    """One cycle's inputs: the vehicle, the map, the goal (metres), the time (s)."""

    vehicle: DwaState
    pmap: PlanningMap
    goal_ne_m: tuple[float, float]
    now_s: float


@dataclass(frozen=True)
class PlannerOutput:
    """One cycle's decision and the next state.

    ``cycle_s`` times the local planner only, ``global_s`` the global part;
    ``replan_reason`` why this cycle searched anew (:data:`replan.REASONS`; "" when
    it did not, ``replanned`` False);
    ``map_changed_fraction`` is the share of cells changed since the last plan (1 before
    the first; on a replan, the change that triggered it);
    ``togo`` the to-go measure now; ``recovery_level`` the level this cycle flew
    (0-3, :mod:`companion.planning.recovery`) and ``recovery`` its name ("",
    "follow-path", "commit", "back-off"); ``stuck`` is True while level 3 backs off
    (the flight log's "stuck"); the decision's ``rejected_by`` says which critic
    rejected what when nothing was admissible.
    """

    state: PlannerState
    decision: DwaResult
    target_ne_m: tuple[float, float]
    replanned: bool
    budget_adapted: bool
    cycle_s: float
    at_goal: bool
    global_s: float = 0.0
    map_changed_fraction: float = 0.0
    togo: float = 0.0
    recovery_level: int = 0
    recovery: str = ""
    stuck: bool = False
    replan_reason: str = ""


RECOVERIES = LEVELS
"""The recovery levels' names, by level (:data:`companion.planning.recovery.LEVELS`)."""


@dataclass(frozen=True)
class _GlobalStep:
    """Step 1's result: the path and field in use this cycle and what to keep."""

    path: GlobalPath | None
    field: CostToGo | None
    planned_on: PlanningMap | None
    last_plan_s: float | None
    reason: str
    changed: float

    @property
    def replanned(self) -> bool:
        return self.reason != ""


def step(
    state: PlannerState,
    inputs: PlannerInputs,
    cfg: PlannerConfig,
    clock: Callable[[], float] = time.perf_counter,
) -> PlannerOutput:
    """One planning cycle (see the module docstring).

    The budget controller times the local (DWA) part only; a global replan is
    timed apart, in ``global_s``.
    """
    t_global = clock()
    v = inputs.vehicle
    here = (v.north_m, v.east_m)
    goal = inputs.goal_ne_m
    state, retargeted = _retarget(state, goal, inputs.now_s, cfg)
    rec = state.recovery
    follows_path = cfg.kind == "hierarchical" or (rec.level >= 1 and cfg.recovery.global_path)
    glob = _global_plan(state, inputs, cfg, follows_path, retargeted)
    level = commit_level(rec.level, glob.path, here, inputs.pmap, cfg.recovery)
    active = glob.field if follows_path else None
    target = _target(glob.path, active, rec, level, here, goal, cfg)
    t0 = clock()
    global_s = t0 - t_global

    local = local_config(cfg, level, follows_path)
    samples = state.samples or local.samples
    decision, spinning = _decide(inputs, target, level, active, glob.path, local, samples, cfg)
    elapsed = clock() - t0
    adapted = False
    if cfg.adapt_budget:
        samples, adapted = adapt_samples(
            samples, elapsed, cfg.deadline_s, max_samples=max(local.samples, 50)
        )

    togo = float(active.at(here[0], here[1])) if active is not None else math.dist(goal, here)
    cycle = Cycle(
        now_s=inputs.now_s,
        here_ne_m=here,
        goal_ne_m=goal,
        pmap=inputs.pmap,
        level=level,
        path=glob.path,
        field=active,
        togo=togo,
        replanned=glob.replanned,
        spinning=spinning,
        vehicle=v,
        command_m_s=decision.speed_m_s,
        local=local,
    )
    new_state = replace(
        state,
        path=glob.path,
        field=glob.field,
        planned_on=glob.planned_on,
        last_plan_s=glob.last_plan_s,
        samples=samples,
        recovery=advance(rec, cycle, cfg),
    )
    at_goal = goal_reached(math.dist(goal, here), cfg.goal_tolerance_m, abs(v.speed_m_s))
    return PlannerOutput(
        new_state,
        decision,
        target,
        glob.replanned,
        adapted,
        elapsed,
        at_goal,
        global_s,
        glob.changed,
        togo,
        level,
        RECOVERIES[level],
        level == 3,
        glob.reason,
    )


def _retarget(
    state: PlannerState, goal: tuple[float, float], now_s: float, cfg: PlannerConfig
) -> tuple[PlannerState, bool]:
    """Step 0: the state aimed at ``goal``, and whether that is a new target (the goal
    moved more than ``retarget_m`` from the one aimed at). A new target drops the path
    and field made for the old one (step 1 searches afresh where a path is followed)
    and starts the recovery afresh: its level, back-off point and stall clock all
    belonged to the old target."""
    aimed = state.goal_ne_m
    if aimed is not None and math.dist(aimed, goal) <= cfg.retarget_m:
        return state, False
    fresh = replace(state, goal_ne_m=goal)
    if aimed is None:
        return fresh, False
    return replace(fresh, path=None, field=None, recovery=retarget(state.recovery, now_s)), True


def _global_plan(
    state: PlannerState,
    inputs: PlannerInputs,
    cfg: PlannerConfig,
    follows_path: bool,
    retargeted: bool,
) -> _GlobalStep:
    """Step 1: where a path is followed, a search when there is no field (a new target's
    was dropped) or :func:`companion.planning.replan.replan_reason` says so; else a
    traceback from here off the kept field (no search). A kind that follows no path
    this cycle keeps what it had."""
    pmap, now = inputs.pmap, inputs.now_s
    here = (inputs.vehicle.north_m, inputs.vehicle.east_m)
    planned_on, last_plan = state.planned_on, state.last_plan_s
    changed = 1.0 if planned_on is None else map_changed_fraction(planned_on, pmap)
    kept = _GlobalStep(state.path, state.field, planned_on, last_plan, "", changed)
    if not follows_path:
        return kept
    path = None
    if state.field is None or planned_on is None or last_plan is None:
        reason: str | None = "target" if retargeted else "no-field"
    else:
        path = path_from(state.field, here)
        reason = replan_reason(planned_on, last_plan, path, pmap, here, now, cfg.global_search)
    if reason is None:
        return replace(kept, path=path)
    path, ctg = plan_path(pmap, here, inputs.goal_ne_m, cfg.global_search)
    return _GlobalStep(path, ctg, pmap, now, reason, changed)


def _target(
    path: GlobalPath | None,
    active: CostToGo | None,
    rec: RecoveryState,
    level: int,
    here: tuple[float, float],
    goal: tuple[float, float],
    cfg: PlannerConfig,
) -> tuple[float, float]:
    """Step 2: the back-off point at level 3; else the path's lookahead point while a
    field is followed and the path reaches the goal; else the goal."""
    back_off = back_off_target(rec, level)
    if back_off is not None:
        return back_off
    if active is not None and path is not None and path.found:
        return lookahead_point(path, here, cfg.global_planner.lookahead_m)
    return goal


def _decide(
    inputs: PlannerInputs,
    target: tuple[float, float],
    level: int,
    active: CostToGo | None,
    path: GlobalPath | None,
    local: DwaConfig,
    samples: int,
    cfg: PlannerConfig,
) -> tuple[DwaResult, bool]:
    """Step 3: the local planner's decision toward the target, or a turn in place
    (:func:`companion.planning.recovery.turn_in_place`), and whether it spins."""
    v, goal = inputs.vehicle, inputs.goal_ne_m
    here = (v.north_m, v.east_m)
    if path is not None and path.found:
        route = path_ahead(path, here, local.view.route_m)
    else:
        route = np.array([here, goal], dtype=np.float64)
    if level == 3:
        # Back off: distance to the point is the progress, no field, no arrival.
        decision = plan(
            v, inputs.pmap, target, local, samples=samples, goal_ne_m=target, route_ne_m=route
        )
    else:
        near_goal = math.hypot(target[0] - goal[0], target[1] - goal[1]) < 1e-6
        decision = plan(
            v,
            inputs.pmap,
            target,
            local,
            samples=samples,
            arrive=near_goal,
            goal_ne_m=goal,
            field=active,
            route_ne_m=route,
        )
    return turn_in_place(decision, v, level, path, target, local, cfg.recovery)
