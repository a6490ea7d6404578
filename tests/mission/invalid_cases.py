"""A corpus of invalid mission payloads, each with the path of its first error.

``INVALID_CASES`` is ``(case name, payload bytes, expected first error path)``.
It imports nothing of pytest, so that a flight test can publish every case
over MQTT and check each rejection's path (``MissionRejected.errors[0].path``,
the ``errors[0].path`` of the upload acknowledgement).

``VALID_DOCUMENT`` is the valid mission every case is derived from.
"""

from __future__ import annotations

import copy
import json
import re
from typing import Any

import yaml

MAX_MISSION_BYTES = 256 * 1024  # mission.model.MAX_MISSION_BYTES (checked by a test)

VALID_DOCUMENT: dict[str, Any] = {
    "name": "corpus",
    "altitude_m": 20.0,
    "cruise_m_s": 3.0,
    "planner": "hierarchical",
    "planner_weights": {"heading": 2.0, "exposure": 60.0, "discount_per_s": 0.2},
    "cost_profile": "baxall",
    "cost_overrides": {"water": 1.0, "grass": 0.05},
    "goal": [60.0, 60.0],
    "waypoints": [[20.0, 0.0], [20.0, 20.0], [40.0, 20.0]],
    "geofence": {
        "polygon": [[-10.0, -10.0], [-10.0, 100.0], [100.0, 100.0], [100.0, -10.0]],
        "max_altitude_m": 60.0,
    },
    "no_fly": [[[30.0, 40.0], [30.0, 50.0], [40.0, 50.0], [40.0, 40.0]]],
    "goal_tolerance_m": 2.0,
    "end_action": "land",
    "failsafe": {"low_battery_pct": 25.0, "no_admissible_hold_s": 5.0},
}

# Every numeric field of VALID_DOCUMENT by its error path (as the model reports it).
NUMERIC_PATHS: tuple[str, ...] = (
    "altitude_m",
    "cruise_m_s",
    "goal_tolerance_m",
    "goal[0]",
    "goal[1]",
    "waypoints[2][1]",
    "geofence.max_altitude_m",
    "geofence.polygon[1][1]",
    "no_fly[0][3][0]",
    "planner_weights.heading",
    "planner_weights.exposure",
    "planner_weights.discount_per_s",
    "cost_overrides.water",
    "failsafe.low_battery_pct",
    "failsafe.no_admissible_hold_s",
)
REQUIRED_PATHS: tuple[str, ...] = ("name", "goal")


def _steps(path: str) -> list[str | int]:
    return [int(i) if i else k for k, i in re.findall(r"([^.\[\]]+)|\[(\d+)\]", path)]


def with_value(doc: dict[str, Any], path: str, value: Any) -> dict[str, Any]:
    """A deep copy of ``doc`` with ``value`` at ``path`` (``a.b[0][1]``)."""
    out = copy.deepcopy(doc)
    *parents, last = _steps(path)
    node: Any = out
    for step in parents:
        node = node[step]
    node[last] = value
    return out


def without(doc: dict[str, Any], path: str) -> dict[str, Any]:
    """A deep copy of ``doc`` without the key at ``path``."""
    out = copy.deepcopy(doc)
    *parents, last = _steps(path)
    node: Any = out
    for step in parents:
        node = node[step]
    del node[last]
    return out


def as_yaml(doc: Any) -> bytes:
    return yaml.safe_dump(doc, sort_keys=False, allow_unicode=True).encode("utf-8")


def as_json(doc: Any) -> bytes:
    return json.dumps(doc).encode("utf-8")


