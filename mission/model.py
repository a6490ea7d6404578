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
    goal_tolerance_m: 2.0
    end_action: land             # land | rtl | hold, once the goal is reached
    failsafe: {low_battery_pct: 30}  # optional; see MissionFailsafe
    replace: false               # upload directive: replace a mission in flight

In the ``local_ned`` frame positions are metres north and east of the
vehicle's home (the EKF origin), the frame the companion flies in. In the
``global`` frame every point is ``{lat_deg, lon_deg}`` or ``[lat, lon]``
(degrees, WGS-84); :meth:`Mission.to_local` turns it into a local mission
once the EKF origin is known (the application does that before it builds
its map).

Every document goes through one path (:func:`parse_mission_payload`): size,
UTF-8, a restricted YAML reading (no anchors, aliases, merge keys, custom
tags, duplicate keys, second documents or deep nesting), then the pydantic
model. Every error comes back as a :class:`FieldError` (path, reason).
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Annotated, Any, Literal, Protocol

import numpy as np
import numpy.typing as npt
import yaml
from pydantic import (
    AfterValidator,
    AllowInfNan,
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    PlainSerializer,
    Strict,
    Tag,
    ValidationError,
    field_validator,
    model_validator,
)
from pydantic_core import PydanticCustomError

from companion.core.geodesy import geodetic_to_ned
from companion.core.taxonomy import NAMES as CLASS_NAMES

PLANNERS = ("dwa", "semantic-dwa", "hierarchical")
END_ACTIONS = ("land", "rtl", "hold")
FRAMES = ("local_ned", "global")
COST_PROFILES = ("default", "baxall", "singapore", "paper-literal")
"""The names of ``companion.planning.costs.PROFILES`` (kept equal by a test: the
mission package stays light for the upload bridge)."""

MAX_MISSION_BYTES = 256 * 1024
"""Largest payload accepted, bytes (checked before anything is parsed)."""
MAX_DEPTH = 8
"""Deepest nesting of mappings and lists a document may have (a mission needs 4)."""
MAX_WAYPOINTS = 200
MAX_ZONES = 64
MAX_VERTICES = 256
MAX_NAME_CHARS = 64
MAX_LOCAL_M = 20_000.0
"""Largest |north| or |east| of a local point, metres (the flat-earth frame's reach)."""

Number = Annotated[float, Strict(), AllowInfNan(False)]
"""A finite int or float: no string, no bool, no NaN or infinity."""


class MissionError(ValueError):
    """A mission file that cannot be flown. ``field`` names where, ``reason`` why."""

    def __init__(self, field: str, reason: str) -> None:
        super().__init__(f"{field}: {reason}")
        self.field = field
        self.reason = reason


@dataclass(frozen=True)
class FieldError:
    """One problem of a document: ``path`` like ``goal.north_m``, ``no_fly[0]``,
    ``waypoints[2][1]``, or ``<document>`` for the document as a whole."""

    path: str
    reason: str


class MissionRejected(MissionError):
    """A refused document with every problem found (``errors``); ``field`` and
    ``reason`` are the first one's."""

    def __init__(self, errors: Sequence[FieldError]) -> None:
        errs = tuple(errors) or (FieldError("<document>", "rejected"),)
        super().__init__(errs[0].path, errs[0].reason)
        self.errors: tuple[FieldError, ...] = errs
        self.args = ("; ".join(f"{e.path}: {e.reason}" for e in errs),)


def _reject(path: str, reason: str) -> MissionRejected:
    return MissionRejected((FieldError(path, reason),))


_MODEL = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False, hide_input_in_errors=True)


def _pair_schema(schema: dict[str, Any], first: str, second: str) -> None:
    """A point's JSON Schema: the mapping, or the two-number list ``[first, second]``."""
    obj = {k: schema.pop(k) for k in list(schema) if k not in ("title", "description")}
    props = obj["properties"]
    schema["anyOf"] = [
        obj,
        {
            "type": "array",
            "prefixItems": [props[first], props[second]],
            "items": False,
            "minItems": 2,
            "maxItems": 2,
        },
    ]


def _from_pair(data: Any, first: str, second: str) -> Any:
    if isinstance(data, _GeoRaw):
        data = data.value
    if isinstance(data, list | tuple):
        if len(data) != 2:
            raise PydanticCustomError(
                "point_shape", "a point is [{first}, {second}]", {"first": first, "second": second}
            )
        return {first: data[0], second: data[1]}
    if not isinstance(data, dict | BaseModel):
        raise PydanticCustomError(
            "point_type",
            "a point is [{first}, {second}] or a mapping with {first} and {second}",
            {"first": first, "second": second},
        )
    return data


