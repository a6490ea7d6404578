"""Never stall: the planner's stuck detector and recovery levels, back-offs, detours, spins.

The cycle (:func:`companion.planning.planner.step`) tracks a to-go measure
(cost-to-go along the field when one is in use, else distance to the goal); a
recovery starts when it has not improved by ``progress_m`` for ``stuck_after_s``
or, for the semantic kinds, as soon as the local planner has dawdled (chosen to
fly below ``slow_below`` of the cruise speed without speeding up, i.e. without a
command that uses half a period's acceleration or more: a hover's commands
jitter by less about the speed it holds) for ``slow_after_s``: the exposure
critic makes waiting at the edge of costly ground free, so the local planner
alone cannot tell a band with a gap from one without, and it gets a short look
only. Levels (:data:`LEVELS` names them):

  1. follow the global path (kinds that fly without one plan it now, on the
     current map; for ``dwa`` with k = 0, distance and obstacles only), all
     critics as before;
  2. the same with the exposure critic off: a commitment to the crossing the
     path makes. The field still prices every metre of costly ground, so the
     path stays the cheapest way on; what goes is the per-second price, which
     at the edge of ground that cannot be avoided makes every slow entry look
     worse than waiting. Level 1 becomes level 2 at once when the path's next
     ``costly_ahead_m`` metres lie mostly on ground costlier than ``exit_cost``
     (:func:`commit_level`: the crossing is what the path wants);
  3. if still stuck at level 2: back off, exposure off, toward the point of the
     recent trajectory ``back_off_m`` behind, then level 2 again. Without a
     global path (``RecoveryConfig.global_path`` False), the second and later
     back-offs of one recovery, when an obstacle lies across the straight line
     to the goal, are detours instead
     (:func:`companion.planning.recovery_geometry.detour_point`: round it, as a
     bug algorithm follows an edge), since backing off along the trail only
     leads back into the same local minimum of the distance to the goal.

With ``global_path`` False ("semantic-dwa alone": no global search at any
point), levels 1 and 2 fly straight to the goal with the exposure critic off,
progress as distance. ``hierarchical`` goes from level 0 straight to level 2 (it
already follows the path). An objective without a progress critic (``paper``)
recovers with the default critics, which can follow the field
(:func:`local_config`).

A replan prices the place where the best to-go value was reached again on the
new field (the old field's values are not comparable) but keeps the time it was
reached, so that a map that keeps changing cannot hide a stall, and progress
along a field replanned on every keyframe still counts. The end of a detour
resets the best value to the current one (going round takes the vehicle farther
from the goal on purpose). A new target resets the whole recovery (:func:`retarget`).

Spins (:func:`companion.planning.spin.turn_in_place`): a slow recovering vehicle (below
``spin_below_m_s``) first turns in place toward where the path leaves: its
rollouts are too short to see past a ridge of the field, and one that dawdled
faces the way it came. A spin holds the stall clock for the first
``stuck_after_s`` of a level only. A back-off or detour as slow likewise turns
toward its point at the full rate first (its time limit allows for a half turn):
pressed against what stopped it, the critics' turn slows as the heading nears. A
cycle in which no rollout is admissible rotates in place toward the target (a
rotation cannot collide) instead of hovering.

A recovery ends (:func:`_try_exit`) once the vehicle has made
``exit_progress_m`` along the measure *and* stands on ground cheaper than
``exit_cost``, with no crossing of costly ground next on the path *and*, for
kinds that fly without a field, the straight line to the goal costs at most
``exit_slack`` more than the field says.

:func:`advance` is the per-cycle step of the state machine:
``(RecoveryState, Cycle, config) -> RecoveryState``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Protocol

from companion.mapping.planning_map import PlanningMap, sample
from companion.planning.critic_weights import objective_weights
from companion.planning.dwa_types import DwaConfig, DwaState
from companion.planning.global_planner import CostToGo, GlobalConfig, GlobalPath
from companion.planning.recovery_config import RecoveryConfig
from companion.planning.recovery_geometry import (
    Point,
    Trail,
    back_off_point,
    costly_ahead,
    next_detour,
    straight_cost,
)

LEVELS = ("", "follow-path", "commit", "back-off")
"""The recovery levels' names, by level (0: no recovery)."""
TRAIL_PERIOD_S = 0.5
"""The trail keeps one position this often, seconds ..."""
TRAIL_KEEP_S = 30.0
"""... for this long, seconds."""


@dataclass(frozen=True)
class BackOff:
    """Level 3's point (north, east metres), when it began (s), and whether it is a
    detour (else a back-off along the trail)."""

    to_ne_m: Point
    since_s: float
    detour: bool = False


