"""What one fault run leaves behind, and the figures read from it.

An :class:`Observation` holds the vehicle's side (the mock's truth log, or the real
autopilot's LOCAL_POSITION_NED and HEARTBEAT through the tap, as :class:`TruthRow`
in one shape), the setpoints as they reached the vehicle, and the companion's side
(exit codes, its result line, its log). Times of the vehicle's rows are the
vehicle's seconds (mock) or local monotonic seconds (ArduCopter); ``fault_s`` is on
the same clock. Speeds in m/s, distances in metres.
"""

from __future__ import annotations

import csv
import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

# Horizontal speed under which the vehicle counts as stopped.
STOPPED_M_S = 0.3


@dataclass(frozen=True)
class TruthRow:
    """The vehicle at one instant: time s, position NED m, velocity m/s, mode, armed."""

    time_s: float
    north_m: float
    east_m: float
    down_m: float
    vn_m_s: float
    ve_m_s: float
    mode: str
    armed: bool

    @property
    def speed_m_s(self) -> float:
        return math.hypot(self.vn_m_s, self.ve_m_s)

    @property
    def altitude_m(self) -> float:
        return -self.down_m


def read_truth(path: Path) -> list[TruthRow]:
    """The mock's truth log so far (it flushes every row); [] before it exists."""
    if not path.exists():
        return []
    with path.open(newline="") as f:
        return [
            TruthRow(
                float(r["time_s"]),
                float(r["true_north_m"]),
                float(r["true_east_m"]),
                float(r["true_down_m"]),
                float(r["true_vn_m_s"]),
                float(r["true_ve_m_s"]),
                r["mode"],
                r["armed"] == "1",
            )
            for r in csv.DictReader(f)
            if r.get("armed") is not None  # a row cut short mid-write
        ]


