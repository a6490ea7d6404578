"""The hierarchical planner: global A* path, semantic DWA toward a lookahead point.

``kind`` selects what is flown:
  * ``dwa`` – plain DWA toward the goal (the paper's baseline, e = 0);
  * ``semantic-dwa`` – the paper's setting: semantic DWA toward the goal;
  * ``hierarchical`` – semantic DWA toward a lookahead point of the A* path.

:func:`step` is one cycle: ``(state, inputs, config) -> output``; the
output carries the next state (path, replan time, sample count).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

from companion.errors import ConfigError
from companion.planning.costmap import PlanningMap
from companion.planning.dwa import DwaConfig, DwaResult, DwaState, adapt_samples, plan
from companion.planning.global_planner import (
    GlobalConfig,
    GlobalPath,
    lookahead_point,
    plan_path,
    should_replan,
)

KINDS = ("dwa", "semantic-dwa", "hierarchical")


@dataclass(frozen=True)
class PlannerConfig:
    kind: str = "hierarchical"
    dwa: DwaConfig = field(default_factory=DwaConfig)
    global_planner: GlobalConfig = field(default_factory=GlobalConfig)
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
        return self.dwa.plain if self.kind == "dwa" else self.dwa


@dataclass(frozen=True)
class PlannerState:
    """What carries over between cycles."""

    path: GlobalPath | None = None
    last_plan_s: float | None = None
    samples: int | None = None


@dataclass(frozen=True)
class PlannerInputs:
    vehicle: DwaState
    pmap: PlanningMap
    goal_ne_m: tuple[float, float]
    now_s: float
    map_changed_fraction: float = 0.0


@dataclass(frozen=True)
class PlannerOutput:
    state: PlannerState
    decision: DwaResult
    target_ne_m: tuple[float, float]
    replanned: bool
    budget_adapted: bool
    cycle_s: float
    at_goal: bool
    global_s: float = 0.0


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
    path, last_plan, replanned = state.path, state.last_plan_s, False
    target = goal
    if cfg.kind == "hierarchical":
        if path is None or should_replan(
            last_plan, inputs.now_s, inputs.map_changed_fraction, cfg.global_planner
        ):
            path, last_plan, replanned = (
                plan_path(inputs.pmap, here, goal, cfg.global_planner),
                inputs.now_s,
                True,
            )
        if path.found:
            target = lookahead_point(path, here, cfg.global_planner.lookahead_m)
    t0 = clock()
    global_s = t0 - t_global
    near_goal = math.hypot(target[0] - goal[0], target[1] - goal[1]) < 1e-6
    samples = state.samples or cfg.local.samples
    decision = plan(v, inputs.pmap, target, cfg.local, samples=samples, arrive=near_goal)
    elapsed = clock() - t0
    adapted = False
    if cfg.adapt_budget:
        samples, adapted = adapt_samples(
            samples, elapsed, cfg.deadline_s, max_samples=max(cfg.local.samples, 50)
        )
    return PlannerOutput(
        replace(state, path=path, last_plan_s=last_plan, samples=samples),
        decision,
        target,
        replanned,
        adapted,
        elapsed,
        at_goal,
        global_s,
    )
