"""Mission files: what an operator uploads, validated on construction.

A mission is a YAML (or JSON) mapping::

    name: north-field
    id: north-field-7            # optional; default: the name
    frame: local_ned             # local_ned (default) | global
    altitude_m: 20.0             # take-off and cruise altitude above home
    cruise_m_s: 3.0
    planner: semantic-dwa        # dwa | semantic-dwa | hierarchical
    planner_weights:             # optional; each unset weight keeps the planner's
      heading: 2.0
      discount_per_s: 0.2
    cost_profile: default        # default | baxall | singapore | paper-literal
    cost_overrides: {water: 1.0} # optional per-class costs 0..1 over the profile
    goal: {north_m: 120.0, east_m: 40.0}
    waypoints:                   # optional, flown in order before the goal
      - [60.0, 0.0]              # [north, east] is the same as {north_m, east_m}
    geofence:                    # optional
      polygon: [[-10, -10], [-10, 150], [150, 150], [150, -10]]
      max_altitude_m: 60.0       # the ceiling
    no_fly:                      # optional list of polygons
      - [[40, 10], [40, 30], [60, 30], [60, 10]]
    goal_tolerance_m: 2.0        # waypoints within this, the goal within half of it
    end_action: land             # land | rtl | hold, once the goal is reached
    failsafe: {low_battery_pct: 30}  # optional; see MissionFailsafe
    site_map: north-field        # optional site NAME (never a path); see below
    replace: false               # upload directive: replace a mission in flight

In the ``local_ned`` frame positions are metres north and east of the
vehicle's home (the EKF origin), the frame the companion flies in. In the
``global`` frame every point is ``{lat_deg, lon_deg}`` or ``[lat, lon]``
(degrees, WGS-84); :meth:`Mission.to_local` turns it into a local mission
once the EKF origin is known (the application does that before it builds
its map).

``site_map`` names the site the mission flies over: the companion starts from
that site's saved map (``<maps-dir>/<name>.npz``, what earlier flights there saw)
and merges this flight's map into it afterwards. It is a name, letters, digits,
``.``, ``_`` and ``-``, starting with a letter or digit (:data:`SITE_NAME_PATTERN`),
and never a path: an upload cannot make the companion read or write any other
file. Unset, the site is the mission's name made into such a name
(:func:`site_key`).

Every document goes through one path (:func:`parse_mission_payload`): the
restricted reader of :mod:`mission.document` (size, UTF-8, no anchors, aliases,
merge keys, custom tags, duplicate keys, second documents or deep nesting), then
the pydantic model here. Every error comes back as a
:class:`~mission.errors.FieldError` (path, reason).

The package: :mod:`mission.errors` (the errors), :mod:`mission.document` (the
reader), :mod:`mission.points` (points, polygons, the fence),
:mod:`mission.overrides` (planner weights, failsafe settings),
:mod:`mission.error_paths` (pydantic's errors as document paths) and this module
(the mission, its cross-field checks, parsing and the digest). The names a
mission chooses from (planners, cost profiles, actions) are
:mod:`companion.core.choices`. The package imports nothing of the companion but
its core (an import-linter contract).
"""

from __future__ import annotations

import hashlib
import json
import math
import re
from collections.abc import Mapping
from pathlib import Path
from types import MappingProxyType
from typing import Annotated, Any, Literal, get_args

import numpy as np
from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    PlainSerializer,
    Strict,
    ValidationError,
    field_validator,
    model_validator,
)
from pydantic_core import PydanticCustomError

from companion.core.choices import COST_PROFILES, END_ACTIONS, PLANNER_KINDS
from companion.core.geodesy import geodetic_to_ned
from companion.core.taxonomy import NAMES as CLASS_NAMES
from mission.document import MAX_MISSION_BYTES, read_mission_document
from mission.error_paths import field_errors
from mission.errors import FieldError, MissionError, MissionRejected
from mission.errors import reject as _reject
from mission.overrides import MissionFailsafe, PlannerWeights
from mission.points import (
    MODEL_CONFIG,
    Geofence,
    GeoRaw,
    Number,
    Point,
    PointGeo,
    PointNE,
    Polygon,
    inside_all,
    metres,
    point_in_polygon,
)

MissionFrame = Literal["local_ned", "global"]
FRAMES: tuple[MissionFrame, ...] = get_args(MissionFrame)
MISSION_ALTITUDE_M = 20.0
"""A mission's take-off and cruise altitude where it sets none, metres above home (the
offline flights of ``companion plan`` fly it too)."""
MISSION_CRUISE_M_S = 3.0
"""A mission's cruise speed where it sets none, m/s. The planner's own default for a
planner built without a mission is ``companion.planning.defaults.PLANNER_CRUISE_M_S``."""
MAX_WAYPOINTS = 200
MAX_ZONES = 64
MAX_NAME_CHARS = 64
SITE_NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$"
"""A site name (``site_map``): a file name under the maps directory, never a path."""


