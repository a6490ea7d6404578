"""The planner cycle: global cost-to-go field, semantic DWA, stuck detection and recovery.

``kind`` selects what is flown:
  * ``dwa`` – plain DWA toward the goal (the paper's baseline: no semantic critic);
  * ``semantic-dwa`` – the paper's setting: semantic DWA toward the goal, its
    progress measured as straight-line distance (no global path);
  * ``hierarchical`` – semantic DWA whose progress critic descends the global
    planner's cost-to-go field, heading toward a lookahead point of its path.

Never stall. The cycle tracks the to-go measure (cost-to-go along the field
when one is in use, else distance to the goal); when it has not improved by
``progress_m`` for ``stuck_after_s``, a recovery starts, in two levels:
  1. follow the global path (kinds that fly without one plan it now, on the
     current map; for ``dwa`` with k = 0, distance and obstacles only), all
     critics as before;
  2. if still stuck after another ``stuck_after_s``: the same with the
     exposure critic off. The field still prices every metre of costly
     ground, so the path stays the cheapest way on; what goes is the
     per-second price, which from a standstill at the edge of ground that
     cannot be avoided makes every slow entry look worse than waiting (the
     acceleration limit keeps the first rollouts slow).
``hierarchical`` starts at level 2 (it already follows the path). An
objective without a progress critic (``paper``) recovers with the default
critics, which can follow the field.
While recovering from standstill, the vehicle first turns in place toward
where the path leaves (a spin): a hovering vehicle's rollouts are too short
to see past a ridge of the field, e.g. the nearest way off a road that lies
to its side.
A recovery ends once the vehicle has made ``exit_progress_m`` along the field
*and* stands on ground cheaper than ``exit_cost`` (ending it in the middle of
a water crossing would let the local planner turn back). A cycle in which no
rollout is admissible rotates in place toward the target (a rotation cannot
collide) instead of hovering.

A goal on unreliable ground is still reached: the exposure critics do not
count ground within ``goal_exempt_m`` of the goal (:mod:`critics`), and the
field counts it like any other ground on the way.

:func:`step` is one cycle: ``(state, inputs, config) -> output``; the output
carries the next state. Replanning happens when there is no field yet or when
the map changed by more than the configured share since the last plan
(``map_changed_fraction``, computed here against the map the plan was made on).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

from companion.errors import ConfigError
from companion.planning.costmap import PlanningMap, map_changed_fraction, sample
from companion.planning.dwa import DwaConfig, DwaResult, DwaState, adapt_samples, plan
from companion.planning.global_planner import (
    CostToGo,
    GlobalConfig,
    GlobalPath,
    lookahead_point,
    path_from,
    plan_path,
    should_replan,
)

KINDS = ("dwa", "semantic-dwa", "hierarchical")


@dataclass(frozen=True)
class RecoveryConfig:
    """When a flight counts as stuck and when a recovery ends.

    Attributes:
        stuck_after_s: no progress for this long starts a recovery, seconds.
        progress_m: the to-go improvement that counts as progress (cost-metres
            along a field, else metres).
        exit_progress_m: progress a recovery must make before it may end (same units).
        exit_cost: ... and the map cost (0..1) under the vehicle must be below this.
        spin_lookahead_m, spin_above_rad: a recovering vehicle at standstill turns in
            place toward the path point this far ahead (metres) while it faces more
            than this angle (radians) away from it.
    """

    stuck_after_s: float = 4.0
    progress_m: float = 1.0
    exit_progress_m: float = 6.0
    exit_cost: float = 0.5
    spin_lookahead_m: float = 3.0
    spin_above_rad: float = math.radians(25.0)

    def __post_init__(self) -> None:
        if not self.stuck_after_s > 0 or not self.progress_m > 0:
            raise ConfigError("planner.recovery", "stuck_after_s and progress_m must be > 0")
        if self.exit_progress_m < 0 or not 0 < self.exit_cost <= 1:
            raise ConfigError("planner.recovery", "exit_progress_m >= 0, exit_cost in (0, 1]")


@dataclass(frozen=True)
class PlannerConfig:
    kind: str = "hierarchical"
    dwa: DwaConfig = field(default_factory=DwaConfig)
    global_planner: GlobalConfig = field(default_factory=GlobalConfig)
    recovery: RecoveryConfig = field(default_factory=RecoveryConfig)
    deadline_s: float = 0.05
    adapt_budget: bool = True
    goal_tolerance_m: float = 2.0

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ConfigError("planner.kind", f"must be one of {', '.join(KINDS)}")
        if not self.deadline_s > 0:
            raise ConfigError("planner.deadline_s", "must be > 0")

    @property
    def local(self) -> DwaConfig:
        """The local planner's configuration for this kind."""
        return self.dwa.plain if self.kind == "dwa" else self.dwa

    @property
    def global_search(self) -> GlobalConfig:
        """The global search for this kind: plain DWA's recovery path ignores cost."""
        return (
            replace(self.global_planner, cost_weight=0.0)
            if self.kind == "dwa"
            else (self.global_planner)
        )