def _billion_laughs() -> bytes:
    lines = ['a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    for i in range(1, 9):
        prev, name = chr(ord("a") + i - 1), chr(ord("a") + i)
        lines.append(f"{name}: &{name} [" + ",".join([f"*{prev}"] * 9) + "]")
    return ("\n".join(lines) + "\nname: *i\n").encode()


V = VALID_DOCUMENT
_HAND: list[tuple[str, bytes, str]] = [
    ("missing-goal", as_yaml(without(V, "goal")), "goal"),
    ("missing-name", as_yaml(without(V, "name")), "name"),
    ("typo-top-level-key", as_yaml({**V, "cruise_ms": 3.0}), "cruise_ms"),
    ("typo-nested-key", as_yaml(with_value(V, "geofence.max_alt_m", 50.0)), "geofence.max_alt_m"),
    (
        "unknown-point-key",
        as_yaml(with_value(V, "goal", {"north_m": 1, "east_m": 2, "up_m": 3})),
        "goal.up_m",
    ),
    ("string-for-number", as_yaml(with_value(V, "altitude_m", "20")), "altitude_m"),
    ("bool-for-number", as_yaml(with_value(V, "cruise_m_s", True)), "cruise_m_s"),
    ("nan", b"name: x\ngoal: [1, 2]\naltitude_m: .nan\n", "altitude_m"),
    ("infinity", b"name: x\ngoal: [1, 2]\ngoal_tolerance_m: .inf\n", "goal_tolerance_m"),
    ("altitude-out-of-range", as_yaml(with_value(V, "altitude_m", 500.0)), "altitude_m"),
    (
        "waypoint-element-wrong-type",
        as_yaml(with_value(V, "waypoints[2][1]", "x")),
        "waypoints[2][1]",
    ),
    ("point-with-three-numbers", as_yaml(with_value(V, "waypoints[0]", [1, 2, 3])), "waypoints[0]"),
    ("point-not-a-point", as_yaml(with_value(V, "goal", "home")), "goal"),
    ("list-for-mapping", as_yaml(with_value(V, "geofence", [1, 2])), "geofence"),
    ("polygon-with-2-points", as_yaml(with_value(V, "no_fly[0]", [[0, 0], [1, 1]])), "no_fly[0]"),
    (
        "zero-area-polygon",
        as_yaml(with_value(V, "geofence.polygon", [[0, 0], [50, 50], [100, 100]])),
        "geofence.polygon",
    ),
    ("goal-outside-fence", as_yaml(with_value(V, "goal", [150.0, 60.0])), "goal"),
    (
        "waypoint-in-no-fly-zone",
        as_yaml(with_value(V, "waypoints[1]", [35.0, 45.0])),
        "waypoints[1]",
    ),
    ("altitude-above-ceiling", as_yaml(with_value(V, "altitude_m", 70.0)), "altitude_m"),
    ("unknown-planner", as_yaml(with_value(V, "planner", "rrt")), "planner"),
    ("unknown-end-action", as_yaml(with_value(V, "end_action", "crash")), "end_action"),
    ("unknown-cost-profile", as_yaml(with_value(V, "cost_profile", "mars")), "cost_profile"),
    (
        "unknown-cost-class",
        as_yaml(with_value(V, "cost_overrides", {"watr": 1.0})),
        "cost_overrides.watr",
    ),
    ("cost-above-1", as_yaml(with_value(V, "cost_overrides.water", 1.5)), "cost_overrides.water"),
    ("unknown-failsafe-key", as_yaml(with_value(V, "failsafe.low_batt", 30)), "failsafe.low_batt"),
    (
        "battery-at-100",
        as_yaml(with_value(V, "failsafe.low_battery_pct", 100)),
        "failsafe.low_battery_pct",
    ),
    (
        "negative-weight",
        as_yaml(with_value(V, "planner_weights.heading", -1)),
        "planner_weights.heading",
    ),
    ("name-too-long", as_yaml(with_value(V, "name", "n" * 65)), "name"),
    ("name-with-control-character", as_json(with_value(V, "name", "a\nb")), "name"),
    ("empty-id", as_yaml({**V, "id": ""}), "id"),
    (
        "too-many-waypoints",
        as_yaml(with_value(V, "waypoints", [[1.0, float(i)] for i in range(201)])),
        "waypoints",
    ),
    ("replace-not-a-bool", as_yaml({**V, "replace": "yes"}), "replace"),
    ("unknown-frame", as_yaml({**V, "frame": "ecef"}), "frame"),
    ("global-latitude-95", b"name: g\nframe: global\ngoal: [95.0, 10.0]\n", "goal[0]"),
    (
        "global-latitude-95-mapping",
        b"name: g\nframe: global\ngoal: {lat_deg: 95.0, lon_deg: 10.0}\n",
        "goal.lat_deg",
    ),
    (
        "global-point-in-metres",
        b"name: g\nframe: global\ngoal: {north_m: 1.0, east_m: 2.0}\n",
        "goal.lat_deg",
    ),
    ("json-wrong-type", b'{"name": 5, "goal": [1, 2]}', "name"),
    ("json-nan", b'{"name": "x", "goal": [NaN, 1]}', "goal[0]"),
    ("json-duplicate-key", b'{"name": "x", "goal": [1, 2], "name": "y"}', "name"),
    ("yaml-duplicate-key", b"name: x\ngoal: [1, 2]\ngoal: [3, 4]\n", "goal"),
    ("not-yaml", b"name: [unclosed\n", "<document>"),
    ("billion-laughs", _billion_laughs(), "<document>"),
    ("plain-alias", b"name: &n x\nid: *n\ngoal: [1, 2]\n", "<document>"),
    (
        "merge-key",
        b"base: {altitude_m: 10}\n<<: {altitude_m: 10}\nname: x\ngoal: [1, 2]\n",
        "<document>",
    ),
    ("python-tag", b"name: !!python/object/apply:os.system [ls]\ngoal: [1, 2]\n", "<document>"),
    ("custom-tag", b"name: !include secrets.yaml\ngoal: [1, 2]\n", "<document>"),
    ("two-documents", b"name: x\ngoal: [1, 2]\n---\nname: y\ngoal: [1, 2]\n", "<document>"),
    ("list-at-top-level", b"- name: x\n  goal: [1, 2]\n", "<document>"),
    ("json-list-at-top-level", b'[{"name": "x", "goal": [1, 2]}]', "<document>"),
    ("scalar-at-top-level", b"just a string\n", "<document>"),
    ("empty-payload", b"", "<document>"),
    ("non-utf8", b"name: caf\xe9\ngoal: [1, 2]\n", "<document>"),
    (
        "deep-nesting",
        b"name: x\ngoal: [1, 2]\nwaypoints: " + b"[" * 50 + b"]" * 50 + b"\n",
        "<document>",
    ),
    (
        "json-deep-nesting",
        b'{"name": "x", "goal": ' + b"[" * 5000 + b"]" * 5000 + b"}",
        "<document>",
    ),
    (
        "just-over-the-size-limit",
        b"name: x\ngoal: [1, 2]\n" + b"#" * MAX_MISSION_BYTES,
        "<document>",
    ),
    (
        "ten-megabytes",
        b"name: x\ngoal: [1, 2]\n# " + b"x" * (10 * 1024 * 1024) + b"\n",
        "<document>",
    ),
]

# Generated: each required field removed; each numeric field a string, a bool,
# NaN, infinity, or beyond its range on either side.
_BAD_NUMBERS: tuple[tuple[str, Any], ...] = (
    ("string", "1.5"),
    ("bool", True),
    ("nan", float("nan")),
    ("inf", float("inf")),
    ("huge", 1e9),
    ("very-negative", -1e9),
)
_GENERATED: list[tuple[str, bytes, str]] = [
    *((f"without-{p}", as_yaml(without(V, p)), p) for p in REQUIRED_PATHS),
    *(
        (f"{p}-{label}", as_yaml(with_value(V, p, value)), p)
        for p in NUMERIC_PATHS
        for label, value in _BAD_NUMBERS
    ),
]

INVALID_CASES: list[tuple[str, bytes, str]] = [*_HAND, *_GENERATED]
"""Every invalid case: (name, payload bytes, expected first error path)."""