def _known_class(name: str) -> str:
    if name not in CLASS_NAMES:
        raise PydanticCustomError("unknown_class", "unknown class {name}", {"name": name})
    return name


def _no_overrides() -> Mapping[str, float]:
    return MappingProxyType({})


def _frozen_map(value: Mapping[str, float]) -> Mapping[str, float]:
    return MappingProxyType(dict(sorted(value.items())))


def _one_of(names: tuple[str, ...]) -> Any:
    """A validator: the string is one of ``names``."""

    def check(value: str) -> str:
        if value not in names:
            raise PydanticCustomError(
                "one_of", "must be one of {names}", {"names": ", ".join(names)}
            )
        return value

    return AfterValidator(check)


# Typed ``str`` for callers (a planner kind read from a setting is a str), an enum
# in the schema.
_PlannerKind = Annotated[
    str, Strict(), _one_of(PLANNER_KINDS), Field(json_schema_extra={"enum": list(PLANNER_KINDS)})
]
_CostProfileName = Annotated[
    str, Strict(), _one_of(COST_PROFILES), Field(json_schema_extra={"enum": list(COST_PROFILES)})
]
_EndAction = Annotated[
    str, Strict(), _one_of(END_ACTIONS), Field(json_schema_extra={"enum": list(END_ACTIONS)})
]

Name = Annotated[
    str,
    Strict(),
    Field(min_length=1, max_length=MAX_NAME_CHARS, pattern=r"^[^\x00-\x1f\x7f]+$"),
]
ClassName = Annotated[str, Strict(), AfterValidator(_known_class)]
SiteName = Annotated[str, Strict(), Field(pattern=SITE_NAME_PATTERN)]


