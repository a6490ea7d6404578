"""The mission runner's vocabulary: its phases, the failsafe requests it ranks, and
what it needs of the flight it runs (:class:`MissionHost`, which the Application
gives; the runner never sees the Application itself)."""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Any, Protocol

from companion.runtime.autopilot import Autopilot
from companion.runtime.timebase import ClockOffset, PoseBuffer


class Phase(enum.StrEnum):
    PREFLIGHT = "preflight"
    ARM = "arm"
    TAKEOFF = "takeoff"
    OFFBOARD = "offboard"
    TRANSIT = "transit"
    FAILSAFE = "failsafe"
    LINK_LOST = "link_lost"
    END_ACTION = "end_action"
    DONE = "done"
    ABORTED = "aborted"

    @property
    def flying(self) -> bool:
        """Phases in which the vehicle may be in the air under the companion's command."""
        return self in (
            Phase.TAKEOFF,
            Phase.OFFBOARD,
            Phase.TRANSIT,
            Phase.FAILSAFE,
            Phase.LINK_LOST,
            Phase.END_ACTION,
        )


@dataclass(frozen=True)
class Interrupt:
    """A failsafe request. ``action``: rtl | end | link_lost | hold | abort | release
    (the autopilot or a pilot took the vehicle out of offboard: command nothing more).

    ``end_action``: for ``end``, the action to carry out instead of the mission's
    (the MQTT ``land`` command), None: the mission's own; for ``rtl``, ``land``
    instead of the return (the low-battery action), None: return to launch.
    """

    action: str
    kind: str
    reason: str
    end_action: str | None = None

    @property
    def rank(self) -> int:
        """Which request wins when several come: returning home on a low battery beats
        everything; leaving the fence or losing the camera beats a plain hold."""
        return _RANKS[self.action]


# A release ranks above all: once the autopilot (its own failsafe) or a pilot has
# taken the vehicle out of offboard, the companion must not command it back.
_RANKS = {"abort": 0, "hold": 1, "link_lost": 2, "end": 3, "rtl": 4, "release": 5}


class MissionHost(Protocol):
    """What the mission runner needs of the flight it runs (the Application gives it):
    the estimated pose and the clock, the link and battery state, the autopilot's
    actions and queries, whether the camera has come through perception, and where
    events and transitions go."""

    @property
    def poses(self) -> PoseBuffer: ...

    @property
    def clock(self) -> ClockOffset: ...

    @property
    def connected(self) -> bool:
        """MAVSDK's connection state."""
        ...

    @property
    def battery_pct(self) -> float | None:
        """Remaining charge in percent; None when the autopilot reports none."""
        ...

    @property
    def autopilot(self) -> Autopilot: ...

    @property
    def frames_seen(self) -> int:
        """Camera frames through perception so far."""
        ...

    def event(self, kind: str, severity: str, message: str) -> None:
        """A failsafe, warning or notice (``/events``)."""
        ...

    def record(self, channel: str, payload: dict[str, Any]) -> None:
        """One flight-log message (``/mission`` transitions)."""
        ...

    def vehicle_now_s(self) -> float:
        """Vehicle seconds now."""
        ...


__all__ = ["Interrupt", "MissionHost", "Phase"]
