"""Mission files: what an operator uploads, validated on construction.

A mission is a YAML document::

    name: north-field
    altitude_m: 20.0
    cruise_m_s: 3.0
    planner: semantic-dwa        # dwa | semantic-dwa | hierarchical
    cost_profile: default
    goal: {north_m: 120.0, east_m: 40.0}
    waypoints:                   # optional, flown in order before the goal
      - {north_m: 60.0, east_m: 0.0}
    geofence:                    # optional
      polygon: [[-10, -10], [-10, 150], [150, 150], [150, -10]]
      max_altitude_m: 60.0
    no_fly:                      # optional list of polygons
      - [[40, 10], [40, 30], [60, 30], [60, 10]]
    goal_tolerance_m: 2.0
    end_action: land             # land | rtl | hold, once the goal is reached

Positions are metres north and east of the vehicle's home (the EKF origin),
the frame the companion flies in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

PLANNERS = ("dwa", "semantic-dwa", "hierarchical")
END_ACTIONS = ("land", "rtl", "hold")


class MissionError(ValueError):
    """A mission file that cannot be flown. ``field`` names where, ``reason`` why."""

    def __init__(self, field: str, reason: str) -> None:
        super().__init__(f"{field}: {reason}")
        self.field = field
        self.reason = reason


def _number(
    value: Any, where: str, *, minimum: float | None = None, maximum: float | None = None
) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise MissionError(where, f"expected a number, got {value!r}")
    number = float(value)
    if not math.isfinite(number):
        raise MissionError(where, "must be finite")
    if minimum is not None and number < minimum:
        raise MissionError(where, f"must be >= {minimum}, got {number}")
    if maximum is not None and number > maximum:
        raise MissionError(where, f"must be <= {maximum}, got {number}")
    return number


@dataclass(frozen=True)
class PointNE:
    """A point in metres north and east of home."""

    north_m: float
    east_m: float

    @classmethod
    def parse(cls, data: Any, where: str) -> PointNE:
        if isinstance(data, dict):
            unknown = set(data) - {"north_m", "east_m"}
            if unknown:
                raise MissionError(where, f"unknown keys {sorted(unknown)}")
            if "north_m" not in data or "east_m" not in data:
                raise MissionError(where, "needs north_m and east_m")
            return cls(
                _number(data["north_m"], f"{where}.north_m"),
                _number(data["east_m"], f"{where}.east_m"),
            )
        if isinstance(data, list | tuple) and len(data) == 2:
            return cls(_number(data[0], f"{where}[0]"), _number(data[1], f"{where}[1]"))
        raise MissionError(where, f"expected {{north_m, east_m}} or [north, east], got {data!r}")


def _polygon(data: Any, where: str) -> tuple[PointNE, ...]:
    if not isinstance(data, list) or len(data) < 3:
        raise MissionError(where, "a polygon needs at least 3 [north, east] vertices")
    points = tuple(PointNE.parse(p, f"{where}[{i}]") for i, p in enumerate(data))
    area2 = sum(
        a.north_m * b.east_m - b.north_m * a.east_m
        for a, b in zip(points, points[1:] + points[:1], strict=True)
    )
    if abs(area2) < 1e-6:
        raise MissionError(where, "polygon has zero area")
    return points


def point_in_polygon(point: PointNE, polygon: tuple[PointNE, ...]) -> bool:
    """Even-odd rule."""
    inside = False
    n = len(polygon)
    for i in range(n):
        a, b = polygon[i], polygon[(i + 1) % n]
        if (a.east_m > point.east_m) != (b.east_m > point.east_m):
            t = (point.east_m - a.east_m) / (b.east_m - a.east_m)
            if point.north_m < a.north_m + t * (b.north_m - a.north_m):
                inside = not inside
    return inside


@dataclass(frozen=True)
class Geofence:
    polygon: tuple[PointNE, ...]
    max_altitude_m: float = 120.0


@dataclass(frozen=True)
class Mission:
    """A validated mission. See the module docstring for the file format."""

    name: str
    goal: PointNE
    altitude_m: float = 20.0
    cruise_m_s: float = 3.0
    planner: str = "semantic-dwa"
    cost_profile: str = "default"
    waypoints: tuple[PointNE, ...] = ()
    geofence: Geofence | None = None
    no_fly: tuple[tuple[PointNE, ...], ...] = field(default_factory=tuple)
    goal_tolerance_m: float = 2.0
    end_action: str = "land"

    def __post_init__(self) -> None:
        if not self.name or len(self.name) > 64:
            raise MissionError("name", "must be 1 to 64 characters")
        if self.planner not in PLANNERS:
            raise MissionError("planner", f"must be one of {', '.join(PLANNERS)}")
        if self.end_action not in END_ACTIONS:
            raise MissionError("end_action", f"must be one of {', '.join(END_ACTIONS)}")
        _number(self.altitude_m, "altitude_m", minimum=2.0, maximum=120.0)
        _number(self.cruise_m_s, "cruise_m_s", minimum=0.2, maximum=15.0)
        _number(self.goal_tolerance_m, "goal_tolerance_m", minimum=0.2, maximum=50.0)
        targets = [*self.waypoints, self.goal]
        if self.geofence is not None:
            if self.altitude_m > self.geofence.max_altitude_m:
                raise MissionError("altitude_m", "above geofence.max_altitude_m")
            for i, p in enumerate(targets):
                if not point_in_polygon(p, self.geofence.polygon):
                    where = "goal" if i == len(targets) - 1 else f"waypoints[{i}]"
                    raise MissionError(where, "outside the geofence")
        for j, zone in enumerate(self.no_fly):
            for i, p in enumerate(targets):
                if point_in_polygon(p, zone):
                    where = "goal" if i == len(targets) - 1 else f"waypoints[{i}]"
                    raise MissionError(where, f"inside no_fly[{j}]")

    @property
    def targets(self) -> tuple[PointNE, ...]:
        """Waypoints then the goal, in flying order."""
        return (*self.waypoints, self.goal)

    @classmethod
    def from_dict(cls, data: Any) -> Mission:
        if not isinstance(data, dict):
            raise MissionError("<document>", "a mission is a YAML mapping")
        known = {
            "name",
            "goal",
            "altitude_m",
            "cruise_m_s",
            "planner",
            "cost_profile",
            "waypoints",
            "geofence",
            "no_fly",
            "goal_tolerance_m",
            "end_action",
        }
        unknown = set(data) - known
        if unknown:
            raise MissionError(sorted(unknown)[0], "unknown key")
        for required in ("name", "goal"):
            if required not in data:
                raise MissionError(required, "is required")
        waypoints = data.get("waypoints") or []
        if not isinstance(waypoints, list):
            raise MissionError("waypoints", "must be a list")
        fence = None
        if data.get("geofence") is not None:
            g = data["geofence"]
            if not isinstance(g, dict) or "polygon" not in g:
                raise MissionError("geofence", "needs a polygon")
            fence = Geofence(
                _polygon(g["polygon"], "geofence.polygon"),
                _number(g.get("max_altitude_m", 120.0), "geofence.max_altitude_m", minimum=2.0),
            )
        no_fly = data.get("no_fly") or []
        if not isinstance(no_fly, list):
            raise MissionError("no_fly", "must be a list of polygons")
        return cls(
            name=str(data["name"]),
            goal=PointNE.parse(data["goal"], "goal"),
            altitude_m=_number(data.get("altitude_m", 20.0), "altitude_m"),
            cruise_m_s=_number(data.get("cruise_m_s", 3.0), "cruise_m_s"),
            planner=str(data.get("planner", "semantic-dwa")),
            cost_profile=str(data.get("cost_profile", "default")),
            waypoints=tuple(PointNE.parse(w, f"waypoints[{i}]") for i, w in enumerate(waypoints)),
            geofence=fence,
            no_fly=tuple(_polygon(z, f"no_fly[{i}]") for i, z in enumerate(no_fly)),
            goal_tolerance_m=_number(data.get("goal_tolerance_m", 2.0), "goal_tolerance_m"),
            end_action=str(data.get("end_action", "land")),
        )


def parse_mission(text: str) -> Mission:
    """Parse mission YAML text; MissionError names the bad field."""
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise MissionError("<document>", f"not valid YAML: {exc}") from exc
    return Mission.from_dict(data)


def load_mission(path: Path | str) -> Mission:
    """Read and validate a mission file (a path, or a string naming one).

    Raises:
        MissionError: field ``file`` when it cannot be read, else the field at fault.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise MissionError("file", f"{path}: cannot be read ({exc.__class__.__name__})") from exc
    return parse_mission(text)