class Mission(BaseModel):
    """A mission: where to fly (goal, waypoints, fence, no-fly zones), how (altitude,
    speed, planner, costs, failsafes) and what to do at the end. Points are metres
    north/east of home (frame local_ned, ``[north, east]`` or ``{north_m, east_m}``)
    or WGS-84 degrees (frame global, ``[lat, lon]`` or ``{lat_deg, lon_deg}``)."""

    model_config = ConfigDict(**MODEL_CONFIG, title="Mission")

    name: Name = Field(description="1 to 64 printable characters")
    id: Name | None = Field(default=None, description="mission id; None: the name")
    frame: MissionFrame = Field(
        default="local_ned",
        description="local_ned: points in metres north/east of home; "
        "global: points in WGS-84 degrees",
    )
    goal: Point = Field(description="the last target; the end action follows it")
    altitude_m: Number = Field(
        default=MISSION_ALTITUDE_M,
        ge=2.0,
        le=120.0,
        description="take-off and cruise altitude, metres above home",
    )
    cruise_m_s: Number = Field(
        default=MISSION_CRUISE_M_S, ge=0.2, le=15.0, description="cruise speed, m/s"
    )
    planner: _PlannerKind = Field(default="semantic-dwa", description="the planner kind")
    planner_weights: PlannerWeights = Field(
        default=PlannerWeights(), description="critic weight overrides; unset: the planner's"
    )
    cost_profile: _CostProfileName = Field(default="default", description="the class-cost table")
    cost_overrides: Annotated[
        Mapping[ClassName, Annotated[Number, Field(ge=0.0, le=1.0)]],
        Field(
            max_length=len(CLASS_NAMES),
            description="class name -> cost 0..1, over the profile's",
            json_schema_extra={"propertyNames": {"enum": list(CLASS_NAMES)}},
        ),
        AfterValidator(_frozen_map),
        PlainSerializer(dict, return_type=dict[str, float]),
    ] = Field(default_factory=_no_overrides)
    waypoints: tuple[Point, ...] = Field(
        default=(), max_length=MAX_WAYPOINTS, description="flown in order before the goal"
    )
    geofence: Geofence | None = None
    no_fly: tuple[Polygon, ...] = Field(default=(), max_length=MAX_ZONES, description="polygons")
    goal_tolerance_m: Number = Field(
        default=2.0,
        ge=0.2,
        le=50.0,
        description=(
            "metres: a waypoint counts as reached within this, the goal within half of it"
            " (the other half is the position estimate's error budget)"
        ),
    )
    end_action: _EndAction = Field(default="land", description="once the goal is reached")
    failsafe: MissionFailsafe = Field(
        default=MissionFailsafe(),
        description="failsafe setting overrides; unset: the application's",
    )
    site_map: SiteName | None = Field(
        default=None,
        description="the site's name: its saved map (in the companion's maps directory) is "
        "the prior, and this flight's map is merged into it; None: the mission's name",
    )
    replace: Annotated[bool, Strict()] = Field(
        default=False,
        description="upload directive: replace a mission in flight (not in the digest)",
    )

    @field_validator("cost_overrides", mode="before")
    @classmethod
    def _plain_dict(cls, value: Any) -> Any:
        # A model's own (read-only) mapping comes back through model_validate.
        return dict(value) if isinstance(value, MappingProxyType) else value

    @model_validator(mode="before")
    @classmethod
    def _mark_frame(cls, data: Any) -> Any:
        """In a global-frame document, mark every raw point so that it is read as
        PointGeo (a bare ``[a, b]`` says nothing about its frame)."""
        if not isinstance(data, dict) or data.get("frame") != "global":
            return data
        out = dict(data)

        def point(value: Any) -> Any:
            # A model instance keeps its own kind (a wrong one is named below).
            return value if isinstance(value, BaseModel) else GeoRaw(value)

        def points(value: Any) -> Any:
            return [point(p) for p in value] if isinstance(value, list) else value

        if "goal" in out:
            out["goal"] = point(out["goal"])
        out["waypoints"] = points(out.get("waypoints", []))
        fence = out.get("geofence")
        if isinstance(fence, dict) and "polygon" in fence:
            out["geofence"] = {**fence, "polygon": points(fence["polygon"])}
        zones = out.get("no_fly")
        if isinstance(zones, list):
            out["no_fly"] = [points(z) for z in zones]
        return out

    @model_validator(mode="after")
    def _cross_field(self) -> Mission:
        errors: list[FieldError] = []
        kind = PointGeo if self.frame == "global" else PointNE
        targets = [("goal", self.goal)]
        targets += [(f"waypoints[{i}]", w) for i, w in enumerate(self.waypoints)]
        named = list(targets)
        if self.geofence is not None:
            named += [(f"geofence.polygon[{i}]", p) for i, p in enumerate(self.geofence.polygon)]
        for j, zone in enumerate(self.no_fly):
            named += [(f"no_fly[{j}][{i}]", p) for i, p in enumerate(zone)]
        wrong = [path for path, p in named if not isinstance(p, kind)]
        if wrong:
            raise MissionRejected([FieldError(w, f"not a {self.frame} point") for w in wrong])
        ref = self.goal if isinstance(self.goal, PointGeo) else None
        order = sorted(range(len(targets)), key=lambda i: _target_order(targets[i][0]))
        paths = [targets[i][0] for i in order]
        where = np.asarray(metres([targets[i][1] for i in order], ref), np.float64)
        if self.geofence is not None:
            if self.altitude_m > self.geofence.max_altitude_m:
                errors.append(FieldError("altitude_m", "above geofence.max_altitude_m"))
            inside = inside_all(where, metres(self.geofence.polygon, ref))
            errors += [
                FieldError(p, "outside the geofence")
                for p, i in zip(paths, inside, strict=True)
                if not i
            ]
        for j, zone in enumerate(self.no_fly):
            inside = inside_all(where, metres(zone, ref))
            errors += [
                FieldError(p, f"inside no_fly[{j}]")
                for p, i in zip(paths, inside, strict=True)
                if i
            ]
        if errors:
            raise MissionRejected(errors)
        return self

    @classmethod
    def model_json_schema(cls, *args: Any, **kwargs: Any) -> dict[str, Any]:
        """pydantic's schema, with the point unions as ``anyOf``: ``[a, b]`` is valid
        for both point kinds (the frame decides), so ``oneOf`` would refuse it."""
        schema = super().model_json_schema(*args, **kwargs)
        result: dict[str, Any] = _one_of_to_any_of(schema)
        return result

    def __hash__(self) -> int:
        # pydantic's frozen hash cannot hash the read-only cost_overrides mapping;
        # equal missions have equal digests (``replace`` aside), so this agrees with ==.
        return hash(mission_digest(self))

    @property
    def targets(self) -> tuple[PointNE | PointGeo, ...]:
        """Waypoints then the goal, in flying order."""
        return (*self.waypoints, self.goal)

    @property
    def site(self) -> str:
        """The site's name: ``site_map``, else :func:`site_key` of the name."""
        return self.site_map if self.site_map is not None else site_key(self.name)

    @property
    def mission_id(self) -> str:
        """The mission's id: ``id``, else the name."""
        return self.id if self.id is not None else self.name

    def to_local(self, origin_lat_deg: float, origin_lon_deg: float) -> Mission:
        """This mission in the ``local_ned`` frame about the EKF origin (degrees);
        a local mission is returned as it is.

        Raises:
            MissionRejected: a point too far from the origin, or a bad origin.
        """
        if self.frame == "local_ned":
            return self
        for path, value, bound in (
            ("origin_lat_deg", origin_lat_deg, 90.0),
            ("origin_lon_deg", origin_lon_deg, 180.0),
        ):
            if not (math.isfinite(value) and abs(value) <= bound):
                raise _reject(path, f"must be a finite angle within +-{bound:g} degrees")

        def ne(p: PointNE | PointGeo) -> dict[str, float]:
            assert isinstance(p, PointGeo)
            n, e, _ = geodetic_to_ned(
                p.lat_deg, p.lon_deg, 0.0, origin_lat_deg, origin_lon_deg, 0.0
            )
            return {"north_m": n, "east_m": e}

        data = self.model_dump()
        data["frame"] = "local_ned"
        data["goal"] = ne(self.goal)
        data["waypoints"] = [ne(p) for p in self.waypoints]
        if self.geofence is not None:
            data["geofence"]["polygon"] = [ne(p) for p in self.geofence.polygon]
        data["no_fly"] = [[ne(p) for p in zone] for zone in self.no_fly]
        return validate_mission(data)