@dataclass(frozen=True)
class RecoveryState:
    """The recovery's state between cycles.

    ``level`` 0 (none), 1, 2 or 3 (module docstring), since ``level_since_s`` (s);
    ``entry_togo`` the to-go measure when the recovery started (None: not yet
    read, or no recovery). The stall clock: ``best_togo`` the best to-go value
    so far, reached at ``best_togo_s`` (s) at ``best_ne_m`` (metres; None before the
    first cycle), of the measure ``measure`` ("field" or "distance"; "" before the
    first cycle). ``slow_since_s`` since when the local
    planner has dawdled (None: it does not). ``trail`` recent positions, one
    every :data:`TRAIL_PERIOD_S`. ``back_off`` level 3's point (set exactly at
    level 3). Counts: ``recoveries`` started, ``back_offs`` flown (detours
    included), and of the current recovery ``recovery_back_offs`` flown and
    ``detours`` among them.
    """

    level: int = 0
    level_since_s: float = 0.0
    entry_togo: float | None = None
    best_togo: float = math.inf
    best_togo_s: float = 0.0
    best_ne_m: Point | None = None
    measure: str = ""
    slow_since_s: float | None = None
    trail: Trail = ()
    back_off: BackOff | None = None
    recoveries: int = 0
    back_offs: int = 0
    recovery_back_offs: int = 0
    detours: int = 0


class Settings(Protocol):
    """What the recovery reads of the planner's configuration
    (:class:`companion.planning.planner.PlannerConfig` is one)."""

    @property
    def kind(self) -> str: ...
    @property
    def goal_tolerance_m(self) -> float: ...
    @property
    def recovery(self) -> RecoveryConfig: ...
    @property
    def global_planner(self) -> GlobalConfig: ...
    @property
    def global_search(self) -> GlobalConfig: ...
    @property
    def local(self) -> DwaConfig: ...


@dataclass(frozen=True)
class Cycle:
    """What one planning cycle saw and flew, as the recovery's bookkeeping reads it.

    ``level`` the level flown (after :func:`commit_level`); ``path`` this cycle's
    global path (None: none in use); ``field`` the field progress is measured along
    (None: distance to the goal); ``togo`` the to-go value now (cost-metres or metres);
    ``replanned`` whether this cycle searched anew; ``spinning`` whether it turned
    in place toward the path; ``vehicle`` the vehicle, ``command_m_s`` the speed
    commanded; ``local`` the local planner's configuration flown.
    """

    now_s: float
    here_ne_m: Point
    goal_ne_m: Point
    pmap: PlanningMap
    level: int
    path: GlobalPath | None
    field: CostToGo | None
    togo: float
    replanned: bool
    spinning: bool
    vehicle: DwaState
    command_m_s: float
    local: DwaConfig


def retarget(state: RecoveryState, now_s: float) -> RecoveryState:
    """A new target: no recovery, and a stall clock started afresh (the to-go values
    toward the old target say nothing of the new one). The trail and the counts stay."""
    return replace(
        state,
        level=0,
        level_since_s=now_s,
        entry_togo=None,
        best_togo=math.inf,
        best_togo_s=now_s,
        best_ne_m=None,
        measure="",
        slow_since_s=None,
        back_off=None,
        recovery_back_offs=0,
        detours=0,
    )


def commit_level(
    level: int, path: GlobalPath | None, here: Point, pmap: PlanningMap, rec: RecoveryConfig
) -> int:
    """Level 2 for level 1 when the path's next metres cross costly ground (the crossing
    is what the path wants: no point in looking again); else ``level``."""
    if level == 1 and path is not None and path.found and _crossing_ahead(path, here, pmap, rec):
        return 2
    return level


def back_off_target(state: RecoveryState, level: int) -> Point | None:
    """Level 3's point, metres (None at the other levels)."""
    return state.back_off.to_ne_m if level == 3 and state.back_off is not None else None


def local_config(cfg: Settings, level: int, follows_path: bool) -> DwaConfig:
    """The local planner's configuration at this level: the kind's own at level 0; an
    objective without a progress critic swapped for the default critics (they can
    follow the field); the exposure critic off from level 2 on, and at level 1 when
    no path is followed (the local recovery commits straight to the goal)."""
    local = cfg.local
    if level >= 1 and local.critic_weights.progress == 0:
        k = cfg.global_planner.cost_weight
        local = replace(
            local,
            objective="progress",
            weights=objective_weights("progress", local.max_speed_m_s, k),
        )
        local = local.plain if cfg.kind == "dwa" else local
    if level >= 2 or (level == 1 and not follows_path):
        local = local.without_exposure
    return local