_UNSET: Any = object()


class PointNE(BaseModel):
    """A point in metres north and east of home; written ``{north_m, east_m}`` or
    ``[north, east]``."""

    model_config = ConfigDict(
        **_MODEL, json_schema_extra=lambda s: _pair_schema(s, "north_m", "east_m")
    )

    north_m: Number = Field(
        ge=-MAX_LOCAL_M, le=MAX_LOCAL_M, description="metres north of home (the EKF origin)"
    )
    east_m: Number = Field(ge=-MAX_LOCAL_M, le=MAX_LOCAL_M, description="metres east of home")

    def __init__(self, north_m: Any = _UNSET, east_m: Any = _UNSET, /, **data: Any) -> None:
        # Positional ``PointNE(north, east)`` as the dataclass it replaces took them.
        if north_m is not _UNSET:
            data["north_m"] = north_m
        if east_m is not _UNSET:
            data["east_m"] = east_m
        super().__init__(**data)

    @model_validator(mode="before")
    @classmethod
    def _pair(cls, data: Any) -> Any:
        return _from_pair(data, "north_m", "east_m")


class PointGeo(BaseModel):
    """A point of a ``global``-frame mission: WGS-84 degrees, ``{lat_deg, lon_deg}``
    or ``[lat, lon]``. It has no north/east until :meth:`Mission.to_local`."""

    model_config = ConfigDict(
        **_MODEL, json_schema_extra=lambda s: _pair_schema(s, "lat_deg", "lon_deg")
    )

    lat_deg: Number = Field(ge=-90.0, le=90.0, description="latitude, degrees north")
    lon_deg: Number = Field(ge=-180.0, le=180.0, description="longitude, degrees east")

    @model_validator(mode="before")
    @classmethod
    def _pair(cls, data: Any) -> Any:
        return _from_pair(data, "lat_deg", "lon_deg")

    @property
    def north_m(self) -> float:
        """Always raises: a global point must be resolved first (:meth:`Mission.to_local`)."""
        raise MissionError("frame", "a global-frame point has no north_m: use Mission.to_local")

    @property
    def east_m(self) -> float:
        """Always raises, as :attr:`north_m`."""
        raise MissionError("frame", "a global-frame point has no east_m: use Mission.to_local")


@dataclass(frozen=True)
class _GeoRaw:
    """A raw point of a global-frame document, marked so that it validates as PointGeo."""

    value: Any


def _point_kind(value: Any) -> str:
    return "geo" if isinstance(value, _GeoRaw | PointGeo) else "ne"


Point = Annotated[
    Annotated[PointNE, Tag("ne")] | Annotated[PointGeo, Tag("geo")],
    Discriminator(_point_kind),
]
"""A point in the mission's frame: PointNE (``local_ned``) or PointGeo (``global``)."""
_POINT_TAGS = frozenset({"ne", "geo"})


class _NE(Protocol):
    @property
    def north_m(self) -> float: ...
    @property
    def east_m(self) -> float: ...


def point_in_polygon(point: _NE, polygon: Sequence[_NE]) -> bool:
    """Even-odd rule, in metres north/east."""
    return _inside((point.north_m, point.east_m), [(p.north_m, p.east_m) for p in polygon])


def _inside(point: tuple[float, float], polygon: Sequence[tuple[float, float]]) -> bool:
    inside = False
    n = len(polygon)
    pn, pe = point
    for i in range(n):
        (an, ae), (bn, be) = polygon[i], polygon[(i + 1) % n]
        if (ae > pe) != (be > pe):
            t = (pe - ae) / (be - ae)
            if pn < an + t * (bn - an):
                inside = not inside
    return inside


def _inside_all(
    points: npt.NDArray[np.float64], polygon: Sequence[tuple[float, float]]
) -> list[bool]:
    """:func:`_inside` for every (north, east) row of ``points`` at once (the largest
    document holds thousands of vertices and hundreds of targets)."""
    poly = np.asarray(polygon, np.float64)
    an, ae = poly[:, 0], poly[:, 1]
    bn, be = np.roll(an, -1), np.roll(ae, -1)
    pn, pe = points[:, 0:1], points[:, 1:2]
    crosses = (ae > pe) != (be > pe)
    # Edges that do not cross the point's east line give inf/nan here, masked out.
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (pe - ae) / (be - ae)
        hits = crosses & (pn < an + t * (bn - an))
    return [bool(x) for x in np.count_nonzero(hits, axis=1) % 2 == 1]