@dataclass(frozen=True)
class Observation:
    """One run of one scenario. ``exit_codes``: each companion process in start order
    (negative: the signal that ended it; None: still running at the end, then
    stopped); ``fault_s``: when the fault was injected (vehicle clock, see the module);
    ``setpoint_times_s``: local monotonic arrival of each setpoint at the vehicle;
    ``fault_mono_s``: the injection on that clock; ``goal_ne_m``: the mission's goal."""

    rows: tuple[TruthRow, ...]
    exit_codes: tuple[int | None, ...]
    result_lines: tuple[str, ...]
    logs: tuple[str, ...]
    goal_ne_m: tuple[float, float]
    fault_s: float | None = None
    fault_mono_s: float | None = None
    setpoint_times_s: tuple[float, ...] = ()
    setpoint_speeds_m_s: tuple[float, ...] = ()
    notes: dict[str, str] = field(default_factory=dict)

    # ---- the vehicle -------------------------------------------------------------

    def after_fault(self) -> list[TruthRow]:
        t = self.fault_s if self.fault_s is not None else -math.inf
        return [r for r in self.rows if r.time_s >= t]

    def modes(self, rows: Sequence[TruthRow] | None = None) -> list[str]:
        """The modes in order, repeats collapsed."""
        seq = self.rows if rows is None else rows
        return [m for m, _ in itertools.groupby(r.mode for r in seq)]

    def modes_after(self) -> list[str]:
        return self.modes(self.after_fault())

    def mode_change_s(self) -> float | None:
        """Seconds from the fault to the first row in another mode than at the fault."""
        after = self.after_fault()
        if not after or self.fault_s is None:
            return None
        first = after[0].mode
        hit = next((r for r in after if r.mode != first), None)
        return None if hit is None else hit.time_s - self.fault_s

    def stopped_s(self) -> float | None:
        """Seconds from the fault until the vehicle is under STOPPED_M_S for good (or
        for 2 s at least, whichever comes first); None: never."""
        after = self.after_fault()
        if self.fault_s is None:
            return None
        for i, r in enumerate(after):
            if r.speed_m_s >= STOPPED_M_S:
                continue
            rest = [x for x in after[i:] if x.time_s <= r.time_s + 2.0]
            if all(x.speed_m_s < STOPPED_M_S for x in rest):
                return r.time_s - self.fault_s
        return None

    def flown_after_m(self) -> float:
        """Horizontal path length after the fault."""
        pts = [(r.north_m, r.east_m) for r in self.after_fault()]
        return sum(math.dist(a, b) for a, b in itertools.pairwise(pts))

    def end(self) -> TruthRow | None:
        return self.rows[-1] if self.rows else None

    def reached_goal(self, tolerance_m: float = 4.0) -> bool:
        """Came within ``tolerance_m`` of the goal at some point, armed."""
        n, e = self.goal_ne_m
        return any(
            r.armed and math.hypot(r.north_m - n, r.east_m - e) <= tolerance_m for r in self.rows
        )

    def landed_disarmed(self) -> bool:
        end = self.end()
        return end is not None and not end.armed and end.altitude_m < 0.5

    def ever_armed(self) -> bool:
        return any(r.armed for r in self.rows)

    def max_altitude_m(self) -> float:
        return max((r.altitude_m for r in self.rows), default=0.0)

    # ---- the setpoints at the vehicle --------------------------------------------

    def largest_setpoint_gap_s(self) -> float:
        return max((b - a for a, b in itertools.pairwise(self.setpoint_times_s)), default=math.inf)

    def first_zero_setpoint_s(self) -> float | None:
        """Seconds from the fault to the first zero horizontal setpoint at the vehicle."""
        if self.fault_mono_s is None:
            return None
        return next(
            (
                t - self.fault_mono_s
                for t, v in zip(self.setpoint_times_s, self.setpoint_speeds_m_s, strict=True)
                if t >= self.fault_mono_s and v < 1e-3
            ),
            None,
        )

    def moving_setpoints_after(self, delay_s: float = 0.0) -> int:
        """Setpoints over 0.1 m/s that reached the vehicle ``delay_s`` after the fault."""
        if self.fault_mono_s is None:
            return 0
        start = self.fault_mono_s + delay_s
        return sum(
            1
            for t, v in zip(self.setpoint_times_s, self.setpoint_speeds_m_s, strict=True)
            if t >= start and v > 0.1
        )

    # ---- the companion -----------------------------------------------------------

    def exit_code(self, index: int = 0) -> int | None:
        return self.exit_codes[index] if index < len(self.exit_codes) else None

    def outcome(self, index: int = 0) -> str:
        """``done`` / ``aborted`` / ... from the result line, '' without one."""
        line = self.result_lines[index] if index < len(self.result_lines) else ""
        for word in line.split():
            if word.startswith("mission="):
                return word.removeprefix("mission=")
        return ""

    def log_has(self, text: str, index: int = 0) -> bool:
        return index < len(self.logs) and text in self.logs[index]

    def crashed(self) -> bool:
        """A traceback, a FATAL or an exit by a signal the run did not send."""
        sent = {int(v) for v in self.notes.get("signals_sent", "").split(",") if v}
        return any("Traceback" in log or "FATAL" in log for log in self.logs) or any(
            c is not None and c < 0 and -c not in sent for c in self.exit_codes
        )


def fmt_s(value: float | None) -> str:
    return "never" if value is None else f"{value:.1f} s"


def summary(obs: Observation) -> str:
    """The figures every row shows, in one line."""
    end = obs.end()
    parts = [
        "exit " + "/".join("-" if c is None else str(c) for c in obs.exit_codes),
        "outcome "
        + ("/".join(o for o in (obs.outcome(i) for i in range(len(obs.result_lines))) if o) or "-"),
        "goal reached" if obs.reached_goal() else "goal not reached",
    ]
    if obs.fault_s is not None:
        parts += [
            f"modes after fault {'>'.join(obs.modes_after())}",
            f"stopped {fmt_s(obs.stopped_s())} after",
            f"flown {obs.flown_after_m():.1f} m after",
        ]
    if end is not None:
        parts.append(
            f"end {'armed' if end.armed else 'disarmed'} {end.mode} at "
            f"({end.north_m:.0f}, {end.east_m:.0f}) {end.altitude_m:.1f} m up"
        )
    return "; ".join(parts)


__all__ = ["STOPPED_M_S", "Observation", "TruthRow", "fmt_s", "read_truth", "summary"]