def advance(state: RecoveryState, c: Cycle, cfg: Settings) -> RecoveryState:
    """One cycle of the state machine: the stall clock, the dawdle watch and the trail,
    then the level's transition (start, escalate, end of a back-off, or exit)."""
    rec = cfg.recovery
    s = _watch(state, c, cfg)
    stuck = c.now_s - s.best_togo_s > rec.stuck_after_s
    slow = s.slow_since_s is not None and c.now_s - s.slow_since_s >= rec.slow_after_s
    if c.level == 0 and (stuck or slow):
        s = _start(s, c, cfg)
    elif c.level in (1, 2) and stuck:
        s = _escalate(s, c, cfg)
    elif c.level == 3:
        s = _end_back_off(s, c, cfg)
    elif c.level >= 1 and s.entry_togo is not None and s.entry_togo - c.togo >= rec.exit_progress_m:
        s = _try_exit(s, c, cfg)
    recovering = s.level >= 1
    return replace(
        s,
        recovery_back_offs=s.recovery_back_offs if recovering else 0,
        detours=s.detours if recovering else 0,
        back_off=s.back_off if s.level == 3 else None,
        level_since_s=c.now_s if s.level != state.level else state.level_since_s,
    )


def _watch(state: RecoveryState, c: Cycle, cfg: Settings) -> RecoveryState:
    """The bookkeeping every cycle makes, whatever the level: best to-go and its time,
    since when the local planner dawdles, the trail, and the recovery's entry value."""
    rec = cfg.recovery
    now = c.now_s
    measure = "field" if c.field is not None else "distance"
    best, best_s, best_at = state.best_togo, state.best_togo_s, state.best_ne_m
    if measure != state.measure or best_at is None:
        best, best_at = c.togo, c.here_ne_m  # not comparable; the clock runs on
    else:
        if c.replanned and c.field is not None:
            # A new field's values are not comparable with the old one's: the best
            # place is priced again on it, so that progress along a field replanned
            # every cycle still counts, and a vehicle that stands still still stalls.
            best = float(c.field.at(best_at[0], best_at[1]))
        if c.togo < best - rec.progress_m:
            best, best_s, best_at = c.togo, now, c.here_ne_m
    if c.spinning and now - state.level_since_s < rec.stuck_after_s:
        # Turning toward the path is the recovery at work, not a stall, for as long
        # as a turn takes: a spin that never lines up (the path's next point flips
        # about the spin threshold) must not hide a stall for good.
        best_s = now
    slow_since = None
    if _dawdles(c, cfg):
        slow_since = now if state.slow_since_s is None else state.slow_since_s
    trail = state.trail
    if not trail or now - trail[-1][0] >= TRAIL_PERIOD_S:
        here = c.here_ne_m
        trail = (*(p for p in trail if now - p[0] <= TRAIL_KEEP_S), (now, here[0], here[1]))
    recovering = c.level >= 1
    entry = state.entry_togo
    if recovering and entry is None:
        entry = c.togo
    return replace(
        state,
        level=c.level,
        best_togo=best,
        best_togo_s=best_s,
        best_ne_m=best_at,
        measure=measure,
        slow_since_s=slow_since,
        trail=trail,
        entry_togo=entry,
        recovery_back_offs=state.recovery_back_offs if recovering else 0,
        detours=state.detours if recovering else 0,
        back_off=state.back_off if c.level == 3 else None,
    )


def _dawdles(c: Cycle, cfg: Settings) -> bool:
    """Whether a semantic kind, not recovering and away from the goal, chose to fly
    slowly without speeding up (the exposure critic makes waiting free)."""
    local = c.local
    goal_m = math.hypot(c.goal_ne_m[0] - c.here_ne_m[0], c.goal_ne_m[1] - c.here_ne_m[1])
    return (
        c.level == 0
        and cfg.kind != "dwa"
        and c.command_m_s < cfg.recovery.slow_below * local.max_speed_m_s
        # Speeding up is a command that uses at least half of a period's acceleration:
        # a hover's commands jitter by less than that about the speed it holds.
        and c.command_m_s < c.vehicle.speed_m_s + 0.5 * local.max_accel_m_s2 * local.dt_s
        and goal_m > 2.0 * cfg.goal_tolerance_m
    )


def _start(s: RecoveryState, c: Cycle, cfg: Settings) -> RecoveryState:
    """Stuck or dawdling at level 0: a recovery starts (hierarchical at level 2: it
    follows the path already)."""
    return replace(
        s,
        level=2 if cfg.kind == "hierarchical" else 1,
        recoveries=s.recoveries + 1,
        best_togo_s=c.now_s,
        entry_togo=None,
        slow_since_s=None,
    )