def site_key(text: str) -> str:
    """``text`` as a site name (:data:`SITE_NAME_PATTERN`): lower case, every run of
    other characters one ``-``, trimmed to 64 characters; ``site`` if nothing is left."""
    out = re.sub(r"[^a-z0-9._]+", "-", text.lower()).strip("-._")[:MAX_NAME_CHARS]
    return out.rstrip("-._") or "site"


def _one_of_to_any_of(node: Any) -> Any:
    if isinstance(node, dict):
        return {("anyOf" if k == "oneOf" else k): _one_of_to_any_of(v) for k, v in node.items()}
    if isinstance(node, list):
        return [_one_of_to_any_of(v) for v in node]
    return node


def _target_order(path: str) -> tuple[int, int]:
    """Waypoints in order, then the goal (the order of the old checks)."""
    if path == "goal":
        return (1, 0)
    return (0, int(path[len("waypoints[") : -1]))


def validate_mission(data: Any) -> Mission:
    """A mission from parsed data (a mapping); MissionRejected lists every error."""
    if not isinstance(data, dict):
        raise _reject("<document>", f"a mission is a mapping, got {_kind(data)}")
    try:
        return Mission.model_validate(data)
    except ValidationError as exc:
        raise MissionRejected(field_errors(exc, data)) from None


def _kind(value: Any) -> str:
    return {list: "a list", str: "a string", type(None): "nothing"}.get(
        type(value), type(value).__name__
    )


def parse_mission_payload(
    payload: bytes | bytearray, *, max_bytes: int = MAX_MISSION_BYTES
) -> Mission:
    """A mission from an uploaded payload (YAML or JSON, UTF-8): the restricted
    reader (:mod:`mission.document`), then the model.

    Raises:
        MissionRejected: every problem found, each with its path (``<document>``
            for size, encoding and YAML problems, which stop the reading).
    """
    return validate_mission(read_mission_document(payload, max_bytes=max_bytes))


def parse_mission(text: str) -> Mission:
    """Parse mission YAML (or JSON) text; MissionRejected names every bad field."""
    try:
        payload = text.encode("utf-8")
    except UnicodeEncodeError as exc:
        raise _reject("<document>", f"not encodable as UTF-8 (character {exc.start})") from None
    return parse_mission_payload(payload)


def load_mission(path: Path | str) -> Mission:
    """Read and validate a mission file (a path, or a string naming one).

    Raises:
        MissionError: field ``file`` when it cannot be read, else MissionRejected.
    """
    path = Path(path)
    try:
        with path.open("rb") as f:
            payload = f.read(MAX_MISSION_BYTES + 1)
    except OSError as exc:
        raise MissionError("file", f"{path}: cannot be read ({exc.__class__.__name__})") from exc
    return parse_mission_payload(payload)


def mission_digest(mission: Mission) -> str:
    """sha256 (hex) of the mission's canonical JSON: every field with its value in
    force (defaults included, ``id`` resolved), sorted keys, without ``replace``."""
    data = mission.model_dump(mode="json", exclude={"replace"})
    data["id"] = mission.mission_id
    text = json.dumps(data, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode("ascii")).hexdigest()


def mission_schema() -> dict[str, Any]:
    """The JSON Schema of a mission document."""
    return Mission.model_json_schema()


__all__ = [
    "FRAMES",
    "MAX_MISSION_BYTES",
    "FieldError",
    "Geofence",
    "Mission",
    "MissionError",
    "MissionFailsafe",
    "MissionRejected",
    "PlannerWeights",
    "Point",
    "PointGeo",
    "PointNE",
    "load_mission",
    "mission_digest",
    "mission_schema",
    "parse_mission",
    "parse_mission_payload",
    "point_in_polygon",
    "read_mission_document",
    "site_key",
    "validate_mission",
]