@dataclass(frozen=True)
class PlannerState:
    """What carries over between cycles.

    ``field``/``planned_on``/``last_plan_s``: the last global search, the map it
    was made on and when (s). ``best_togo``/``best_togo_s``: the best to-go
    measure so far and when it was reached; ``measure`` which measure that is
    ("field" or "distance"). ``recovery_level`` 0 (none), 1 or 2 (module
    docstring); ``recovery_entry_togo`` the measure when it started;
    ``recoveries`` how many have started.
    """

    path: GlobalPath | None = None
    field: CostToGo | None = None
    planned_on: PlanningMap | None = None
    last_plan_s: float | None = None
    samples: int | None = None
    best_togo: float = math.inf
    best_togo_s: float = 0.0
    measure: str = ""
    recovery_level: int = 0
    recovery_entry_togo: float | None = None
    recoveries: int = 0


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
    ``map_changed_fraction`` is the share of cells changed since the last plan;
    ``togo`` the to-go measure now; ``recovery_level`` the level this cycle flew.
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


def _rotate_toward(
    decision: DwaResult, v: DwaState, target: tuple[float, float], cfg: DwaConfig
) -> DwaResult:
    """Nothing admissible: turn in place toward the target, within one period's yaw
    acceleration, instead of hovering facing the same way."""
    bearing = math.atan2(target[1] - v.east_m, target[0] - v.north_m)
    err = math.atan2(math.sin(bearing - v.yaw_rad), math.cos(bearing - v.yaw_rad))
    step = cfg.max_yaw_accel_rad_s2 * cfg.dt_s
    wanted = max(-cfg.max_yawrate_rad_s, min(cfg.max_yawrate_rad_s, err / cfg.dt_s))
    w = max(v.yawrate_rad_s - step, min(v.yawrate_rad_s + step, wanted))
    return replace(decision, speed_m_s=0.0, yawrate_rad_s=w)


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
    at_goal = math.hypot(goal[0] - here[0], goal[1] - here[1]) < cfg.goal_tolerance_m
    level = state.recovery_level
    uses_global = cfg.kind == "hierarchical" or level >= 1
    changed = (
        1.0 if state.planned_on is None else map_changed_fraction(state.planned_on, inputs.pmap)
    )
    ctg, planned_on, last_plan, replanned = state.field, state.planned_on, state.last_plan_s, False
    path = state.path
    if uses_global and (
        ctg is None or should_replan(last_plan, inputs.now_s, changed, cfg.global_search)
    ):
        path, ctg = plan_path(inputs.pmap, here, goal, cfg.global_search)
        planned_on, last_plan, replanned, changed = inputs.pmap, inputs.now_s, True, 0.0
    elif uses_global and ctg is not None:
        path = path_from(ctg, here)  # a traceback from here: no new search
    active = ctg if uses_global else None
    target = goal
    if active is not None and path is not None and path.found:
        target = lookahead_point(path, here, cfg.global_planner.lookahead_m)
    t0 = clock()
    global_s = t0 - t_global

    local = cfg.local
    if level >= 1 and local.critic_weights.progress == 0:
        # An objective without a progress critic (the paper's) cannot follow the
        # field: the recovery flies the default critics (plain for dwa).
        local = replace(local, objective="progress", weights=None)
        local = local.plain if cfg.kind == "dwa" else local
    if level >= 2:
        local = local.without_exposure
    near_goal = math.hypot(target[0] - goal[0], target[1] - goal[1]) < 1e-6
    samples = state.samples or local.samples
    decision = plan(
        v,
        inputs.pmap,
        target,
        local,
        samples=samples,
        arrive=near_goal,
        goal_ne_m=goal,
        field=active,
    )
    if decision.reason is not None:
        decision = _rotate_toward(decision, v, target, local)
    elif (
        level >= 1
        and path is not None
        and path.found
        and max(v.speed_m_s, decision.speed_m_s) < 0.5
    ):
        # Recovering from standstill: the rollouts of a hovering vehicle are too short to
        # see past a ridge of the field (an exit from costly ground that lies to the
        # side). Turn toward where the path leaves first, then fly (Nav2's spin).
        near = lookahead_point(path, here, cfg.recovery.spin_lookahead_m)
        bearing = math.atan2(near[1] - here[1], near[0] - here[0])
        off = math.atan2(math.sin(bearing - v.yaw_rad), math.cos(bearing - v.yaw_rad))
        if abs(off) > cfg.recovery.spin_above_rad:
            decision = _rotate_toward(decision, v, near, local)
    elapsed = clock() - t0
    adapted = False
    if cfg.adapt_budget:
        samples, adapted = adapt_samples(
            samples, elapsed, cfg.deadline_s, max_samples=max(local.samples, 50)
        )

    # Progress bookkeeping and the stuck detector.
    measure = "field" if active is not None else "distance"
    togo = (
        float(active.at(here[0], here[1]))
        if active is not None
        else math.hypot(goal[0] - here[0], goal[1] - here[1])
    )
    best, best_s = state.best_togo, state.best_togo_s
    if measure != state.measure or replanned:
        best, best_s = togo, inputs.now_s  # a new measure: its values are not comparable
    elif togo < best - cfg.recovery.progress_m:
        best, best_s = togo, inputs.now_s
    stuck = inputs.now_s - best_s > cfg.recovery.stuck_after_s
    entry = state.recovery_entry_togo
    next_level, recoveries = level, state.recoveries
    if level >= 1 and entry is None:
        entry = togo
    if stuck and level < 2:
        next_level = 2 if (cfg.kind == "hierarchical" or level == 1) else 1
        recoveries += 1 if level == 0 else 0
        best_s, entry = inputs.now_s, None
    elif level >= 1 and entry is not None and entry - togo >= cfg.recovery.exit_progress_m:
        ground = float(sample(inputs.pmap.grid, inputs.pmap.cost, here[0], here[1], 1.0))
        if ground < cfg.recovery.exit_cost:
            next_level, entry = 0, None
    elif stuck:
        best_s = inputs.now_s  # already recovering: the spin and the path take it on
    new_state = replace(
        state,
        path=path,
        field=ctg,
        planned_on=planned_on,
        last_plan_s=last_plan,
        samples=samples,
        best_togo=best,
        best_togo_s=best_s,
        measure=measure,
        recovery_level=next_level,
        recovery_entry_togo=entry,
        recoveries=recoveries,
    )
    return PlannerOutput(
        new_state,
        decision,
        target,
        replanned,
        adapted,
        elapsed,
        at_goal,
        global_s,
        changed,
        togo,
        level,
    )
