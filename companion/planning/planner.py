"""The planner cycle: global cost-to-go field, semantic DWA, stuck detection and recovery.

``kind`` selects what is flown:
  * ``dwa`` – plain DWA toward the goal (the paper's baseline: no semantic critic);
  * ``semantic-dwa`` – the paper's setting: semantic DWA toward the goal, its
    progress measured as straight-line distance (no global path);
  * ``hierarchical`` – semantic DWA whose progress critic descends the global
    planner's cost-to-go field, heading toward a lookahead point of its path.

Never stall. The cycle tracks the to-go measure (cost-to-go along the field
when one is in use, else distance to the goal); a recovery starts when it has
not improved by ``progress_m`` for ``stuck_after_s`` or, for the semantic
kinds, as soon as the local planner has dawdled (chosen to fly below
``slow_below`` of the cruise speed without speeding up, i.e. without a command
that uses half a period's acceleration or more: a hover's commands jitter by
less about the speed it holds) for ``slow_after_s``:
the exposure critic makes waiting at the edge of costly ground free, so the
local planner alone cannot tell a band with a gap from one without, and it
gets a short look only. Recovery levels:
  1. follow the global path (kinds that fly without one plan it now, on the
     current map; for ``dwa`` with k = 0, distance and obstacles only), all
     critics as before;
  2. the same with the exposure critic off: a commitment to the crossing the
     path makes. The field still prices every metre of costly ground, so the
     path stays the cheapest way on; what goes is the per-second price, which
     at the edge of ground that cannot be avoided makes every slow entry look
     worse than waiting. Level 1 becomes level 2 at once when the path's next
     ``costly_ahead_m`` metres lie mostly on ground costlier than ``exit_cost``
     (the crossing is what the path wants: no point in looking again);
  3. if still stuck at level 2: back off, exposure off, toward the point of
     the recent trajectory ``back_off_m`` behind, then level 2 again
     (:attr:`PlannerOutput.stuck` is set while it does). Without a global path
     (dwa or semantic-dwa with ``RecoveryConfig.global_path`` False), the second and later
     back-offs of one recovery, when an obstacle lies across the straight line
     to the goal, are detours instead (:func:`detour_point`: round it, as a bug
     algorithm follows an edge), since backing off along the trail only leads
     back into the same local minimum of the distance to the goal.
With ``RecoveryConfig.global_path`` False ("semantic-dwa alone": no global
search at any point), semantic-dwa recovers without a global path: level 1
(and 2) fly straight to the goal with the exposure critic off, progress as
distance; level 3 as above. At level 0 that variant measures progress with the
lookahead (``DwaConfig.lookahead_m``, :func:`companion.planning.dwa.lookahead_togo`:
straight rays over the known map past each rollout's end, no search); the
variant that recovers along a global path keeps plain distance.
``hierarchical`` goes from level 0 straight to level 2 (it already follows
the path: level 1 would change nothing). An objective without a progress critic
(``paper``) recovers with the default critics, which can follow the field.
A replan resets the best to-go value (a new field's values are not comparable)
but not the time it was reached, so that a map that keeps changing cannot hide
a stall; so does the end of a detour (going round takes the vehicle farther
from the goal on purpose).
While recovering slowly (below ``spin_below_m_s``), the vehicle first turns
in place toward where the path leaves (a spin): a slow vehicle's rollouts are
too short to see past a ridge of the field, e.g. the nearest way off a road
that lies to its side, and one that dawdled faces the way it came, not the
path's way. A spin holds the stall clock for the first ``stuck_after_s`` of a
level only (a spin that never lines up must not hide a stall). A back-off or
detour (level 3) slower than ``spin_below_m_s`` likewise turns toward its point
at the full rate first (its time limit allows for a half turn): pressed
against what stopped it, the rollouts that move close in on it, and the
critics' turn slows as the heading nears.
A recovery ends once the vehicle has made ``exit_progress_m`` along the field
*and* stands on ground cheaper than ``exit_cost``, with no crossing of costly
ground next on the path (ending it in the middle of, or just before, a water
crossing would let the local planner turn back) *and*, for kinds that
fly without a field, the straight line to the goal costs at most
``exit_slack`` more than the field says (else the distance-to-goal progress
would turn the vehicle back toward what the path went round). A cycle in which no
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

import numpy as np
import numpy.typing as npt

from companion.core.choices import PLANNER_KINDS as KINDS
from companion.errors import ConfigError
from companion.mapping.planning_map import (
    PlanningMap,
    map_changed_fraction,
    sample,
    sample_clearance_cost,
)
from companion.planning.critics import objective_weights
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


@dataclass(frozen=True)
class RecoveryConfig:
    """When a flight counts as stuck and when a recovery ends.

    Attributes:
        stuck_after_s: no progress for this long starts a recovery, seconds.
        progress_m: the to-go improvement that counts as progress (cost-metres
            along a field, else metres).
        exit_progress_m: progress a recovery must make before it may end (same units).
        exit_cost: ... and the map cost (0..1) under the vehicle must be below this.
        exit_slack: ... and, for the kinds that fly without a field, the straight line to
            the goal must cost (1 + k cost a metre) at most this share more than the
            field's cost-to-go: the local planner's own measure no longer turns it
            back from the path.
        spin_lookahead_m, spin_above_rad, spin_below_m_s: a recovering vehicle slower
            than ``spin_below_m_s`` turns in place toward the path point this far ahead
            (metres), or at level 3 toward its back-off point, while it faces more than
            this angle (radians) away from it.
        slow_after_s, slow_below: the semantic kinds start a recovery once they have
            chosen to fly below ``slow_below`` x cruise speed, without speeding up
            (a command at least half a period's acceleration above the current speed),
            for this long (seconds), away from the goal.
        costly_ahead_m, costly_min_m: level 1 becomes level 2 when at least
            ``costly_min_m`` of the path's next ``costly_ahead_m`` metres lie on
            ground costlier than ``exit_cost``.
        back_off_m: level 3 backs off toward the point of the recent trajectory this
            far (metres) from the vehicle.
        global_path: recoveries of the kinds that fly without a global path plan one
            (levels 1 and 2 follow it); False keeps them local: level 1 commits
            straight to the goal with the exposure critic off, no path, no field.
        detour_m, detour_angles_rad, detours_max: without a global path, a back-off
            after the first in one recovery, with an obstacle across the line to the
            goal, is a detour instead (:func:`detour_point`): toward the end of a
            straight ray this long (metres), free of the inflated zone, at one of
            these angles from the goal's bearing (radians). A detour that arrives with
            the line still blocked is followed by the next, computed afresh from
            there; the first ``detours_max`` of a recovery keep to the left, the next
            as many to the right, then its back-offs follow the trail again. The line
            counts as blocked for that while it passes within ``detour_margin_m``
            (metres) of the inflated zone: one that grazes an edge is flown slowly.
        path_margin_m: semantic-dwa's recovery path keeps this far off costly ground
            (``GlobalConfig.cost_margin_m`` for its search): it joins the path from
            where it dawdled, with its own momentum, and tracks it less closely than
            a vehicle that has followed the path all along.
    """

    stuck_after_s: float = 4.0
    progress_m: float = 1.0
    exit_progress_m: float = 6.0
    exit_cost: float = 0.5
    exit_slack: float = 0.1
    spin_lookahead_m: float = 3.0
    spin_above_rad: float = math.radians(25.0)
    spin_below_m_s: float = 1.5
    slow_after_s: float = 1.0
    slow_below: float = 0.5
    costly_ahead_m: float = 8.0
    costly_min_m: float = 2.0
    back_off_m: float = 5.0
    path_margin_m: float = 1.0
    global_path: bool = True
    detour_m: float = 12.0
    detours_max: int = 8
    detour_margin_m: float = 2.0
    detour_angles_rad: tuple[float, ...] = tuple(math.radians(a) for a in (45.0, 90.0, 135.0))

    def __post_init__(self) -> None:
        if not 0 <= self.slow_below < 1 or not self.slow_after_s > 0:
            raise ConfigError("planner.recovery", "slow_after_s > 0, slow_below in [0, 1)")
        if not self.stuck_after_s > 0 or not self.progress_m > 0:
            raise ConfigError("planner.recovery", "stuck_after_s and progress_m must be > 0")
        if self.exit_progress_m < 0 or not 0 < self.exit_cost <= 1:
            raise ConfigError("planner.recovery", "exit_progress_m >= 0, exit_cost in (0, 1]")
        if not self.detour_m > 0 or self.detours_max < 1 or self.detour_margin_m < 0:
            raise ConfigError(
                "planner.recovery", "detour_m > 0, detours_max >= 1, detour_margin_m >= 0"
            )
        if not self.detour_angles_rad or not all(0 < a < math.pi for a in self.detour_angles_rad):
            raise ConfigError("planner.recovery.detour_angles_rad", "need angles in (0, pi)")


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
        """The local planner's configuration for this kind. Default weights price
        exposure with this configuration's global k (``critics.objective_weights``)."""
        dwa = self.dwa
        if dwa.weights is None:
            k = self.global_planner.cost_weight
            dwa = replace(dwa, weights=objective_weights(dwa.objective, dwa.max_speed_m_s, k))
        dwa = replace(dwa, lookahead_k=self.global_planner.cost_weight)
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
        (it joins the path with its own momentum, off the path)."""
        if self.kind == "dwa":
            return replace(self.global_planner, cost_weight=0.0)
        if self.kind == "semantic-dwa":
            margin = max(self.global_planner.cost_margin_m, self.recovery.path_margin_m)
            return replace(self.global_planner, cost_margin_m=margin)
        return self.global_planner


@dataclass(frozen=True)
class PlannerState:
    """What carries over between cycles.

    ``field``/``planned_on``/``last_plan_s``: the last global search, the map it
    was made on and when (s). ``best_togo``/``best_togo_s``: the best to-go
    measure so far and when it was reached; ``measure`` which measure that is
    ("field" or "distance"). ``recovery_level`` 0 (none), 1, 2 or 3 (module
    docstring); ``recovery_entry_togo`` the measure when it started;
    ``recoveries`` how many have started. ``slow_since_s``: since when the local
    planner has dawdled (None: it does not). ``trail``: recent (time s, north m,
    east m), one every half second; ``back_off_to``/``back_off_since_s``: level 3's
    target and start; ``back_offs`` how many level 3 has flown (detours included),
    ``recovery_back_offs`` how many in the current recovery; ``detours`` how many
    of those were detours and ``detouring`` whether level 3 flies one now;
    ``level_since_s`` when the current recovery level began (s).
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
    slow_since_s: float | None = None
    trail: tuple[tuple[float, float, float], ...] = ()
    back_off_to: tuple[float, float] | None = None
    back_off_since_s: float | None = None
    back_offs: int = 0
    recovery_back_offs: int = 0
    detours: int = 0
    detouring: bool = False
    level_since_s: float = 0.0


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
    ``map_changed_fraction`` is the share of cells changed since the last plan (1 before
    the first; on a replan, the change that triggered it);
    ``togo`` the to-go measure now; ``recovery_level`` the level this cycle flew
    (0-3, module docstring) and ``recovery`` its name ("", "follow-path",
    "commit", "back-off"); ``stuck`` is True while level 3 backs off (the flight
    log's "stuck"); the decision's ``rejected_by`` says which critic rejected
    what when nothing was admissible.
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


RECOVERIES = ("", "follow-path", "commit", "back-off")
"""The recovery levels' names, by level."""
TRAIL_PERIOD_S = 0.5
TRAIL_KEEP_S = 30.0


def _costly_ahead(
    path: GlobalPath, here: tuple[float, float], pmap: PlanningMap, cfg: RecoveryConfig
) -> bool:
    """Whether at least ``costly_min_m`` of the path's next ``costly_ahead_m`` metres
    lie on ground costlier than ``exit_cost`` (a path that only grazes the corner of
    costly ground, as through a gap, does not count)."""
    step = 0.5
    steps = max(1, math.ceil(cfg.costly_ahead_m / step))
    pts = np.array([lookahead_point(path, here, step * (i + 1)) for i in range(steps)])
    cost = sample(pmap.grid, pmap.cost, pts[:, 0], pts[:, 1], 1.0)
    return bool(step * np.count_nonzero(cost > cfg.exit_cost) >= cfg.costly_min_m)


def _straight_cost(
    pmap: PlanningMap, here: tuple[float, float], goal: tuple[float, float], k: float
) -> float:
    """Cost-metres of the straight line from here to the goal, 1 + k cost a metre (the
    global planner's price), sampled every half metre."""
    dist = math.hypot(goal[0] - here[0], goal[1] - here[1])
    n = max(1, math.ceil(dist / 0.5))
    s = (np.arange(n) + 0.5) / n
    cost = sample(
        pmap.grid,
        pmap.cost,
        here[0] + s * (goal[0] - here[0]),
        here[1] + s * (goal[1] - here[1]),
        1.0,
    )
    return float(dist * np.mean(1.0 + k * cost))


def _back_off_point(
    trail: tuple[tuple[float, float, float], ...], here: tuple[float, float], back_off_m: float
) -> tuple[float, float]:
    """The most recent trail point at least ``back_off_m`` from here (else the oldest)."""
    for _, n, e in reversed(trail):
        if math.hypot(n - here[0], e - here[1]) >= back_off_m:
            return n, e
    return (trail[0][1], trail[0][2]) if trail else here


def _free_run_m(
    pmap: PlanningMap,
    here: tuple[float, float],
    bearing_rad: npt.NDArray[np.float64],
    reach_m: float,
    margin_m: float = 0.0,
) -> npt.NDArray[np.float64]:
    """How far (metres, up to ``reach_m``) straight rays from here at these bearings
    stay ``margin_m`` out of the inflated zone and on the map."""
    step = 0.5
    s = step * np.arange(1, math.ceil(reach_m / step) + 1)
    pn = here[0] + np.cos(bearing_rad)[:, None] * s
    pe = here[1] + np.sin(bearing_rad)[:, None] * s
    clear, _ = sample_clearance_cost(pmap, pn, pe)
    blocked = clear < pmap.inflation_m + margin_m
    first = np.where(blocked.any(axis=1), blocked.argmax(axis=1), len(s))
    return np.asarray(step * first, dtype=np.float64)


def detour_point(
    pmap: PlanningMap,
    here: tuple[float, float],
    goal: tuple[float, float],
    side: int,
    cfg: RecoveryConfig,
) -> tuple[float, float] | None:
    """A way round the obstacle that blocks the straight line to the goal, no search.

    Rays of ``detour_m`` at ``detour_angles_rad`` from the goal's bearing, to the
    left (``side`` +1, anticlockwise seen from above with north up and east right)
    or right (-1), tried in that order. The first that is free of the inflated zone
    all along and from whose end the straight line toward the goal runs free to the
    goal, or ``detour_m`` farther than it does from here; failing that, the first
    free one (on along the obstacle's edge, as a bug algorithm goes). Its end,
    metres; None when no ray is free. The rays read obstacles only, not cost: the
    ground round a tall building is its GPS shadow, which a way round must cross.
    """
    dist = math.hypot(goal[0] - here[0], goal[1] - here[1])
    bearing = math.atan2(goal[1] - here[1], goal[0] - here[0])
    reach = min(dist, cfg.detour_m)
    angles = bearing - side * np.asarray(cfg.detour_angles_rad)
    free = _free_run_m(pmap, here, angles, reach)
    # Sight with the margin a chained detour asks for (line_blocked's): an end that
    # only grazes past the edge does not count as seeing the goal.
    margin = cfg.detour_margin_m
    seen_here = float(_free_run_m(pmap, here, np.array([bearing]), dist, margin)[0])
    along: tuple[float, float] | None = None
    for angle, run in zip(angles, free, strict=True):
        if run < reach:
            continue
        end = (here[0] + reach * math.cos(angle), here[1] + reach * math.sin(angle))
        to_goal = math.hypot(goal[0] - end[0], goal[1] - end[1])
        toward = math.atan2(goal[1] - end[1], goal[0] - end[0])
        seen = float(_free_run_m(pmap, end, np.array([toward]), to_goal, margin)[0])
        if seen >= to_goal or seen > seen_here + cfg.detour_m:
            return end
        along = along or end  # no view yet: on along the edge, the next detour goes on
    return along


def _detour_side(index: int, cfg: RecoveryConfig) -> int:
    """The side of a recovery's ``index``-th detour (0-based): left (+1) for the first
    ``detours_max``, then right (-1) for as many, and so on."""
    return 1 if (index // cfg.detours_max) % 2 == 0 else -1


def line_blocked(
    pmap: PlanningMap,
    here: tuple[float, float],
    goal: tuple[float, float],
    short_m: float = 0.0,
    margin_m: float = 0.0,
) -> bool:
    """Whether the straight line to the goal, but its last ``short_m`` metres, comes
    within ``margin_m`` of the inflated zone. False when the goal itself lies that
    close to the zone or inside it: every line to it is blocked, and no way round
    reaches it."""
    dist = math.hypot(goal[0] - here[0], goal[1] - here[1]) - short_m
    goal_clear, _ = sample_clearance_cost(pmap, np.array([goal[0]]), np.array([goal[1]]))
    if dist <= 0 or float(goal_clear[0]) < pmap.inflation_m + margin_m:
        return False
    bearing = math.atan2(goal[1] - here[1], goal[0] - here[0])
    return float(_free_run_m(pmap, here, np.array([bearing]), dist, margin_m)[0]) < dist


def _next_detour(
    pmap: PlanningMap,
    here: tuple[float, float],
    goal: tuple[float, float],
    detours: int,
    cfg: PlannerConfig,
    margin_m: float,
) -> tuple[float, float] | None:
    """The next detour of a recovery that has flown ``detours`` of them (metres), if the
    line to the goal is blocked (:func:`line_blocked` with ``margin_m``) and not both
    sides were tried yet; else None."""
    rec = cfg.recovery
    if detours >= 2 * rec.detours_max or not line_blocked(
        pmap, here, goal, cfg.goal_tolerance_m, margin_m
    ):
        return None
    return detour_point(pmap, here, goal, _detour_side(detours, rec), rec)


def _bearing_off(v: DwaState, target: tuple[float, float]) -> float:
    """The target's bearing from the vehicle minus its yaw, radians in (-pi, pi]."""
    bearing = math.atan2(target[1] - v.east_m, target[0] - v.north_m)
    return math.atan2(math.sin(bearing - v.yaw_rad), math.cos(bearing - v.yaw_rad))


def _rotate_toward(
    decision: DwaResult, v: DwaState, target: tuple[float, float], cfg: DwaConfig
) -> DwaResult:
    """Turn in place toward the target at up to the full rate, within one period's
    yaw acceleration (nothing admissible, or a slow recovery's spin), instead of
    hovering facing the same way."""
    err = _bearing_off(v, target)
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
    rec = cfg.recovery
    now = inputs.now_s
    here = (v.north_m, v.east_m)
    goal = inputs.goal_ne_m
    goal_dist = math.hypot(goal[0] - here[0], goal[1] - here[1])
    at_goal = goal_dist < cfg.goal_tolerance_m
    level = state.recovery_level
    uses_global = cfg.kind == "hierarchical" or (level >= 1 and rec.global_path)
    changed = (
        1.0 if state.planned_on is None else map_changed_fraction(state.planned_on, inputs.pmap)
    )
    ctg, planned_on, last_plan, replanned = state.field, state.planned_on, state.last_plan_s, False
    path = state.path
    if uses_global and (ctg is None or should_replan(last_plan, now, changed, cfg.global_search)):
        path, ctg = plan_path(inputs.pmap, here, goal, cfg.global_search)
        planned_on, last_plan, replanned = inputs.pmap, now, True
    elif uses_global and ctg is not None:
        path = path_from(ctg, here)  # a traceback from here: no new search
    if (
        level == 1
        and path is not None
        and path.found
        and _costly_ahead(path, here, inputs.pmap, rec)
    ):
        level = 2  # the path itself crosses costly ground next: commit at once
    active = ctg if uses_global else None
    target = goal
    if active is not None and path is not None and path.found:
        target = lookahead_point(path, here, cfg.global_planner.lookahead_m)
    back_off_to = state.back_off_to
    if level == 3 and back_off_to is not None:
        target = back_off_to
    t0 = clock()
    global_s = t0 - t_global

    local = cfg.local
    if level >= 1 and local.critic_weights.progress == 0:
        # An objective without a progress critic (the paper's) cannot follow the
        # field: the recovery flies the default critics (plain for dwa).
        k = cfg.global_planner.cost_weight
        local = replace(
            local,
            objective="progress",
            weights=objective_weights("progress", local.max_speed_m_s, k),
        )
        local = local.plain if cfg.kind == "dwa" else local
    if level >= 2 or (level == 1 and not uses_global):
        local = local.without_exposure  # commit (without a path: straight to the goal)
    samples = state.samples or local.samples
    if level == 3:
        # Back off: distance to the trail point is the progress, no field, no arrival.
        decision = plan(v, inputs.pmap, target, local, samples=samples, goal_ne_m=target)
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
        )
    spinning = False
    if decision.reason is not None:
        decision = _rotate_toward(decision, v, target, local)
    elif (
        level in (1, 2)
        and path is not None
        and path.found
        and max(v.speed_m_s, decision.speed_m_s) < rec.spin_below_m_s
    ):
        # Recovering slowly: the rollouts of a slow vehicle are too short to see past a
        # ridge of the field (an exit from costly ground that lies to the side). Turn
        # toward where the path leaves first, then fly (Nav2's spin).
        near = lookahead_point(path, here, rec.spin_lookahead_m)
        if abs(_bearing_off(v, near)) > rec.spin_above_rad:
            decision = _rotate_toward(decision, v, near, local)
            spinning = True
    elif (
        level == 3
        and max(v.speed_m_s, decision.speed_m_s) < rec.spin_below_m_s
        and abs(_bearing_off(v, target)) > rec.spin_above_rad
    ):
        # Backing off or going round slowly, pressed against what stopped
        # it: the rollouts that move close in on it, and the turn the critics choose
        # slows as it nears the heading (the heading critic scores a rollout's end, so
        # a constant turn rate of what is left over the horizon wins), never reaching
        # the heading that would leave the edge. Turn at the full rate first.
        decision = _rotate_toward(decision, v, target, local)
    elapsed = clock() - t0
    adapted = False
    if cfg.adapt_budget:
        samples, adapted = adapt_samples(
            samples, elapsed, cfg.deadline_s, max_samples=max(local.samples, 50)
        )

    # Progress bookkeeping and the stuck detector.
    measure = "field" if active is not None else "distance"
    togo = float(active.at(here[0], here[1])) if active is not None else goal_dist
    best, best_s = state.best_togo, state.best_togo_s
    if measure != state.measure or replanned:
        best = togo  # a new measure: its values are not comparable; the clock runs on
    elif togo < best - rec.progress_m:
        best, best_s = togo, now
    if spinning and now - state.level_since_s < rec.stuck_after_s:
        # Turning toward the path is the recovery at work, not a stall, for as long
        # as a turn takes: a spin that never lines up (the path's next point flips
        # about the spin threshold) must not hide a stall for good.
        best_s = now
    stuck = now - best_s > rec.stuck_after_s
    # Dawdling: the semantic kinds' exposure critic makes waiting free (module docstring).
    slow_since = None
    dawdles = (
        level == 0
        and cfg.kind != "dwa"
        and decision.speed_m_s < rec.slow_below * local.max_speed_m_s
        # Speeding up is a command that uses at least half of a period's acceleration:
        # a hover's commands jitter by less than that about the speed it holds.
        and decision.speed_m_s < v.speed_m_s + 0.5 * local.max_accel_m_s2 * local.dt_s
        and goal_dist > 2.0 * cfg.goal_tolerance_m
    )
    if dawdles:
        slow_since = now if state.slow_since_s is None else state.slow_since_s
    slow = slow_since is not None and now - slow_since >= rec.slow_after_s
    trail = state.trail
    if not trail or now - trail[-1][0] >= TRAIL_PERIOD_S:
        trail = (*(p for p in trail if now - p[0] <= TRAIL_KEEP_S), (now, here[0], here[1]))
    entry = state.recovery_entry_togo
    next_level, recoveries, back_offs = level, state.recoveries, state.back_offs
    in_recovery = state.recovery_back_offs if level >= 1 else 0
    detours = state.detours if level >= 1 else 0
    detouring = state.detouring and level == 3
    back_off_since = state.back_off_since_s
    if level >= 1 and entry is None:
        entry = togo
    if level == 0 and (stuck or slow):
        next_level = 2 if cfg.kind == "hierarchical" else 1
        recoveries += 1
        best_s, entry, slow_since = now, None, None
    elif level in (1, 2) and stuck:
        if level == 1:
            next_level = 2
        else:  # still stuck with the crossing committed: back off along the trail
            next_level, back_offs = 3, back_offs + 1
            back_off_to, detouring = None, False
            if active is None and in_recovery >= 1:
                # Without a path, stuck again after a back-off with an obstacle across
                # the line (a local minimum behind a building): go round it.
                back_off_to = _next_detour(inputs.pmap, here, goal, detours, cfg, 0.0)
                detouring = back_off_to is not None
                detours += detouring
            in_recovery += 1
            if back_off_to is None:
                back_off_to = _back_off_point(trail, here, rec.back_off_m)
            back_off_since = now
        best_s, entry = now, None
    elif level == 3:
        assert back_off_to is not None
        arrived = math.hypot(back_off_to[0] - here[0], back_off_to[1] - here[1]) < 1.5
        # A slow vehicle turns toward its point first (a half turn at most), and a
        # detour then flies detour_m.
        allowed_s = (
            rec.stuck_after_s
            + math.pi / local.max_yawrate_rad_s
            + (rec.detour_m / local.max_speed_m_s if detouring else 0.0)
        )
        if arrived or back_off_since is None or now - back_off_since > allowed_s:
            was_detour = detouring
            next_level, back_off_to, back_off_since, detouring = 2, None, None, False
            best_s, entry = now, None
            if was_detour:
                # Going round took the vehicle farther from the goal on purpose: the
                # distance it reached before is no bar to clear (as after a replan).
                best = togo
            if arrived and was_detour and active is None:
                # A detour ended with the goal still out of sight: the next one from
                # here, the same side, as a bug algorithm follows an edge, rather
                # than level 2, whose distance to the goal leads back into the minimum.
                margin = rec.detour_margin_m
                back_off_to = _next_detour(inputs.pmap, here, goal, detours, cfg, margin)
                if back_off_to is not None:
                    next_level, back_off_since, detouring = 3, now, True
                    detours, back_offs, in_recovery = detours + 1, back_offs + 1, in_recovery + 1
    elif level >= 1 and entry is not None and entry - togo >= rec.exit_progress_m:
        ground = float(sample(inputs.pmap.grid, inputs.pmap.cost, here[0], here[1], 1.0))
        crossing = path is not None and path.found and _costly_ahead(path, here, inputs.pmap, rec)
        if (
            ground < rec.exit_cost
            and not crossing
            and (
                cfg.kind == "hierarchical"
                or active is None
                or _straight_cost(inputs.pmap, here, goal, cfg.global_search.cost_weight)
                <= (1.0 + rec.exit_slack) * togo
            )
        ):
            next_level, entry = 0, None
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
        slow_since_s=slow_since,
        trail=trail,
        back_off_to=back_off_to,
        back_off_since_s=back_off_since,
        back_offs=back_offs,
        recovery_back_offs=in_recovery if next_level >= 1 else 0,
        detours=detours if next_level >= 1 else 0,
        detouring=detouring and next_level == 3,
        level_since_s=now if next_level != state.recovery_level else state.level_since_s,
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
        RECOVERIES[level],
        level == 3,
    )