def _metres(
    points: Sequence[PointNE | PointGeo], ref: PointGeo | None
) -> list[tuple[float, float]]:
    """North/east metres of ``points``: as they are, or (global) about ``ref``: the
    flat-earth map is affine, so inclusion and zero area are the same either way."""
    out: list[tuple[float, float]] = []
    for p in points:
        if isinstance(p, PointGeo):
            assert ref is not None
            n, e, _ = geodetic_to_ned(p.lat_deg, p.lon_deg, 0.0, ref.lat_deg, ref.lon_deg, 0.0)
            out.append((n, e))
        else:
            out.append((p.north_m, p.east_m))
    return out


def _nonzero_area(polygon: tuple[PointNE | PointGeo, ...]) -> tuple[PointNE | PointGeo, ...]:
    first = polygon[0]
    pts = _metres(polygon, first if isinstance(first, PointGeo) else None)
    area2 = sum(a[0] * b[1] - b[0] * a[1] for a, b in zip(pts, pts[1:] + pts[:1], strict=True))
    if abs(area2) < 1e-6:
        raise PydanticCustomError("polygon_area", "polygon has zero area")
    return polygon


Polygon = Annotated[
    tuple[Point, ...],
    Field(min_length=3, max_length=MAX_VERTICES, description="vertices, at least 3"),
    AfterValidator(_nonzero_area),
]


class Geofence(BaseModel):
    """Where the vehicle may be: inside ``polygon``, at most ``max_altitude_m`` above home."""

    model_config = _MODEL

    polygon: Polygon
    max_altitude_m: Number = Field(
        default=120.0, ge=2.0, le=500.0, description="the ceiling, metres above home"
    )

    def __init__(self, polygon: Any = _UNSET, max_altitude_m: Any = _UNSET, /, **data: Any) -> None:
        # Positional ``Geofence(polygon, ceiling)`` as the dataclass it replaces took them.
        if polygon is not _UNSET:
            data["polygon"] = polygon
        if max_altitude_m is not _UNSET:
            data["max_altitude_m"] = max_altitude_m
        super().__init__(**data)


class PlannerWeights(BaseModel):
    """Overrides of the local planner's critic weights (``companion.planning.critics``,
    ``progress`` objective); None keeps the planner's own value."""

    model_config = _MODEL

    progress: Number | None = Field(default=None, ge=0.0, le=1000.0, description="per cost-metre")
    heading: Number | None = Field(
        default=None, ge=0.0, le=1000.0, description="cost-metres, 0..1 score"
    )
    clearance: Number | None = Field(
        default=None, ge=0.0, le=1000.0, description="cost-metres, 0..1 score"
    )
    speed: Number | None = Field(
        default=None, ge=0.0, le=1000.0, description="cost-metres, 0..1 score"
    )
    exposure: Number | None = Field(
        default=None,
        ge=0.0,
        le=10000.0,
        description="cost-metres per cost-second (default k * cruise speed)",
    )
    discount_per_s: Number | None = Field(
        default=None,
        ge=0.0,
        le=10.0,
        description="the 0.2 of e^(-0.2 t) in the exposure critic, 1/s",
    )

    def critic_overrides(self) -> dict[str, float]:
        """The critic weights set (``CriticWeights`` field names), without the discount."""
        return {
            k: v for k, v in self.model_dump().items() if k != "discount_per_s" and v is not None
        }


class MissionFailsafe(BaseModel):
    """Per-mission failsafe settings; each is a ``FailsafeConfig`` field of the same
    name, None keeps the application's: thresholds and timeouts that depend on the
    mission (its length, where it flies) and the actions the runner can command
    (``low_battery_action``, ``link_lost_action``)."""

    model_config = _MODEL

    low_battery_pct: Number | None = Field(
        default=None,
        ge=0.0,
        lt=100.0,
        description="at or below this charge, %: the low_battery_action (rtl or land)",
    )
    camera_end_after_s: Number | None = Field(
        default=None, gt=0.0, le=600.0, description="no camera frame this long: the end action, s"
    )
    link_wait_s: Number | None = Field(
        default=None, gt=0.0, le=600.0, description="after a MAVLink loss, wait this long for it, s"
    )
    no_admissible_hold_s: Number | None = Field(
        default=None, gt=0.0, le=600.0, description="no admissible trajectory this long: hold, s"
    )
    low_battery_action: Literal["rtl", "land"] | None = Field(
        default=None,
        description="at low_battery_pct: rtl (return to launch) or land (where it is)",
    )
    link_lost_action: Literal["hold", "rtl", "land"] | None = Field(
        default=None,
        description="once MAVLink is back within link_wait_s: hold (mission aborted), rtl or land",
    )

    def overrides(self) -> dict[str, float | str]:
        """The settings given, by ``FailsafeConfig`` field name."""
        return {k: v for k, v in self.model_dump().items() if v is not None}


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
PlannerKind = Annotated[
    str, Strict(), _one_of(PLANNERS), Field(json_schema_extra={"enum": list(PLANNERS)})
]
CostProfileName = Annotated[
    str, Strict(), _one_of(COST_PROFILES), Field(json_schema_extra={"enum": list(COST_PROFILES)})
]
EndAction = Annotated[
    str, Strict(), _one_of(END_ACTIONS), Field(json_schema_extra={"enum": list(END_ACTIONS)})
]