def _escalate(s: RecoveryState, c: Cycle, cfg: Settings) -> RecoveryState:
    """Stuck at level 1: commit (level 2). Stuck with the crossing committed: back off
    along the trail (level 3), or, without a path, after a first back-off of this
    recovery and with an obstacle across the line, go round it (a detour)."""
    s = replace(s, best_togo_s=c.now_s, entry_togo=None)
    if c.level == 1:
        return replace(s, level=2)
    rec, here, detours = cfg.recovery, c.here_ne_m, s.detours
    point = None
    if c.field is None and s.recovery_back_offs >= 1:
        # A local minimum behind a building: the trail leads back into it.
        tol = cfg.goal_tolerance_m
        point = next_detour(c.pmap, here, c.goal_ne_m, detours, rec, tol, 0.0)
        detours += point is not None
    if point is not None:
        back_off = BackOff(point, c.now_s, True)
    else:
        back_off = BackOff(back_off_point(s.trail, here, rec.back_off_m), c.now_s)
    return replace(
        s,
        level=3,
        back_off=back_off,
        back_offs=s.back_offs + 1,
        recovery_back_offs=s.recovery_back_offs + 1,
        detours=detours,
    )


def _end_back_off(s: RecoveryState, c: Cycle, cfg: Settings) -> RecoveryState:
    """Level 3 ends on arrival at its point or after its time (the stall time, a half
    turn for a slow vehicle that turns toward its point first, and a detour's flight):
    level 2 again, or, when a detour arrived with the goal still out of sight, the
    next detour from there, the same side."""
    rec = cfg.recovery
    back_off = s.back_off
    assert back_off is not None, "level 3 without its point"
    here = c.here_ne_m
    to = back_off.to_ne_m
    arrived = math.hypot(to[0] - here[0], to[1] - here[1]) < 1.5
    allowed_s = (
        rec.stuck_after_s
        + math.pi / c.local.max_yawrate_rad_s
        + (rec.detour_m / c.local.max_speed_m_s if back_off.detour else 0.0)
    )
    if not arrived and c.now_s - back_off.since_s <= allowed_s:
        return s
    s = replace(s, level=2, back_off=None, best_togo_s=c.now_s, entry_togo=None)
    if back_off.detour:
        # Going round took the vehicle farther from the goal on purpose: the distance
        # it reached before is no bar to clear (as after a replan).
        s = replace(s, best_togo=c.togo, best_ne_m=here)
    if arrived and back_off.detour and c.field is None:
        # Rather than level 2, whose distance to the goal leads back into the minimum,
        # on along the edge, as a bug algorithm follows it.
        tol, margin = cfg.goal_tolerance_m, rec.detour_margin_m
        point = next_detour(c.pmap, here, c.goal_ne_m, s.detours, rec, tol, margin)
        if point is not None:
            s = replace(
                s,
                level=3,
                back_off=BackOff(point, c.now_s, True),
                detours=s.detours + 1,
                back_offs=s.back_offs + 1,
                recovery_back_offs=s.recovery_back_offs + 1,
            )
    return s


def _try_exit(s: RecoveryState, c: Cycle, cfg: Settings) -> RecoveryState:
    """Past the crossing: the recovery ends on cheap ground with no costly crossing next
    on the path and, for the kinds that fly without a field, a straight line to the
    goal no dearer than the field says (else the distance would turn the vehicle back
    toward what the path went round)."""
    rec = cfg.recovery
    here, pmap = c.here_ne_m, c.pmap
    ground = float(sample(pmap.grid, pmap.cost, here[0], here[1], 1.0))
    crossing = c.path is not None and c.path.found and _crossing_ahead(c.path, here, pmap, rec)
    straight_ok = (
        cfg.kind == "hierarchical"
        or c.field is None
        or straight_cost(pmap, here, c.goal_ne_m, cfg.global_search.cost_weight)
        <= (1.0 + rec.exit_slack) * c.togo
    )
    if ground < rec.exit_cost and not crossing and straight_ok:
        return replace(s, level=0, entry_togo=None)
    return s


def _crossing_ahead(path: GlobalPath, here: Point, pmap: PlanningMap, rec: RecoveryConfig) -> bool:
    """Whether the path's next ``costly_ahead_m`` cross costly ground (see
    :func:`~companion.planning.recovery_geometry.costly_ahead`)."""
    return costly_ahead(path, here, pmap, rec.costly_ahead_m, rec.costly_min_m, rec.exit_cost)
