"""The recovery's settings: when a flight counts as stuck, how it backs off and goes
round, and when a recovery ends (:mod:`companion.planning.recovery` flies them)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.errors import ConfigError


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
            goal, is a detour instead (``recovery_geometry.detour_point``): toward the
            end of a straight ray this long (metres), free of the inflated zone, at one
            of these angles from the goal's bearing (radians). A detour that arrives
            with the line still blocked is followed by the next, computed afresh from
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