Name = Annotated[
    str,
    Strict(),
    Field(min_length=1, max_length=MAX_NAME_CHARS, pattern=r"^[^\x00-\x1f\x7f]+$"),
]
ClassName = Annotated[str, Strict(), AfterValidator(_known_class)]


class Mission(BaseModel):
    """A mission: where to fly (goal, waypoints, fence, no-fly zones), how (altitude,
    speed, planner, costs, failsafes) and what to do at the end. Points are metres
    north/east of home (frame local_ned, ``[north, east]`` or ``{north_m, east_m}``)
    or WGS-84 degrees (frame global, ``[lat, lon]`` or ``{lat_deg, lon_deg}``)."""

    model_config = ConfigDict(**_MODEL, title="Mission")

    name: Name = Field(description="1 to 64 printable characters")
    id: Name | None = Field(default=None, description="mission id; None: the name")
    frame: Literal["local_ned", "global"] = Field(
        default="local_ned",
        description="local_ned: points in metres north/east of home; "
        "global: points in WGS-84 degrees",
    )
    goal: Point = Field(description="the last target; the end action follows it")
    altitude_m: Number = Field(
        default=20.0,
        ge=2.0,
        le=120.0,
        description="take-off and cruise altitude, metres above home",
    )
    cruise_m_s: Number = Field(default=3.0, ge=0.2, le=15.0, description="cruise speed, m/s")
    planner: PlannerKind = Field(default="semantic-dwa", description="the planner kind")
    planner_weights: PlannerWeights = Field(
        default=PlannerWeights(), description="critic weight overrides; unset: the planner's"
    )
    cost_profile: CostProfileName = Field(default="default", description="the class-cost table")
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
        default=2.0, ge=0.2, le=50.0, description="a target counts as reached within this, metres"
    )
    end_action: EndAction = Field(default="land", description="once the goal is reached")
    failsafe: MissionFailsafe = Field(
        default=MissionFailsafe(),
        description="failsafe setting overrides; unset: the application's",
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
            return value if isinstance(value, BaseModel) else _GeoRaw(value)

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
        where = np.asarray(_metres([targets[i][1] for i in order], ref), np.float64)
        if self.geofence is not None:
            if self.altitude_m > self.geofence.max_altitude_m:
                errors.append(FieldError("altitude_m", "above geofence.max_altitude_m"))
            inside = _inside_all(where, _metres(self.geofence.polygon, ref))
            errors += [
                FieldError(p, "outside the geofence")
                for p, i in zip(paths, inside, strict=True)
                if not i
            ]
        for j, zone in enumerate(self.no_fly):
            inside = _inside_all(where, _metres(zone, ref))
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


# ------------------------------------------------------------------ errors


# Where a tagged point union puts its tag into pydantic's location, by field.
_TAG_AT = {"goal": 1, "waypoints": 2, "geofence": 3, "no_fly": 3}
_PAIR_INDEX = {"north_m": 0, "east_m": 1, "lat_deg": 0, "lon_deg": 1}


def _path(loc: tuple[int | str, ...], raw: Any) -> str:
    """pydantic's location as ``a.b[0][1]``, written as the document wrote it: a
    point given as ``[n, e]`` names its element by index."""
    parts = list(loc)
    if parts and isinstance(parts[0], str):
        at = _TAG_AT.get(parts[0])
        if at is not None and len(parts) > at and parts[at] in _POINT_TAGS:
            del parts[at]
    out, node = "", raw
    for part in parts:
        if part == "[key]":
            continue
        if isinstance(part, int):
            out += f"[{part}]"
            node = node[part] if isinstance(node, list) and 0 <= part < len(node) else None
        elif isinstance(node, list) and len(node) == 2 and part in _PAIR_INDEX:
            index = _PAIR_INDEX[part]
            out += f"[{index}]"
            node = node[index]
        else:
            out += f".{part}" if out else part
            node = node.get(part) if isinstance(node, dict) else None
    return out or "<document>"


def _field_errors(exc: ValidationError, raw: Any) -> list[FieldError]:
    out: list[FieldError] = []
    for err in exc.errors(include_url=False, include_input=False):
        cause = (err.get("ctx") or {}).get("error")
        if isinstance(cause, MissionRejected):
            out.extend(cause.errors)
            continue
        kind = err["type"]
        if kind == "extra_forbidden":
            reason = "unknown key"
        elif kind == "missing":
            reason = "is required"
        else:
            reason = str(err["msg"]).removeprefix("Value error, ")
        out.append(FieldError(_path(tuple(err["loc"]), raw), reason))
    return out


def validate_mission(data: Any) -> Mission:
    """A mission from parsed data (a mapping); MissionRejected lists every error."""
    if not isinstance(data, dict):
        raise _reject("<document>", f"a mission is a mapping, got {_kind(data)}")
    try:
        return Mission.model_validate(data)
    except ValidationError as exc:
        raise MissionRejected(_field_errors(exc, data)) from None


def _kind(value: Any) -> str:
    return {list: "a list", str: "a string", type(None): "nothing"}.get(
        type(value), type(value).__name__
    )


# ------------------------------------------------------------------ reading


_SCALAR_TAGS = frozenset(f"tag:yaml.org,2002:{t}" for t in ("str", "int", "float", "bool", "null"))
_Loader: Any = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def _yaml_data(text: str) -> Any:
    """One YAML document as plain dicts, lists and scalars, built from the parser's
    events: anchors, aliases, merge keys, tags other than the standard scalars,
    complex or duplicate keys, a second document and nesting deeper than
    MAX_DEPTH are refused as they arrive (nothing is ever expanded)."""
    loader = _Loader(text)
    try:
        return _build(loader)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise _reject("<document>", f"not valid YAML{where}: {exc.problem}") from None
    except yaml.YAMLError as exc:
        raise _reject("<document>", f"not valid YAML: {exc}") from None
    finally:
        loader.dispose()


class _Frame:
    __slots__ = ("container", "key", "path")

    def __init__(self, container: dict[Any, Any] | list[Any], path: str) -> None:
        self.container = container
        self.key: Any = _NO_KEY
        self.path = path


_NO_KEY = object()


def _build(loader: Any) -> Any:
    stack: list[_Frame] = []
    documents = 0
    result: Any = None

    def line(event: Any) -> str:
        return f"line {event.start_mark.line + 1}"

    def child_path(frame: _Frame | None) -> str:
        if frame is None:
            return "<document>"
        if isinstance(frame.container, list):
            return f"{frame.path}[{len(frame.container)}]"
        base = "" if frame.path == "<document>" else f"{frame.path}."
        return f"{base}{frame.key}"

    def put(value: Any, event: Any) -> None:
        nonlocal result
        if not stack:
            result = value
            return
        top = stack[-1]
        if isinstance(top.container, list):
            top.container.append(value)
        elif top.key is _NO_KEY:
            if isinstance(value, dict | list):
                raise _reject(top.path, f"{line(event)}: keys must be scalars")
            if value in top.container:
                raise _reject(child_path_key(top, value), f"{line(event)}: duplicate key")
            top.key = value
        else:
            top.container[top.key] = value
            top.key = _NO_KEY

    def child_path_key(frame: _Frame, key: Any) -> str:
        base = "" if frame.path == "<document>" else f"{frame.path}."
        return f"{base}{key}"

    while loader.check_event():
        event = loader.get_event()
        if isinstance(event, yaml.DocumentStartEvent):
            documents += 1
            if documents > 1:
                raise _reject("<document>", f"{line(event)}: one YAML document per mission")
            continue
        if isinstance(event, yaml.AliasEvent):
            raise _reject("<document>", f"{line(event)}: aliases are not accepted")
        if isinstance(event, yaml.NodeEvent) and event.anchor is not None:
            raise _reject("<document>", f"{line(event)}: anchors are not accepted")
        if isinstance(event, yaml.CollectionStartEvent):
            if event.tag is not None:
                raise _reject("<document>", f"{line(event)}: tag {event.tag} is not accepted")
            if len(stack) >= MAX_DEPTH:
                raise _reject("<document>", f"{line(event)}: nested deeper than {MAX_DEPTH}")
            container: dict[Any, Any] | list[Any] = (
                {} if isinstance(event, yaml.MappingStartEvent) else []
            )
            frame = _Frame(container, child_path(stack[-1] if stack else None))
            if stack and isinstance(stack[-1].container, dict) and stack[-1].key is _NO_KEY:
                put(container, event)  # a collection as a key: refused there
            stack.append(frame)
        elif isinstance(event, yaml.CollectionEndEvent):
            done = stack.pop()
            put(done.container, event)
        elif isinstance(event, yaml.ScalarEvent):
            put(_scalar(loader, event), event)
    if documents == 0:
        return None
    return result


def _scalar(loader: Any, event: Any) -> Any:
    if event.tag is not None and event.tag != "!":
        tag = event.tag
        if tag.startswith("!!"):
            tag = "tag:yaml.org,2002:" + tag[2:]
        if tag not in _SCALAR_TAGS:
            raise _reject(
                "<document>",
                f"line {event.start_mark.line + 1}: tag {event.tag} is not accepted",
            )
    else:
        tag = loader.resolve(yaml.ScalarNode, event.value, event.implicit)
    if tag == "tag:yaml.org,2002:merge":
        raise _reject(
            "<document>", f"line {event.start_mark.line + 1}: merge keys (<<) are not accepted"
        )
    if tag not in _SCALAR_TAGS:
        # An implicit timestamp, binary or value: text, as YAML 1.2 and JSON read it.
        tag = "tag:yaml.org,2002:str"
    node = yaml.ScalarNode(tag, event.value, event.start_mark, event.end_mark, event.style)
    return loader.construct_object(node)


def _json_data(text: str) -> Any:
    def pairs(items: list[tuple[str, Any]]) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for key, value in items:
            if key in out:
                raise _reject(key, "duplicate key")
            out[key] = value
        return out

    try:
        data = json.loads(text, object_pairs_hook=pairs)
    except RecursionError:
        raise _reject("<document>", f"nested deeper than {MAX_DEPTH}") from None
    todo: list[tuple[Any, int]] = [(data, 0)]
    while todo:
        value, depth = todo.pop()
        if isinstance(value, dict | list):
            if depth >= MAX_DEPTH:
                raise _reject("<document>", f"nested deeper than {MAX_DEPTH}")
            items = value.values() if isinstance(value, dict) else value
            todo.extend((v, depth + 1) for v in items)
    return data


def _document(payload: bytes | bytearray, max_bytes: int) -> Any:
    if not isinstance(payload, bytes | bytearray):
        raise _reject("<document>", f"a payload is bytes, got {type(payload).__name__}")
    if len(payload) > max_bytes:
        raise _reject("<document>", f"{len(payload)} bytes, more than the {max_bytes} accepted")
    try:
        text = bytes(payload).decode("utf-8")
    except UnicodeDecodeError as exc:
        raise _reject("<document>", f"not UTF-8 (byte offset {exc.start})") from None
    text = text.removeprefix("\ufeff")
    if text.lstrip()[:1] in ("{", "["):
        try:
            return _json_data(text)
        except json.JSONDecodeError:
            pass  # YAML flow style (``{name: x, ...}``) is not JSON
    return _yaml_data(text)


def parse_mission_payload(
    payload: bytes | bytearray, *, max_bytes: int = MAX_MISSION_BYTES
) -> Mission:
    """A mission from an uploaded payload (YAML or JSON, UTF-8).

    Raises:
        MissionRejected: every problem found, each with its path (``<document>``
            for size, encoding and YAML problems, which stop the reading).
    """
    return validate_mission(_document(payload, max_bytes))


def read_mission_document(payload: bytes | bytearray, *, max_bytes: int = MAX_MISSION_BYTES) -> Any:
    """The document of an upload exactly as :func:`parse_mission_payload` reads it
    (plain dicts, lists and scalars; duplicate keys, aliases, tags and a second
    document refused, nothing expanded), before the mission's own checks. For a
    client that must change a key and re-send: never re-read YAML loosely.

    Raises:
        MissionRejected: at ``<document>`` for size, encoding and syntax problems.
    """
    return _document(payload, max_bytes)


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
    "COST_PROFILES",
    "END_ACTIONS",
    "FRAMES",
    "MAX_MISSION_BYTES",
    "PLANNERS",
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
    "validate_mission",
]
